"""How the 0-moment state meets the board: the gap between the board's faces and the nearest particles.

    python scripts/board_gap.py SCENE [--set k=v ...]

Reads the scene's prepared state (dem-warp prepare writes it) and prints, for the particles in front of the
board's moving face and behind it, how many touch the board, how many lie within 0.1 and 0.5 mm of it, and
the smallest gap: distance to the board's box minus the radius (negative: overlapping).
"""
import argparse
import sys

import numpy as np
import xarray as xr

from dem_warp.factory import prepared_path
from dem_warp.scene import load_scene
from dem_warp.scenebuild import box_distance


def board_gaps(cfg, path=None):
    """{"front": gaps [m], "back": gaps [m]} of the particles in front of and behind the board."""
    with xr.open_dataset(path or prepared_path(cfg)) as ds:
        x, r = ds.x.values, ds.radius.values
    c, half = np.asarray(cfg.board_center), 0.5 * np.asarray(cfg.board.size)
    g = box_distance(x, c, half) - r
    return {"front": g[x[:, 0] > c[0] + half[0]], "back": g[x[:, 0] < c[0] - half[0]]}


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args(argv)
    cfg = load_scene(a.scene, a.overrides)
    for side, g in board_gaps(cfg).items():
        print(f"{side}: {int((g < 0).sum())} particles touch the board, {int((g < 1e-4).sum())} within 0.1 mm, "
              f"{int((g < 5e-4).sum())} within 0.5 mm; smallest gap {g.min() * 1e6:.0f} um")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
