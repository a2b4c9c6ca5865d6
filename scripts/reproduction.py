"""The reproduction experiments of the study's attenuation (docs/reproduction.md): the level-0 condition under
modelling variants, one run each, and the table that compares them.

    python scripts/reproduction.py run   [--scene scenes/study_coarse.toml] [--only NAME ...] [--threads N]
    python scripts/reproduction.py table [--scene ...] [--only NAME ...] [--out DIR]
    python scripts/reproduction.py list  [--scene ...]

``run`` runs each variant (probes only, no physical sensor) into ``runs/reproduction/<scene>/<variant>.nc``,
resuming a stopped one and skipping a complete one; ``table`` analyzes each run on its own (``dem-warp
analyze``'s tables and section figures, in ``--out``/<variant>/) and prints one markdown row per variant: the
peak pressure at every probe (the study's definition: the mean of five cycles' maxima after the transient),
the two-term attenuation fit's R^2 and its 5 kPa transmission distance, the dominant frequency and its
amplitude at 250 mm, the board's peak force, the bonds broken by the end and the diffusion angles at peak
loading; ``--csv`` writes the same as CSV.  A variant is a list of ``--set`` overrides of the scene; the ones
that depend on the scale (the study's own time step, 4.04486e-5 s at the 4 mm radius, scales with the radius)
are computed from the scene.
"""
import argparse
import math
import sys
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
STUDY_DT = 4.04486e-5
"""The study's time step at its 4 mm soil radius [s]."""
STUDY_RADIUS = 0.004


