"""The bench_bed.py bed (unbonded, lattice order) as a LIGGGHTS data file: bed.data and box.in (sizes).

    python benchmarks/liggghts/make_bed.py 25000 && mpirun -np 2 lmp -in benchmarks/liggghts/bed.in
"""
import sys
from pathlib import Path

import numpy as np

R = 0.004
n = int(sys.argv[1]) if len(sys.argv) > 1 else 25000
here = Path(__file__).parent
side = int(round(n ** (1 / 3)))
nz = int(np.ceil(n / (side * side)))
s = 2 * R * 0.999
g = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
x = (g * s + R)[:n]
hi = x.max(0) + R
lz = hi[2] * 1.5
lines = ["LIGGGHTS data file: bench_bed.py bed", "", f"{n} atoms", "2 atom types", "",
         f"0 {hi[0]:.9g} xlo xhi", f"0 {hi[1]:.9g} ylo yhi", f"0 {lz:.9g} zlo zhi", "", "Atoms", ""]
lines += [f"{i + 1} 1 {2 * R:.9g} 2600 {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}" for i, p in enumerate(x)]
(here / "bed.data").write_text("\n".join(lines) + "\n")
(here / "box.in").write_text(f"variable Lx equal {hi[0]:.9g}\nvariable Ly equal {hi[1]:.9g}\nvariable Lz equal {lz:.9g}\n")
print(n, "particles", hi, lz)
