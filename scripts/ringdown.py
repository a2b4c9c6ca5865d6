"""Free vibration of the bonded bed: what dissipates its energy, and does it ring?

    python scripts/ringdown.py [scenes/quickstart.toml] [--time 0.15] [--v0 0.01]
    python scripts/ringdown.py scenes/study.toml --time 0.08 --cases default --out docs/stiffness/study

The scene's 0-moment state (prepared if missing), board at rest, every particle given the same
horizontal velocity v0 along x (a rigid slosh of the block against the far wall, the mode the
board's push excites); then the kinetic energy E_k(t) is recorded for the run's bonds with the
Hertz-Mindlin contact acting alongside intact bonds (the default) and with it off while bonded
(soil.bonds.contact_while_bonded = false: only the undamped bonds hold bonded pairs).  Prints the
energy left at fixed times, the e-folding time of the envelope and the spacing of the energy's maxima
(E_k peaks twice a cycle of the block's fundamental: f = 1 / (2 spacing)), and writes a CSV and a figure.
"""
import argparse
import math
from pathlib import Path

import numpy as np

from dem_warp import checkpoint
from dem_warp.factory import build_model, prepare, prepared_path
from dem_warp.scene import load_scene
from dem_warp.scenebuild import scene_bond_params
from dem_warp.solver import Solver


def ringdown(cfg, t_end, v0, every, threads=None):
    path = prepared_path(cfg)
    if not path.exists():
        prepare(cfg, "cpu", progress=False, log=print)
    arrays, _ = checkpoint.load(path)
    x, r = np.asarray(arrays["x"], np.float64), np.asarray(arrays["radius"], np.float64)
    v = np.zeros_like(x)
    v[:, 0] = v0
    model = build_model(cfg, x, r, "cpu", velocity=v)
    solver = Solver(model, dt=cfg.dt, threads=threads)
    solver.contact_while_bonded = bool(cfg.soil.bonds.contact_while_bonded)
    state = model.state()
    contacts = checkpoint.restore_contacts(solver, arrays)
    bonds = checkpoint.restore_bonds(model, arrays, scene_bond_params(cfg))
    solver.rebuild(state, contacts)
    m = model.mass_np
    t, e = [0.0], [0.5 * float(np.sum(m * v0 ** 2))]
    steps = int(round(t_end / cfg.dt))
    for k in range(0, steps, every):
        solver.advance(state, contacts, bonds, every)
        if k // every % 25 == 24:
            print(f"  {k + every}/{steps} steps, t = {state.t * 1000:.1f} ms", flush=True)
        vv = state.v.numpy().astype(np.float64)
        t.append(state.t)
        e.append(0.5 * float(np.sum(m[:, None] * vv ** 2)))
    return np.array(t), np.array(e), bonds.intact()


def efold(t, e):
    """e-folding time of the energy's upper envelope [s]: a line fitted to log of the running maxima
    of the energy over windows of 5 samples, from the first maximum on (NaN if it does not decay)."""
    n = len(e) // 5 * 5
    tm = t[:n].reshape(-1, 5).mean(1)
    em = e[:n].reshape(-1, 5).max(1)
    ok = em > 0
    slope = np.polyfit(tm[ok], np.log(em[ok]), 1)[0]
    return -1.0 / slope if slope < 0 else math.nan


def maxima_spacing(t, e):
    """Median spacing [s] of the energy's local maxima after the first minimum (NaN if fewer than two)."""
    k0 = int(np.argmax(np.diff(e) > 0)) if np.any(np.diff(e) > 0) else len(e)
    i = [k for k in range(max(k0, 1), len(e) - 1) if e[k] > e[k - 1] and e[k] >= e[k + 1]]
    return float(np.median(np.diff(t[i]))) if len(i) >= 2 else math.nan


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="scenes/quickstart.toml")
    ap.add_argument("--time", type=float, default=0.15, help="simulated time [s]")
    ap.add_argument("--v0", type=float, default=0.01, help="initial speed along x [m/s]")
    ap.add_argument("--every", type=int, default=20, help="steps between energy samples")
    ap.add_argument("--out", default="docs/stiffness", help="folder for ringdown.csv and ringdown.png")
    ap.add_argument("--cases", choices=["both", "default", "off"], default="both",
                    help="the contact alongside intact bonds (default), off while bonded, or both")
    ap.add_argument("--threads", default="auto", help="CPU threads of the step (as dem-warp run --threads)")
    a = ap.parse_args()
    threads = a.threads if a.threads == "auto" else (int(a.threads) or None)
    rows = {}
    cases = (("contact alongside bonds (default)", "true"), ("contact off while bonded", "false"))
    cases = {"both": cases, "default": cases[:1], "off": cases[1:]}[a.cases]
    for label, flag in cases:
        cfg = load_scene(a.scene, [f"soil.bonds.contact_while_bonded={flag}"])
        t, e, intact = ringdown(cfg, a.time, a.v0, a.every, threads)
        rows[label] = (t, e)
        gap = maxima_spacing(t, e)
        print(f"{label}: E_k left {e[len(e) // 3] / e[0]:.3g} at {t[len(t) // 3] * 1000:.0f} ms, "
              f"{e[-1] / e[0]:.3g} at {t[-1] * 1000:.0f} ms; e-folding time {efold(t, e) * 1000:.1f} ms; "
              f"energy maxima {gap * 1000:.1f} ms apart (f = {1 / (2 * gap):.1f} Hz); {intact} bonds intact")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "ringdown.csv", "w") as f:
        f.write("case,time_s,kinetic_energy_J\n")
        for label, (t, e) in rows.items():
            for ti, ei in zip(t, e):
                f.write(f"{label},{ti:.6g},{ei:.6g}\n")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, (t, e) in rows.items():
        ax.semilogy(t * 1000, e / e[0], label=label)
    ax.set_xlabel("time after release [ms]")
    ax.set_ylabel("kinetic energy / initial [-]")
    ax.set_title(f"free vibration of the bonded bed ({Path(a.scene).stem}, v0 = {a.v0} m/s along x)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "ringdown.png", dpi=120)
    print(f"wrote {out / 'ringdown.csv'} and {out / 'ringdown.png'}")


if __name__ == "__main__":
    main()
