"""Where a bonded 0-moment state really becomes unstable, against the bond stability bound.

    python scripts/stability_scan.py [SCENE] [--factors 0.9 1.0 1.1 1.25 1.5] [--steps 4000] [--device cpu]
                                     [--threads auto|0|N] [--board]

The scene's 0-moment state (prepared if missing) at rest, board still, stepped ``steps`` times at
dt = factor x the bound of its bonds (Solver.bond_time_step_bound: the most bonded particle); the kinetic
energy is sampled every 100 steps.  A stable step lets the bed's small residual motion decay or stay put;
an unstable one grows it exponentially.  Prints a table (dt, dt / bound, largest and last kinetic energy,
last over first sample, verdict: blows up (E_k above the energy of lifting every particle by one radius),
rings (last > 1e-2 x first), decays).  docs/scene.md, 'The time step', records the result.

``--board``: the same under the board, which vibrates from the first step at the scene's amplitude and
frequency.  The bed's energy then follows the drive, so the verdict compares each step's largest kinetic
energy with that of the smallest factor (the reference): unstable where it blows up as above or exceeds
10 x the reference's, else "follows the drive" (with the ratio to the reference in the table).
"""
import argparse
import math

import numpy as np

from dem_warp import checkpoint
from dem_warp.factory import build_model, prepare, prepared_path
from dem_warp.scene import load_scene
from dem_warp.scenebuild import scene_bond_params
from dem_warp.solver import Solver


def scan(cfg, device, factors, steps, every=100, threads=None, board=False, duration=None, on_row=None):
    path = prepared_path(cfg)
    if not path.exists():
        prepare(cfg, device, progress=False, log=print)
    arrays, attrs = checkpoint.load(path)
    x, r = np.asarray(arrays["x"], np.float64), np.asarray(arrays["radius"], np.float64)
    rows = []
    bound = float(attrs["bond_dt_bound"])
    for fac in factors:
        dt = fac * bound
        model = build_model(cfg, x, r, device, moving=board)
        if dt > model.rayleigh_time_step():
            rows.append((dt, fac, math.nan, math.nan, math.nan, "above the Rayleigh step: not run"))
            continue
        n_steps = steps if duration is None else every * max(1, math.ceil(duration / dt / every))
        solver = Solver(model, dt=dt, threads=threads)
        solver.contact_while_bonded = bool(cfg.soil.bonds.contact_while_bonded)
        state = checkpoint.restore_state(model, arrays)
        contacts = checkpoint.restore_contacts(solver, arrays)
        bonds = checkpoint.restore_bonds(model, arrays, scene_bond_params(cfg))
        solver.rebuild(state, contacts)
        m = model.mass_np
        e_ref = float(np.sum(m) * 9.81 * np.mean(r))  # every particle lifted by one radius [J]
        ke = []
        for _ in range(n_steps // every):
            solver.advance(state, contacts, bonds, every)
            v = state.v.numpy().astype(np.float64)
            ke.append(0.5 * float(np.sum(m[:, None] * v ** 2)))
            if not np.isfinite(ke[-1]) or ke[-1] > e_ref:
                break  # blown up: the verdict is in, and a bed flying apart rebuilds every step
        ke = np.asarray(ke)
        finite = bool(np.all(np.isfinite(ke)))
        peak = float(np.nanmax(ke)) if finite else math.inf
        ratio = ke[-1] / max(ke[0], 1e-300)  # last / first sample
        if board:
            ratio = peak / rows[0][2] if rows and math.isfinite(rows[0][2]) else 1.0  # against the reference
        if not finite or peak > e_ref or (board and ratio > 10.0):
            verdict = "unstable: blows up"
        elif board:
            verdict = "follows the drive"
        elif ratio > 1e-2:
            verdict = "rings: no decay"
        else:
            verdict = "stable: decays"
        rows.append((dt, fac, peak, float(ke[-1]), ratio, verdict))
        if on_row is not None:
            on_row(rows[-1])
    return bound, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="scenes/quickstart.toml")
    ap.add_argument("--factors", type=float, nargs="+", default=[0.9, 1.0, 1.1, 1.25, 1.5])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--threads", default="auto", help="CPU threads (auto, 0 = serial, N; as dem-warp run)")
    ap.add_argument("--board", action="store_true", help="the board vibrates (the scene's amplitude, frequency)")
    ap.add_argument("--limits", action="store_true",
                    help="also print 2 / omega_max of the state (dem-warp step-limit; minutes at full scale on a CPU)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time of every row [s] instead of --steps (rows then cover the same time)")
    a = ap.parse_args()
    cfg = load_scene(a.scene, a.overrides)
    threads = a.threads if a.threads == "auto" else int(a.threads)
    factors = sorted(a.factors)
    where = (f"under the board ({cfg.board.amplitude * 1e3:g} mm, {cfg.board.frequency:g} Hz)" if a.board
             else "at rest")
    span = f"{a.steps} steps" if a.duration is None else f"{a.duration:g} s"

    def row(r):  # each as it comes (a full-scale row takes minutes on a CPU)
        print(f"# done: dt {r[0]:.4g} s ({r[1]:.3f} x the bound): max E_k {r[2]:.3g} J, {r[5]}", flush=True)

    bound, rows = scan(cfg, a.device, factors, a.steps, threads=threads, board=a.board, duration=a.duration, on_row=row)
    print(f"# {a.scene}: bond stability bound {bound:.4g} s; {span} {where} on {a.device}")
    if a.limits:
        from dem_warp.stability import state_limits
        lim = state_limits(cfg)
        print(f"# 2 / omega_max (dem_warp.stability): bonds {lim['network_bonds']:.4g} s "
              f"({lim['network_bonds'] / bound:.3f} x the bound), bonds and touching pairs {lim['network_contacts']:.4g} s "
              f"({lim['network_contacts'] / bound:.3f} x)")
    last = "max E_k / the first row's" if a.board else "last / first E_k"
    print(f"| dt [s] | dt / bound | max E_k [J] | last E_k [J] | {last} | verdict |")
    print("|---|---|---|---|---|---|")
    for dt, fac, mx, last, g, v in rows:
        print(f"| {dt:.4g} | {fac:.2f} | {mx:.3g} | {last:.3g} | {g:.3g} | {v} |")


if __name__ == "__main__":
    main()