def variants(cfg) -> dict:
    """name -> (what it tests, overrides) for the scene ``cfg``: the issue's list (docs/reproduction.md)."""
    scale = cfg.soil.radius / STUDY_RADIUS
    far = [round(0.05 * k, 3) for k in range(13)] + [round(0.7 + 0.1 * k, 3) for k in range(8)]  # to 1.4 m
    v = {
        "base": ("the scene as shipped: the study's bonds (56.5 / 53.9 MPa), every contact bonded after settling", []),
        "bin2x": ("the bin twice as long (far wall 1.75 m from the board; probes to 1.4 m)",
                  [f"bin.size=[{2 * cfg.bin.size[0]:g}, {cfg.bin.size[1]:g}, {cfg.bin.size[2]:g}]", "bin.stl_dir=''",
                   f"probes.distances={far}"]),
        "strength500k": ("breakable bonds: critical stresses 500 kPa",
                         ["soil.bonds.critical_normal_stress=5e5", "soil.bonds.critical_shear_stress=5e5"]),
        "strength200k": ("breakable bonds: critical stresses 200 kPa",
                         ["soil.bonds.critical_normal_stress=2e5", "soil.bonds.critical_shear_stress=2e5"]),
        "strength100k": ("breakable bonds: critical stresses 100 kPa",
                         ["soil.bonds.critical_normal_stress=1e5", "soil.bonds.critical_shear_stress=1e5"]),
        "strength50k": ("breakable bonds: critical stresses 50 kPa",
                        ["soil.bonds.critical_normal_stress=5e4", "soil.bonds.critical_shear_stress=5e4"]),
        "strength20k": ("breakable bonds at a moist loam's cohesion: critical stresses 20 kPa (docs/reproduction.md)",
                        ["soil.bonds.critical_normal_stress=2e4", "soil.bonds.critical_shear_stress=2e4"]),
        "strength10k": ("breakable bonds: critical stresses 10 kPa",
                        ["soil.bonds.critical_normal_stress=1e4", "soil.bonds.critical_shear_stress=1e4"]),
        "nobonds": ("no bonds (Hertz-Mindlin only)", ["soil.bonds.enabled=false"]),
        "fillbonds": ("bonds formed while the soil is still arriving (soil.bonds.formation_time = 0.15 s of the "
                      "settle), the bed settling on bonded", ["soil.bonds.formation_time=0.15"]),
        "studydt": (f"the study's own step scaled to this radius ({STUDY_DT * scale:.4g} s), above the bonds' "
                    "stability bound (time.allow_unstable_dt)",
                    [f"time.dt={STUDY_DT * scale:.6g}", "time.allow_unstable_dt=true"]),
        "wall0.5": ("soil/film friction 0.5 (the study: 0.23)", ["interactions.soil/plastic.static_friction=0.5"]),
        "wall0.8": ("soil/film friction 0.8", ["interactions.soil/plastic.static_friction=0.8"]),
        "cr1.00": ("bonds within 1.00 x (R_i + R_j) instead of the study's 1.05 (EDEM's contact radius)",
                   ["soil.bonds.contact_radius_factor=1.0"]),
        "sensor250": ("the study's fixed sensor at L_V = 250 mm (its face's reading and its whole surface's force)",
                      ["sensor.enabled=true", "sensor.distance=0.25"]),
        **{f"sensor250_f{f}": (f"the fixed sensor at 250 mm, the study's bonds, f = {f} Hz",
                               ["sensor.enabled=true", "sensor.distance=0.25", f"board.frequency={f}",
                                f"time.duration={max(0.6, round(6.2 / f, 2))}"])  # six cycles at least
           for f in (7, 9, 13, 15)},
        **{f"sensor{d}": (f"the study's fixed sensor at L_V = {d} mm, the study's bonds",
                          ["sensor.enabled=true", f"sensor.distance={d / 1000:g}"]) for d in (100, 400, 550)},
        **{f"sensor{d}_{k}k": (f"the fixed sensor at L_V = {d} mm in the bed of breakable bonds at {k} kPa",
                               ["sensor.enabled=true", f"sensor.distance={d / 1000:g}",
                                f"soil.bonds.critical_normal_stress={k}e3", f"soil.bonds.critical_shear_stress={k}e3"])
           for k in (50, 150) for d in (100, 250, 400, 550)},
        "strength185k": ("breakable bonds: critical stresses 185 kPa (the measured 5 kPa crossing of 150 and 175 kPa, "
                         "266 and 367 mm, put 466 mm near 185-190 kPa)",
                         ["soil.bonds.critical_normal_stress=1.85e5", "soil.bonds.critical_shear_stress=1.85e5"]),
        **{f"sensor250_185k_f{f}": (f"the fixed sensor at 250 mm in the bed of 185 kPa bonds, f = {f} Hz",
                                    ["sensor.enabled=true", "sensor.distance=0.25", "soil.bonds.critical_normal_stress=1.85e5",
                                     "soil.bonds.critical_shear_stress=1.85e5", f"board.frequency={f}",
                                     f"time.duration={max(0.6, round(6.2 / f, 2))}"])
           for f in (7, 9, 11, 13, 15)},
        "strength175k": ("breakable bonds: critical stresses 175 kPa",
                         ["soil.bonds.critical_normal_stress=1.75e5", "soil.bonds.critical_shear_stress=1.75e5"]),
        "strength150k": ("breakable bonds: critical stresses 150 kPa",
                         ["soil.bonds.critical_normal_stress=1.5e5", "soil.bonds.critical_shear_stress=1.5e5"]),
        **{f"strength{k}k": (f"breakable bonds: critical stresses {k} kPa (the full scene's far field between 200 and "
                             "500 kPa)", [f"soil.bonds.critical_normal_stress={k}e3",
                                          f"soil.bonds.critical_shear_stress={k}e3"]) for k in (250, 300, 350, 400)},
        "contactoff": ("Hertz-Mindlin off between bonded particles while their bond holds",
                       ["soil.bonds.contact_while_bonded=false"]),
    }
    return v


def out_path(cfg, name) -> Path:
    return ROOT / "runs" / "reproduction" / cfg.name / f"{name}.nc"


COMMON = ["sensor.enabled=false"]


