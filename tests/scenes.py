"""A tiny scene with the study's structure, derived from scenes/quickstart.toml."""
from pathlib import Path

from dem_warp.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "scenes" / "quickstart.toml"

TINY = [
    "bin.size=[0.16, 0.08, 0.10]", "bin.stl_dir=''",
    "soil.radius=0.006", "soil.depth=0.04", "soil.bonds.radius=0.0072",
    "board.size=[0.005, 0.03, 0.024]", "board.center_height=0.03", "board.position=0.04",
    "board.amplitude=0.002", "board.frequency=30.0",
    "sensor.distance=0.04",
    "probes.distances=[0.0, 0.02, 0.07]", "probes.radius=0.012",
    "time.duration=0.2", "time.sensor_relax_time=0.02", "time.checkpoint_interval=0.05",
    "prepare.settle_time=0.3", "prepare.relax_time=0.03",
    # the tests' bed as it was before the quickstart got fill_speed = 0.5 m/s and dt = 2.5e-5 s: the
    # calibration's and compaction's checks were derived on it (test_factory checks both fills)
    "prepare.fill_speed=0", "time.dt=3e-5",
    "output.snapshot_cycle=2", "output.snapshot_phases=[0.0, 0.25]",
]


def tiny(tmp, extra=()):
    return load_scene(QUICKSTART, TINY + [f"output.dir='{tmp}/runs'", f"output.prepared_dir='{tmp}/prepared'"] + list(extra))
