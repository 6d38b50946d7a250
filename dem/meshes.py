"""Box planes, box surface meshes and binary STL files (for scenes and tests)."""
import struct

import numpy as np

from morpho.atomic import atomic_open

__all__ = ["box_planes", "box_mesh", "write_stl"]


def box_planes(lo, hi):
    """Points (6, 3) and inward normals (6, 3) of the faces of the box ``[lo, hi]``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
        raise ValueError("box corners must be 3-vectors with hi > lo")
    pts, nrm = [], []
    for a in range(3):
        e = np.zeros(3)
        e[a] = 1.0
        pts += [lo, hi]
        nrm += [e, -e]
    return np.array(pts), np.array(nrm)


def box_mesh(lo, hi, open_top=True):
    """Triangles of a box surface ``(vertices (8, 3), faces (m, 3))`` (the top face omitted when ``open_top``)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    quads = [(0, 1, 3, 2), (0, 4, 5, 1), (1, 5, 7, 3), (3, 7, 6, 2), (2, 6, 4, 0)]
    if not open_top:
        quads.append((4, 6, 7, 5))
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f, np.int64)


def write_stl(path, vertices, faces):
    """Write a binary STL file (for tests and scenes)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    rec = np.zeros(len(f), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"] = n
    rec["v"] = tri
    with atomic_open(path, "wb") as fh:
        fh.write(b"dem binary stl".ljust(80, b" "))
        fh.write(struct.pack("<I", len(f)))
        fh.write(rec.tobytes())
