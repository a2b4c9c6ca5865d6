"""The largest pressure in each whole drive cycle of runs, complete or stopped: is the answer steady yet?

    python scripts/cycle_peaks.py LABEL=RUN.nc [LABEL=RUN.nc ...] [--reference LABEL] [--cycle K]
                                  [--csv OUT.csv] [--plot OUT.png]

For each run (a run file as `dem-warp run` writes it, also one stopped early: the samples written so far),
prints a table of kPa, one row per whole cycle (1: the transient), one column per channel, with the largest
board force [N] of the cycle (and a free sensor's largest displacements [mm]) and the bonds intact at the
record's end.  ``--reference``: also the ratio of
every run's cycle K (default: the last whole cycle all runs hold) to the reference's.  ``--csv``: the
tables in long form; ``--plot``: the cycle-K maxima against distance, one line per run.
"""
import argparse
import sys

import numpy as np
import pandas as pd
import xarray as xr

from dem_warp.analysis import cycle_maxima

SENSOR_COLUMNS = ["sensor_x_mm", "sensor_sink_mm"]
"""A free sensor's displacement columns [mm]."""
EXTRA = ["board_force_N"] + SENSOR_COLUMNS
"""The table's columns that are not a channel's pressure."""


def cycle_table(ds):
    """DataFrame: rows = whole cycles (1 = transient), columns = channel distances [mm] (kPa), plus
    ``board_force_N`` (the cycle's largest |board force| [N]) and, for a sensor that moves
    (``sensor.motion = "free"``), ``sensor_x_mm`` / ``sensor_sink_mm`` (the cycle's largest |x| displacement
    and largest downward displacement of the sensor from its place at the vibration's start [mm])."""
    f = float(ds.attrs["frequency"])
    cm = cycle_maxima(ds.pressure, f)
    tab = pd.DataFrame(cm.values / 1e3, index=pd.Index(cm.cycle.values, name="cycle"),
                       columns=[int(round(d * 1e3)) for d in ds.distance.values])
    if "board_force" in ds:
        tab["board_force_N"] = cycle_maxima(np.abs(ds.board_force), f).values
    if "sensor_displacement" in ds and np.any(ds.sensor_displacement.values != 0.0):
        u = ds.sensor_displacement
        tab["sensor_x_mm"] = 1e3 * cycle_maxima(np.abs(u.sel(axis="x")), f).values
        tab["sensor_sink_mm"] = 1e3 * cycle_maxima(-u.sel(axis="z"), f).values
    return tab


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN.nc")
    ap.add_argument("--reference", help="label of the run the others are compared with")
    ap.add_argument("--cycle", type=int, help="the cycle compared and plotted (default: the last all runs hold)")
    ap.add_argument("--csv")
    ap.add_argument("--plot")
    a = ap.parse_args(argv)
    tables, rows = {}, []
    for item in a.runs:
        label, sep, path = item.partition("=")
        if not sep or not path:
            ap.error(f"run {item!r}: give it as LABEL=RUN.nc")
        with xr.open_dataset(path) as ds:
            tab = cycle_table(ds)
            bonds = (int(ds.bond_count[-1]), int(ds.attrs.get("bond_count_initial", -1))) if "bond_count" in ds else None
            span = float(ds.time[-1])
        tables[label] = tab
        print(f"\n{label} ({path}: {span:.3f} s recorded, {len(tab)} whole cycles"
              + (f"; bonds intact {bonds[0]} of {bonds[1]}" if bonds else "") + "), kPa:")
        print(tab.to_string(formatters={c: ("{:.1f}".format if c in SENSOR_COLUMNS else "{:.0f}".format) for c in tab.columns}))
        for k, r in tab.iterrows():
            rows += [{"run": label, "cycle": k, "distance_mm": d, "peak_kPa": v} for d, v in r.items()
                     if not isinstance(d, str)]
            extra = {c: r[c] for c in EXTRA if c in r}
            if extra:
                rows.append({"run": label, "cycle": k, "distance_mm": np.nan, "peak_kPa": np.nan, **extra})
    k = a.cycle or min(len(t) for t in tables.values())
    if a.reference:
        if a.reference not in tables:
            ap.error(f"--reference {a.reference!r}: no run of that label (labels: {', '.join(tables)})")
        ref = tables[a.reference].loc[k].drop(SENSOR_COLUMNS, errors="ignore")  # pressures and the board's force
        print(f"\ncycle {k}, ratio to {a.reference}:")
        print(pd.DataFrame({lab: t.loc[k].reindex(ref.index) / ref for lab, t in tables.items() if k in t.index})
              .T.round(2).to_string())
    if a.csv:
        pd.DataFrame(rows).to_csv(a.csv, index=False)
    if a.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for lab, t in tables.items():
            if k in t.index:
                s = t.loc[k].drop(EXTRA, errors="ignore")
                ax.semilogy(s.index.astype(float), s.values, "o-", label=f"{lab} (board force {t.loc[k].get('board_force_N', np.nan):.0f} N)")
        ax.axhline(5.0, color="0.5", ls="--", lw=1, label="5 kPa cut-off")
        ax.set_xlabel("distance from the board face [mm]")
        ax.set_ylabel(f"largest pressure in drive cycle {k} [kPa]")
        ax.set_title(f"Peak pressure against distance, cycle {k} of each run")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=120)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