def run(args, cfg, chosen):
    from dem_warp.output import is_complete
    from dem_warp.runner import Run
    from dem_warp.scene import load_scene
    for name, (what, over) in chosen.items():
        path = out_path(cfg, name)
        if path.exists() and is_complete(path):
            print(f"reproduction: {name}: {path} is complete", flush=True)
            continue
        print(f"reproduction: {name}: {what}", flush=True)
        vc = load_scene(args.scene, COMMON + over + args.overrides)
        path.parent.mkdir(parents=True, exist_ok=True)
        Run(vc, args.device, out=path, progress=True, threads=args.threads).execute(resume=path.exists())


def harmonics(ds, distance, cycles=5):
    """Amplitudes [Pa] of the drive frequency f and of 2f in the pressure at the channel nearest ``distance``
    [m], over the record's last ``cycles`` whole cycles: a window of exactly that many periods puts f and 2f
    on Fourier bins (k = cycles, 2 cycles) with no leakage from a steady periodic signal; A_k = 2 |X_k| / N."""
    f = float(ds.attrs["frequency"])
    k = int(np.argmin(np.abs(ds.distance.values - distance)))
    p = ds.pressure.isel(distance=k).values
    fs = float(ds.attrs["sample_rate"])
    n = int(round(cycles * fs / f))
    if len(p) < n or not np.isfinite(p[-n:]).all():
        return (float("nan"), float("nan"))
    w = p[-n:] - p[-n:].mean()
    x = np.fft.rfft(w)
    return (2 * abs(x[cycles]) / n, 2 * abs(x[2 * cycles]) / n)


def _line(p, f, fs, cycles=5):
    """(peak [Pa] by the study's definition over the last ``cycles`` cycles, A(f), A(2f) [Pa]) of a record."""
    from dem_warp.analysis import peak_pressure
    t = (np.arange(len(p)) + 1) / fs
    da = xr.DataArray(p, dims="time", coords={"time": t})
    n = int(round(cycles * fs / f))
    x = np.fft.rfft(p[-n:] - p[-n:].mean())
    return float(peak_pressure(da, f, cycles=cycles)), 2 * abs(x[cycles]) / n, 2 * abs(x[2 * cycles]) / n


def sensor_readings(path):
    """The physical sensor's readings in a run that has one: its sensing face's pressure (the run file's
    ``pressure`` there) and, from ``sensor_force_vector``, the whole surface's force as a pressure on the face
    area -- its magnitude |F| / A and its drive-direction part F_x / A -- each as (peak [Pa], A(f), A(2f)) over
    the last five cycles; None without a sensor."""
    with xr.open_dataset(path) as ds:
        if "sensor_force_vector" not in ds or "sensor" not in list(ds.kind.values):
            return None
        sc = __import__("json").loads(ds.attrs["scene_json"])
        area = np.pi * (0.5 * sc["sensor"]["diameter"]) ** 2
        f, fs = float(ds.attrs["frequency"]), float(ds.attrs["sample_rate"])
        k = list(ds.kind.values).index("sensor")
        face = ds.pressure.isel(distance=k).values
        fv = ds.sensor_force_vector.values
        out = {"distance_mm": float(ds.distance.values[k]) * 1e3, "face": _line(face, f, fs),
               "magnitude": _line(np.linalg.norm(fv, axis=1) / area, f, fs), "x": _line(fv[:, 0] / area, f, fs)}
    return out


