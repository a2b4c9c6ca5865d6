#!/usr/bin/env bash
# dem_warp against LIGGGHTS-PUBLIC on the same unbonded bed (benchmarks/liggghts/README.md), alternated, R rounds.
#   LMP=/path/to/lmp R=3 bash benchmarks/liggghts/compare.sh
set -euo pipefail
LMP=${LMP:-lmp}; R=${R:-3}; N=${N:-25000}
python benchmarks/liggghts/make_bed.py "$N" > /dev/null
for r in $(seq "$R"); do
  for np in 1 2; do
    t=$(mpirun --allow-run-as-root -np $np "$LMP" -in benchmarks/liggghts/bed.in -log none 2>/dev/null \
        | awk '/Loop time/ {t=$4} END {print t}')
    python -c "print(f'liggghts  np={$np}  {$N * 300 / $t:.3e} particle-steps/s  ({$t} s for 300 steps)')"
  done
  python benchmarks/bench_bed.py --device cpu --n "$N" --modes unbonded --steps 300 --repeat 1 --warmup 30 \
    --threads 0 2 2>/dev/null | awk '/^unbonded/ {print "dem_warp  threads=" $2 "  " $9 " particle-steps/s"}'
done
