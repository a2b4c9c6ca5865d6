"""P and S wave speeds of a scene's bonded bed from the particles' velocities (docs/stiffness.md).

    python scripts/body_waves.py [scenes/quickstart.toml] [--set k=v ...]
    python scripts/body_waves.py scenes/study.toml --threads 2 --csv docs/stiffness/study/body_waves.csv

The board gives the 0-moment bed the push of scripts/wave_speed.py (a 100 Hz sine of 0.5 mm along x from
rest, sensor off) at the scene's own dt, and every ``--every`` steps the mean velocity along x is read
(dem_warp.analysis.waves):
  * P: in cylinders along the x axis ahead of the board's face (radius ``--radius``, 20 mm long), where
    the point force's far field is the P wave;
  * S: in half rings on the board's nodal plane x = x_board (50 mm thick, 20 mm wide, above the board's
    centre: up and to the sides), where a point force along x sends no far-field P wave, only the S wave
    (and a near field of opposite sign from the P time on).
Two rules read the arrival at each distance: the pulse's front (the first time the mean reaches 20 % of its
largest value with the push's sign, +x) and the first pulse's maximum; each speed is the slope of distance
against arrival.  Prints, per rule, the arrivals, both speeds and the bed's Poisson ratio from
(c_P / c_S)^2 = 2 (1 - nu) / (1 - 2 nu); --csv writes every trace, --from-csv reads them back.

Velocities, not the probes' stresses: scripts/wave_speed.py's sigma_xz of a vertical push travels at the
P speed at full scale (docs/stiffness.md), so the S speed is read where no P wave is sent.
``--frozen-rotation`` sets every particle's 1/I to 0 (the bed translates only), to ask whether its
rotations are what makes the S wave dispersive.
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

from dem_warp.analysis import waves as W
from dem_warp.runner import Run
from dem_warp.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def default_distances(cfg):
    """(P distances from the board's face, S distances from its centre) [m] that fit the scene's bin: P up to
    50 mm short of the far wall, S up to two particle radii short of the soil surface and the side walls."""
    face = cfg.board_face_x
    cy, cz = cfg.board_center[1], cfg.board_center[2]
    p_max = cfg.bin.size[0] - face - 0.05
    s_max = min(cfg.fill_height - cz, cy) - 2.0 * cfg.soil.radius
    big = p_max > 0.3
    step_p, step_s = (0.05, 0.05) if big else (0.02, 0.015)
    p = np.arange(step_p, p_max + 1e-9, step_p)
    s0 = max(cfg.board.size[1], cfg.board.size[2]) if big else 0.5 * max(cfg.board.size[1:])
    s = np.arange(s0, s_max + 1e-9, step_s)
    return p, s


def measure(cfg, threads, duration, every, p_dist, s_dist, radius, log=print, frozen_rotation=False):
    """Run the push (``frozen_rotation``: no particle turns) and return (t [s], P traces [m/s] of shape
    (len(t), len(p_dist)), S traces of shape (len(t), len(s_dist)), P group sizes, S group sizes)."""
    run = Run(cfg, "cpu", progress=False, log=log, threads=threads)
    from dem_warp.solver import load_kernels
    load_kernels(run.device, lambda m: None)
    run._setup(run._initial_arrays())
    state, solver, contacts, bonds = run.state, run.solver, run.contacts, run.bonds
    if frozen_rotation:  # 1 / I = 0: no torque turns a particle (the integrator's omega += torque / I dt)
        ii = run.model.particles.inv_inertia
        ii.assign(np.zeros(ii.shape, np.float32))
    x = state.x.numpy()
    center = np.asarray(cfg.board_center)
    pg = W.axis_groups(x, cfg.board_face_x, center, p_dist, half_length=0.01, radius=radius)
    sg = W.nodal_groups(x, center, s_dist, half_width=0.01, half_thickness=0.025)
    steps = int(round(duration / cfg.dt))
    t, vp, vs = [0.0], [np.zeros(len(pg))], [np.zeros(len(sg))]
    t0 = time.perf_counter()
    for k in range(0, steps, every):
        solver.advance(state, contacts, bonds, every)
        v = state.v.numpy()
        t.append(state.t)
        vp.append(W.group_means(v, pg))
        vs.append(W.group_means(v, sg))
        if (k // every) % 50 == 49:
            log(f"  {k + every}/{steps} steps, t = {state.t * 1000:.2f} ms, {time.perf_counter() - t0:.0f} s")
    return (np.array(t), np.array(vp), np.array(vs), [len(g) for g in pg], [len(g) for g in sg])


def read_csv(path, n_p):
    """(t [s], P traces, S traces) from a --csv file: columns t_s, the P cylinders', the S rings'."""
    d = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return d[:, 0], d[:, 1:1 + n_p], d[:, 1 + n_p:]


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default=str(ROOT / "scenes" / "quickstart.toml"))
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--duration", type=float, default=None, help="record length [s] (default: the time a 40 m/s "
                                                                   "wave takes to the farthest S ring or a 60 m/s one "
                                                                   "to the farthest P cylinder, and 2 ms)")
    ap.add_argument("--every", type=int, default=2, help="steps between readings")
    ap.add_argument("--radius", type=float, default=0.02, help="the P cylinders' radius [m]")
    ap.add_argument("--threads", default="auto", help="CPU threads of the run (as dem-warp run --threads)")
    ap.add_argument("--csv", default=None, help="write the traces here")
    ap.add_argument("--frozen-rotation", action="store_true",
                    help="no particle turns (1/I = 0): does the particles' rotation make the S wave dispersive?")
    ap.add_argument("--from-csv", default=None, help="read the traces a run wrote with --csv instead of running")
    a = ap.parse_args(argv)
    ov = ["board.frequency=100", "board.amplitude=0.0005", "sensor.enabled=false", "output.snapshot_cycle=-1"]
    cfg = load_scene(a.scene, ov + a.overrides)
    p_dist, s_dist = default_distances(cfg)
    duration = a.duration or max(s_dist[-1] / 40.0, p_dist[-1] / 60.0) + 0.002
    threads = a.threads if a.threads == "auto" else int(a.threads)
    print(f"{cfg.name}: dt {cfg.dt:.3g} s, {duration * 1000:.1f} ms; P at {np.round(p_dist * 1000).astype(int)} mm, "
          f"S at {np.round(s_dist * 1000).astype(int)} mm", flush=True)
    if a.from_csv:
        t, vp, vs = read_csv(a.from_csv, len(p_dist))
        np_ = ns = ["?"] * max(len(p_dist), len(s_dist))
    else:
        t, vp, vs, np_, ns = measure(cfg, threads, duration, a.every, p_dist, s_dist, a.radius,
                                     frozen_rotation=a.frozen_rotation)
    speeds = {}
    for name, rule in (("front", W.first_arrival), ("peak", W.first_peak)):
        ap_ = np.array([rule(t, vp[:, i]) for i in range(len(p_dist))])
        as_ = np.array([rule(t, vs[:, i]) for i in range(len(s_dist))])
        cp, cs = W.speed(p_dist, ap_), W.speed(s_dist, as_)
        speeds[name] = (cp, cs)
        print(f"{name} -- P (axis, v_x): " + ", ".join(f"{d * 1000:.0f} mm {x * 1000:.2f} ms [{n}]"
                                                     for d, x, n in zip(p_dist, ap_, np_)) + f"; c_P = {cp:.0f} m/s")
        print(f"{name} -- S (nodal plane, v_x): " + ", ".join(f"{d * 1000:.0f} mm {x * 1000:.2f} ms [{n}]"
                                                            for d, x, n in zip(s_dist, as_, ns)) + f"; c_S = {cs:.0f} m/s")
        if len(s_dist) > 3:
            print(f"{name} -- S beyond the first ring: c_S = {W.speed(s_dist[1:], as_[1:]):.0f} m/s")
    for name, (cp, cs) in speeds.items():
        k = (cp / cs) ** 2
        nu = (k - 2.0) / (2.0 * k - 2.0)
        print(f"{name}: c_P / c_S = {cp / cs:.2f}, " + (
            f"Poisson ratio {nu:.2f} from (c_P/c_S)^2 = 2 (1 - nu) / (1 - 2 nu)" if cp / cs >= np.sqrt(4.0 / 3.0)
            else "below sqrt(4/3): no isotropic elastic solid has it"))
    print("([n]: particles averaged; front: 20 % of the largest v_x with the push's sign; peak: the first pulse's "
          "maximum)")
    if a.csv and not a.from_csv:
        Path(a.csv).parent.mkdir(parents=True, exist_ok=True)
        head = ["t_s"] + [f"P_{d * 1000:.0f}mm_vx" for d in p_dist] + [f"S_{d * 1000:.0f}mm_vx" for d in s_dist]
        np.savetxt(a.csv, np.column_stack([t, vp, vs]), delimiter=",", header=",".join(head), comments="")
        print(f"wrote {a.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