def _row(name, path, out_dir, cutoff=5e3):
    from dem_warp.analysis.report import analyze_runs
    import pandas as pd
    d = out_dir / name
    with xr.open_dataset(path) as ds:  # a stopped run: what it holds, over fewer cycles where it must
        whole = math.floor(int(ds.attrs["samples_written"]) / float(ds.attrs["sample_rate"]) * float(ds.attrs["frequency"])
                           + 1e-9)
    cycles = min(5, whole - 1)
    analyze_runs([path], d, cutoff=cutoff, log=lambda m: None, partial=True, cycles=cycles)
    head = pd.read_csv(d / "headline.csv").iloc[0]
    ang = pd.read_csv(d / "diffusion_angles.csv")
    with xr.open_dataset(path) as ds:
        f = float(ds.attrs["frequency"])
        t = ds.time.values
        stable = t >= 1.0 / f  # after the transient cycle
        force = float(np.nanmax(np.abs(ds.board_force.values[stable])))
        bonds = ds.bond_count.values
        b0 = float(ds.attrs.get("bond_count_initial", bonds[0])) if len(bonds) else 0.0
        broken = 100.0 * (1 - bonds[-1] / b0) if b0 > 0 else float("nan")
        harm = harmonics(ds, 0.25)
    peaks = {k.removeprefix("peak_Pa_at_").removesuffix("mm"): v for k, v in head.items() if k.startswith("peak_Pa_at_")}
    peaks = {"0": head["interface_pressure_Pa"], **peaks}
    label = name
    with xr.open_dataset(path) as ds:
        if int(ds.attrs.get("complete", 0)) != 1:
            label = f"{name} (stopped at {int(ds.attrs['samples_written'])} ms; {cycles} cycles)"
    return dict(name=name, variant=label, peaks_kPa={int(k): v / 1e3 for k, v in peaks.items()},
                r2=head["r2"], transmission_mm=head["transmission_distance_m"] * 1e3,
                crossing_mm=head["measured_crossing_m"] * 1e3,
                fit_note=head["fit_note"] if isinstance(head["fit_note"], str) else "",
                dominant_Hz=head["dominant_Hz"], dominant_kPa=head["dominant_amplitude_Pa"] / 1e3,
                f1_kPa=harm[0] / 1e3, f2_kPa=harm[1] / 1e3, board_force_N=force, bonds_broken_pct=broken, bonds_start=int(b0),
                vertical_deg=float(ang.vertical_angle_deg.iloc[0]) if len(ang) and "vertical_angle_deg" in ang else np.nan,
                horizontal_deg=float(ang.horizontal_angle_deg.iloc[0]) if len(ang) and "horizontal_angle_deg" in ang
                else np.nan,
                **{f"{p}_added_deg": float(ang[f"{p}_added_angle_deg"].iloc[0]) if len(ang) and f"{p}_added_angle_deg"
                   in ang else np.nan for p in ("vertical", "horizontal")})


