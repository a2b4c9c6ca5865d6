"""Turn a :class:`SceneConfig` into walls and a model builder.

Geometry comes from STL files in the scene's ``bin.stl_dir`` (floor.stl,
wall_x_min.stl, wall_x_max.stl, wall_y_min.stl, wall_y_max.stl, board.stl,
sensor.stl; metres; board and sensor centred at the origin, the sensor's
axis along x).  ``write_geometry`` (``dem-warp geometry SCENE``) generates
them from the scene's dimensions; replace them with your own CAD exports.
Without an STL folder the same shapes are built in code.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import geometry
from .model import ModelBuilder, Motion, Wall
from .scene import SceneConfig

BIN_PARTS = ("floor", "wall_x_min", "wall_x_max", "wall_y_min", "wall_y_max")


def shapes(cfg: SceneConfig) -> dict:
    """Built-in shapes: bin plates (in place), board and sensor (centred at the origin)."""
    out = dict(geometry.open_box_plates([0, 0, 0], cfg.bin.size))
    out["board"] = geometry.box([0, 0, 0], 0.5 * np.asarray(cfg.board.size))
    out["sensor"] = geometry.cylinder([0, 0, 0], 0.5 * cfg.sensor.diameter, cfg.sensor.thickness, [1, 0, 0], 32)
    return out


def write_geometry(cfg: SceneConfig, folder: Path | None = None) -> Path:
    """Write the scene's STL files (bin walls, board, sensor) into ``folder`` (default the scene's bin.stl_dir);
    returns the folder."""
    folder = Path(folder) if folder else cfg.base_dir() / (cfg.bin.stl_dir or f"geometry/{cfg.name}")
    folder.mkdir(parents=True, exist_ok=True)
    for name, (v, t) in shapes(cfg).items():
        geometry.write_stl(folder / f"{name}.stl", v, t, name=f"dem_warp {cfg.name} {name}")
    return folder


def load_shapes(cfg: SceneConfig) -> dict:
    """The scene's wall meshes by name (vertices [m], triangles): the generated shapes, each replaced by the STL
    of the same name in bin.stl_dir where there is one, the board by board.stl when given."""
    sh = shapes(cfg)
    if cfg.bin.stl_dir:
        folder = cfg.base_dir() / cfg.bin.stl_dir
        for name in list(sh):
            p = folder / f"{name}.stl"
            if p.exists():
                sh[name] = geometry.read_stl(p)
    if cfg.board.stl:
        sh["board"] = geometry.read_stl(cfg.base_dir() / cfg.board.stl)
    return sh


def add_materials(b: ModelBuilder, cfg: SceneConfig):
    """Add the scene's materials and interactions to the builder ``b``."""
    for m in cfg.materials.values():
        b.add_material(m)
    for a, c, it in cfg.interactions:
        b.set_interaction(a, c, it)


def add_walls(b: ModelBuilder, cfg: SceneConfig, *, moving: bool, start_time: float = 0.0, sensor: bool):
    """Bin plates, the board (moving or fixed) and optionally the sensor.

    The board's +x face and the sensor's -x face are sensing faces (the
    board face gives the pressure at distance 0)."""
    sh = load_shapes(cfg)
    for name in BIN_PARTS:
        v, t = sh[name]
        b.add_wall(Wall(name, v, t, cfg.bin.material))
    v, t = sh["board"]
    bd = cfg.board
    motion = Motion(kind="sine", amplitude=bd.amplitude, direction=bd.direction, frequency=bd.frequency,
                    start_time=start_time) if moving else Motion()
    b.add_wall(Wall("board", np.asarray(v) + np.asarray(cfg.board_center), t, bd.material, motion=motion,
                    sense_normal=(1.0, 0.0, 0.0), sense_area=bd.size[1] * bd.size[2]))
    if sensor:
        v, t = sh["sensor"]
        se = cfg.sensor
        smotion = Motion()
        if moving and se.motion == "free":  # free once grown (runner: growth over half the relaxation)
            volume = math.pi * (0.5 * se.diameter) ** 2 * se.thickness
            grown = 0.0 if cfg.sensor_in_prepare else 0.5 * cfg.time.sensor_relax_time
            smotion = Motion(kind="free", mass=b.materials.materials[b.materials.id(se.material)].density * volume, start_time=grown)
        b.add_wall(Wall("sensor", np.asarray(v) + np.asarray(cfg.sensor_center()), t, se.material, motion=smotion,
                        sense_normal=(-1.0, 0.0, 0.0), sense_area=math.pi * (0.5 * se.diameter) ** 2))


def box_distance(x, center, half):
    """Distance from points x [n,3] to an axis-aligned box (negative inside)."""
    d = np.abs(x - np.asarray(center)) - np.asarray(half)
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(d.max(axis=1), 0.0)
    return outside + inside


def cylinder_distance_x(x, center, radius, length):
    """Distance from points to a cylinder with axis along x (negative inside)."""
    c = np.asarray(center)
    dx = np.abs(x[:, 0] - c[0]) - 0.5 * length
    dr = np.hypot(x[:, 1] - c[1], x[:, 2] - c[2]) - radius
    outside = np.hypot(np.maximum(dx, 0), np.maximum(dr, 0))
    inside = np.minimum(np.maximum(dx, dr), 0.0)
    return outside + inside


def scene_bond_params(cfg: SceneConfig):
    """The scene's bond parameters (soil.bonds) as BondParams, or None without enabled bonds: the one
    place a scene's bonds become the solver's (validated by the scene already, and by bond_params)."""
    from .bonds import bond_params
    b = cfg.soil.bonds
    if b is None or not b.enabled:
        return None
    return bond_params(b.normal_stiffness, b.shear_stiffness, b.critical_normal_stress, b.critical_shear_stress,
                       b.radius)
