"""Triangle meshes for walls: built in code (boxes, plates, disks, cylinders)
or read from STL (binary or ASCII).  Vertices are in metres.

A wall mesh is treated as one convex body: a particle has at most one
contact with a wall (the closest point of the mesh).  Concave geometry, such
as an open bin, is therefore given as several walls (the bin as five
plates; see :func:`open_box_plates`).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------- builders


def plate(center, u, v):
    """Rectangle with centre ``center`` spanned by half-edge vectors u, v [m].

    Returns (vertices [4,3], triangles [2,3]); the face normal is u x v.
    """
    c, u, v = (np.asarray(a, dtype=np.float64) for a in (center, u, v))
    verts = np.array([c - u - v, c + u - v, c + u + v, c - u + v])
    tris = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return verts, tris


def box(center, half_extents):
    """Closed box, outward-facing triangles.  Returns (vertices [8,3], triangles [12,3])."""
    c = np.asarray(center, dtype=np.float64)
    h = np.asarray(half_extents, dtype=np.float64)
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    verts = c + s * h
    # vertex index = 4*ix + 2*iy + iz
    quads = [
        (0, 1, 3, 2),  # -x
        (4, 6, 7, 5),  # +x
        (0, 4, 5, 1),  # -y
        (2, 3, 7, 6),  # +y
        (0, 2, 6, 4),  # -z
        (1, 5, 7, 3),  # +z
    ]
    tris = []
    for a, b, cc, d in quads:
        tris += [[a, b, cc], [a, cc, d]]
    return verts, np.array(tris, dtype=np.int32)


def cylinder(center, radius, length, axis, segments=32):
    """Closed cylinder (a disk sensor of given thickness) around unit ``axis``."""
    c = np.asarray(center, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    b = np.cross(a, t)
    ang = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = radius * (np.cos(ang)[:, None] * t + np.sin(ang)[:, None] * b)
    top = c + 0.5 * length * a + ring
    bot = c - 0.5 * length * a + ring
    verts = np.vstack([top, bot, c + 0.5 * length * a, c - 0.5 * length * a])
    it, ib = 2 * segments, 2 * segments + 1
    tris = []
    for k in range(segments):
        k1 = (k + 1) % segments
        tris.append([it, k, k1])  # top cap, normal +a
        tris.append([ib, segments + k1, segments + k])  # bottom cap, normal -a
        tris.append([k, segments + k, segments + k1])  # side
        tris.append([k, segments + k1, k1])
    return verts, np.array(tris, dtype=np.int32)


def open_box_plates(lo, hi):
    """The five inner plates (floor and four sides) of an open-topped bin.

    Returns a dict name -> (vertices, triangles), each plate's normal facing
    into the bin.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    c = 0.5 * (lo + hi)
    h = 0.5 * (hi - lo)
    ex, ey, ez = np.eye(3)
    return {
        "floor": plate([c[0], c[1], lo[2]], h[0] * ex, h[1] * ey),
        "wall_x_min": plate([lo[0], c[1], c[2]], h[1] * ey, h[2] * ez),
        "wall_x_max": plate([hi[0], c[1], c[2]], h[2] * ez, h[1] * ey),
        "wall_y_min": plate([c[0], lo[1], c[2]], h[2] * ez, h[0] * ex),
        "wall_y_max": plate([c[0], hi[1], c[2]], h[0] * ex, h[2] * ez),
    }


def parallelogram(vertices, triangles, rtol=1e-6):
    """The corner and edge vectors (c, u, v) [m] when the mesh is one flat parallelogram of two triangles
    (a :func:`plate`, or the same read from STL): the triangles share a diagonal a-b, their other corners c
    and d satisfy a + b = c + d to ``rtol`` of the largest edge, and the area is not zero; then the face is
    {c + s u + t v : 0 <= s, t <= 1} with u = a - c, v = b - c.  Else None.  Vertices as given (the model passes
    its float32 mesh points, so the parallelogram is the mesh's own)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if t.shape != (2, 3):
        return None
    t0, t1 = [[tuple(v[k]) for k in tri] for tri in t]
    shared = [p for p in t0 if p in t1]
    if len(set(shared)) != 2 or len(set(t0)) != 3 or len(set(t1)) != 3:
        return None
    a, b = (np.array(p) for p in shared)
    c = np.array([p for p in t0 if p not in shared][0])
    d = np.array([p for p in t1 if p not in shared][0])
    u, w = a - c, b - c
    size = max(np.linalg.norm(u), np.linalg.norm(w), np.linalg.norm(a - b))
    if size == 0.0 or np.linalg.norm(np.cross(u, w)) <= rtol * size * size:
        return None
    if np.linalg.norm(a + b - c - d) > rtol * size:
        return None
    return c, u, w


# --------------------------------------------------------------------------- STL


def write_stl(path, vertices, triangles, name="dem_warp"):
    """Write a binary STL file (vertices in metres)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    tri = v[t]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, ln, out=np.zeros_like(nrm), where=ln > 0)
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"] = nrm
    rec["v"] = tri
    with open(path, "wb") as fh:
        fh.write(name.encode()[:80].ljust(80, b"\0"))
        fh.write(struct.pack("<I", len(t)))
        fh.write(rec.tobytes())


def read_stl(path, scale=1.0):
    """Read a binary or ASCII STL file; returns (vertices [V,3], triangles [T,3]).

    Duplicate vertices are merged.  ``scale`` converts the file's length unit
    to metres (0.001 for CAD files in mm).
    """
    data = Path(path).read_bytes()
    if len(data) < 84:
        raise ValueError(f"{path}: too short to be an STL file")
    ntri = struct.unpack("<I", data[80:84])[0]
    if len(data) == 84 + 50 * ntri:
        rec = np.frombuffer(data, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")], count=ntri, offset=84)
        tri = rec["v"].astype(np.float64)
    else:
        text = data.decode("ascii", errors="replace").split()
        if not text or text[0].lower() != "solid":
            raise ValueError(f"{path}: neither binary nor ASCII STL")
        coords = []
        for i, w in enumerate(text):
            if w.lower() == "vertex":
                coords.append([float(text[i + 1]), float(text[i + 2]), float(text[i + 3])])
        tri = np.asarray(coords, dtype=np.float64).reshape(-1, 3, 3)
    flat = tri.reshape(-1, 3) * scale
    verts, inverse = np.unique(np.round(flat, 12), axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3).astype(np.int32)