def table(args, cfg, chosen):
    rows = []
    out_dir = Path(args.out)
    for name in chosen:
        path = out_path(cfg, name)
        if not path.exists():
            print(f"reproduction: {name}: no run file {path} (run it first)", file=sys.stderr)
            continue
        try:
            rows.append(_row(name, path, out_dir))
        except Exception as e:  # an incomplete or short run: say which, go on with the others
            print(f"reproduction: {name}: not analyzed ({e})", file=sys.stderr)
    if not rows:
        return 1
    dists = sorted({d for r in rows for d in r["peaks_kPa"]})
    shown = [d for d in dists if d in (0, 50, 100, 150, 200, 250, 300, 400, 500, 600, 1000, 1400)]

    def fmt(v, nd=3):
        if v is None or not np.isfinite(v):
            return "--"
        return f"{v:.{nd}g}" if abs(v) < 1000 else f"{v:.0f}"
    head = (["variant"] + [f"{d}" for d in shown] + ["R²", "5 kPa: fit / points [mm]", "dominant at 250 mm [Hz] / [kPa]", "f / 2f at 250 mm [kPa]",
                                                    "board force [N]", "bonds broken", "diffusion v / h [deg]", "added load's v / h [deg]"])
    print(f"peak pressure [kPa] at the distance [mm]; {cfg.name}; level 0 (A = {cfg.board.amplitude * 1e3:g} mm, "
          f"f = {cfg.board.frequency:g} Hz, H_s = {cfg.soil.depth * 1e3:g} mm)")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [r["variant"]] + [fmt(r["peaks_kPa"].get(d, np.nan)) for d in shown]
        cells += [f"{r['r2']:.4f}" if np.isfinite(r["r2"]) else "--",
                  (fmt(r["transmission_mm"]) + ("*" if r["fit_note"] else "") if np.isfinite(r["transmission_mm"])
                   else "none") + " / " + (fmt(r["crossing_mm"]) if np.isfinite(r["crossing_mm"]) else "none"),
                  f"{fmt(r['dominant_Hz'])} / {fmt(r['dominant_kPa'])}", f"{fmt(r['f1_kPa'])} / {fmt(r['f2_kPa'])}",
                  fmt(r["board_force_N"]),
                  f"{r['bonds_broken_pct']:.1f} %" if np.isfinite(r["bonds_broken_pct"]) else "--",
                  f"{fmt(r['vertical_deg'])} / {fmt(r['horizontal_deg'])}",
                  f"{fmt(r['vertical_added_deg'])} / {fmt(r['horizontal_added_deg'])}"]
        print("| " + " | ".join(cells) + " |")
    sens = [(r["variant"], sensor_readings(out_path(cfg, r["name"]))) for r in rows]
    sens = [(n, v) for n, v in sens if v]
    if sens:
        print("\nthe physical sensor (fixed): peak [kPa] and the amplitudes of f / 2f [kPa] over the last five cycles, "
              "of its sensing face's pressure, of its whole surface's force magnitude |F| / A and of F_x / A "
              "(A: the face's area)")
        print("| variant | L_V [mm] | face: peak, f / 2f | whole surface \\|F\\| / A: peak, f / 2f | F_x / A: peak, f / 2f |")
        print("|---|---|---|---|---|")
        for n, v in sens:
            cells = [f"{fmt(v[k][0] / 1e3)}, {fmt(v[k][1] / 1e3)} / {fmt(v[k][2] / 1e3)}" for k in ("face", "magnitude", "x")]
            print(f"| {n} | {v['distance_mm']:.0f} | " + " | ".join(cells) + " |")
    if any(r["fit_note"] for r in rows):
        print("\n\\* the fitted curve crosses 5 kPa short of a measured peak above it (an unweighted fit follows the "
              "near field)")
    if args.figures:
        figures(cfg, rows, Path(args.figures))
    if args.csv:
        import pandas as pd
        flat = [{**{k: v for k, v in r.items() if k != "peaks_kPa"}, **{f"peak_kPa_{d}mm": v for d, v in
                                                                      r["peaks_kPa"].items()}} for r in rows]
        pd.DataFrame(flat).to_csv(args.csv, index=False)
        print(f"reproduction: wrote {args.csv}", file=sys.stderr)
    return 0


