"""Mesh exports: one STL, PLY or OBJ file per grain (``grain_<id>.<fmt>``, world pose, or the shape frame when the
library has no poses), and the mesh size limits shared with the VTP export (:data:`MAX_MESH_RESOLUTION`, the memory
estimate that refuses an export which cannot fit).
"""
import logging
import os

import numpy as np

from ..atomic import atomic_write_bytes
from ..transforms import quaternion_to_matrix
from ..vtk import grain_mesh_list
from . import _common
from .registry import ExportFormat, register_format

logger = logging.getLogger(__name__)

__all__ = ["MAX_MESH_RESOLUTION", "MESH_FORMATS", "export_meshes", "mesh_file_name", "mesh_memory_estimate",
           "check_mesh_resolution", "grain_meshes", "available_memory"]

#: the per-grain mesh formats (file extension = format name, written by trimesh)
MESH_FORMATS = ("stl", "ply", "obj")

#: largest mesh resolution the exports accept (12 resolution^2 triangles per grain: 12.6 million at 1024)
MAX_MESH_RESOLUTION = 1024

#: bytes per resolution^2 of the mesh exports, measured (tracemalloc) at resolution 80: a transient part (one
#: grain's mesh being built) and a part per grain (the meshes kept until written; for vtp also the merged copy and
#: the ASCII text), rounded up
_MESH_BYTES = {"vtp": (6144, 8192), "mesh": (5120, 4096)}


def available_memory():
    """Bytes of memory available to this process (MemAvailable of /proc/meminfo, else the physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def mesh_memory_estimate(n_grains, resolution, fmt="stl"):
    """Estimated peak memory (bytes) of a mesh export (``fmt`` stl/ply/obj or vtp) of ``n_grains`` grains."""
    transient, per_grain = _MESH_BYTES["vtp" if fmt == "vtp" else "mesh"]
    return (transient + per_grain * int(n_grains)) * int(resolution) ** 2


def check_mesh_resolution(library, resolution, fmt):
    """Refuse a resolution that is not an integer in [2, MAX_MESH_RESOLUTION] or whose export cannot fit in the
    available memory (the message names the estimated size)."""
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise TypeError(f"resolution must be an integer, got {resolution!r}")
    r = int(resolution)
    n = len(library)
    est = mesh_memory_estimate(n, r, fmt)
    what = (f"{fmt} export of {n} grains at resolution {r} ({12 * r * r:,} triangles per grain) would need about "
            f"{est / 2 ** 30:.3g} GiB of memory")
    if r < 2:
        raise ValueError(f"resolution must be >= 2 (intervals per cube edge), got {r}")
    if r > MAX_MESH_RESOLUTION:
        raise ValueError(f"resolution must be <= {MAX_MESH_RESOLUTION}, got {r}: the {what}")
    avail = available_memory()
    if avail is not None and est > avail:
        raise ValueError(f"the {what}, more than the {avail / 2 ** 30:.3g} GiB available; lower the resolution "
                         f"or export fewer grains")
    return r


def grain_meshes(library, resolution, frame):
    """Per-grain ``(vertices, faces)`` of a library (world frame when it has poses), via :mod:`morpho.vtk`."""
    posed = library.has_poses and frame == "world"
    if frame == "world" and not library.has_poses:
        logger.info("library has no poses: meshes are written in the shape frames")
    if not posed:
        return grain_mesh_list(library.shapes, resolution=int(resolution))
    R = quaternion_to_matrix(library.quaternions)
    c = library.mass_properties()["centroid"]
    # geometric centre (octant origin) of each grain: mass centre minus the rotated centroid
    centres = library.positions - np.einsum("nij,nj->ni", R, c)
    return grain_mesh_list(library.shapes, centres, library.quaternions, int(resolution))


def export_meshes(library, output, fmt="stl", resolution=24, frame="world"):
    """One mesh file per grain (``grain_<id>.<fmt>``, fmt in stl/ply/obj) in ``output`` (a folder)."""
    import trimesh

    if fmt not in MESH_FORMATS:
        raise ValueError(f"mesh format must be stl, ply or obj, got {fmt!r}")
    if frame not in ("world", "shape"):
        raise ValueError(f"frame must be 'world' or 'shape', got {frame!r}")
    _common.nonempty(library)
    resolution = check_mesh_resolution(library, resolution, fmt)
    names = {}
    for gid in library.grain_ids:
        names.setdefault(mesh_file_name(gid, fmt), []).append(gid)
    clash = [ids for ids in names.values() if len(ids) > 1]
    if clash:
        raise ValueError(f"grain ids {', '.join(repr(g) for g in clash[0])} give the same mesh file name "
                         f"{mesh_file_name(clash[0][0], fmt)!r} ({len(clash)} such clash(es)); make the ids unique")
    folder = os.fspath(output)
    os.makedirs(folder, exist_ok=True)
    files = []
    for gid, (v, f) in zip(library.grain_ids, grain_meshes(library, resolution, frame)):
        path = os.path.join(folder, mesh_file_name(gid, fmt))
        data = trimesh.Trimesh(vertices=v, faces=f, process=False).export(file_type=fmt)
        atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())
        files.append(path)
    return {"files": files, "n_grains": len(library)}


def mesh_file_name(grain_id, fmt):
    """File name of one grain's mesh in :func:`export_meshes`."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(grain_id))
    return f"grain_{safe}.{fmt}"


def _writer(fmt):
    def write(library, output, **options):
        return export_meshes(library, output, fmt=fmt, **options)

    write.__name__ = write.__qualname__ = f"export_{fmt}"
    write.__doc__ = f"{fmt.upper()} meshes, one file per grain: :func:`export_meshes` with ``fmt={fmt!r}``."
    return write


def _targets(fmt):
    def targets(library, output):
        out = _common.folder_only(output, fmt, "one file per grain into a folder")
        return [os.path.join(out, mesh_file_name(g, fmt)) for g in library.grain_ids], []

    return targets


for _fmt in MESH_FORMATS:
    register_format(ExportFormat(
        _fmt, _writer(_fmt), description=f"one {_fmt.upper()} mesh file per grain", options=("resolution",),
        extensions=(f".{_fmt}",), targets=_targets(_fmt), manifest_folder=os.fspath))