def figures(cfg, rows, out: Path):
    """attenuation.png: every variant's peak pressure against distance (log axis), with the 5 kPa cut-off and
    the study's 5 kPa distance at level 0 (~466 mm); sensor.png: the fixed sensor's three readings over the
    last cycles of each sensor run and their spectra."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    curves = [r for r in rows if not r["name"].startswith("sensor")]
    strength = sorted((r for r in curves if r["name"].startswith("strength")),
                      key=lambda r: float(r["name"].removeprefix("strength").removesuffix("k")))
    others = [r for r in curves if r not in strength]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5), sharey=True)
    panels = ((axes[0], strength, plt.cm.viridis(np.linspace(0.0, 0.9, max(len(strength), 1))),
               "breakable bonds: critical stresses (the study's 56.5 MPa: 'base')"),
              (axes[1], others, plt.cm.tab10(np.arange(len(others)) % 10), "the other variants"))
    for ax, group, colours, title in panels:
        for r, c in zip(group, colours):
            d = sorted(r["peaks_kPa"])
            ax.plot(d, [r["peaks_kPa"][k] for k in d], "o-", ms=3, lw=1, color=c,
                    label=f"{r['variant']} (board force {r['board_force_N']:.0f} N)")
        ax.axhline(5.0, color="k", ls="--", lw=0.8, label="cut-off 5 kPa")
        ax.axvline(466, color="r", ls=":", lw=1, label="the study: 5 kPa at ~466 mm (level 0)")
        ax.set_yscale("log")
        ax.set_xlabel("vibration distance L [mm]")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6.5, loc="upper right")
    axes[0].set_ylabel("peak pressure [kPa] (mean of five cycles' maxima)")
    fig.suptitle(f"{cfg.name}: level 0 (A = {cfg.board.amplitude * 1e3:g} mm, f = {cfg.board.frequency:g} Hz, "
                 f"H_s = {cfg.soil.depth * 1e3:g} mm), probes only, by modelling variant", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "attenuation.png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    runs = [(r["variant"], out_path(cfg, r["name"])) for r in rows if r["name"].startswith("sensor")]
    runs = [(n, p) for n, p in runs if sensor_readings(p)]
    if not runs:
        return
    fig, axes = plt.subplots(len(runs), 2, figsize=(11, 2.6 * len(runs)), squeeze=False)
    for (n, p), (a0, a1) in zip(runs, axes):
        with xr.open_dataset(p) as ds:
            sc = __import__("json").loads(ds.attrs["scene_json"])
            area = np.pi * (0.5 * sc["sensor"]["diameter"]) ** 2
            f, fs = float(ds.attrs["frequency"]), float(ds.attrs["sample_rate"])
            k = list(ds.kind.values).index("sensor")
            t = ds.time.values
            series = {"sensing face's pressure": ds.pressure.isel(distance=k).values,
                      "whole surface |F| / A": np.linalg.norm(ds.sensor_force_vector.values, axis=1) / area,
                      "whole surface F_x / A": ds.sensor_force_vector.values[:, 0] / area}
        keep = t >= t[-1] - 3.0 / f
        nwin = int(round(5 * fs / f))
        for lab, y in series.items():
            a0.plot(t[keep] * 1e3, y[keep] / 1e3, lw=1, label=lab)
            w = y[-nwin:] - y[-nwin:].mean()
            amp = 2 * np.abs(np.fft.rfft(w)) / nwin
            fr = np.fft.rfftfreq(nwin, 1 / fs)
            a1.plot(fr, amp / 1e3, lw=1, label=lab)
        a0.set_title(f"{n}: the sensor at {sc['sensor']['distance'] * 1e3:.0f} mm, f = {f:g} Hz (last three cycles)",
                     fontsize=8)
        a0.set_xlabel("time [ms]")
        a0.set_ylabel("[kPa]")
        a0.legend(fontsize=6)
        for m, lab in ((1, "f"), (2, "2f"), (3, "3f")):
            a1.axvline(m * f, color="0.7", lw=0.6)
            a1.text(m * f, a1.get_ylim()[1] * 0.95, lab, fontsize=6, ha="center", va="top")
        a1.set_xlim(0, 6 * f)
        a1.set_xlabel("frequency [Hz]")
        a1.set_ylabel("amplitude [kPa]")
        a1.set_title("amplitude spectra over the last five cycles", fontsize=8)
        a1.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "sensor.png", dpi=120)
    plt.close(fig)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["run", "table", "list"])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "study_coarse.toml"))
    ap.add_argument("--only", nargs="*", help="variants by name (default: all)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="more overrides for every variant")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", default="auto")
    ap.add_argument("--out", default=str(ROOT / "runs" / "reproduction" / "report"))
    ap.add_argument("--csv", default=None)
    ap.add_argument("--figures", default=None, help="folder for attenuation.png and sensor.png")
    args = ap.parse_args(argv)
    if args.threads not in ("auto",):
        args.threads = int(args.threads)
    from dem_warp.scene import load_scene
    cfg = load_scene(args.scene, COMMON + args.overrides)
    allv = variants(cfg)
    unknown = [n for n in (args.only or []) if n not in allv]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {list(allv)}")
    chosen = {n: allv[n] for n in (args.only or allv)}
    if args.what == "list":
        for n, (what, over) in chosen.items():
            print(f"{n:14s} {what}\n{'':14s} --set {' --set '.join(over) if over else '(none)'}")
        return 0
    if args.what == "run":
        run(args, cfg, chosen)
        return 0
    return table(args, cfg, chosen)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]) or 0)
