"""VTP export: one merged triangulated PolyData of all grains (``grain_id`` cell array, world pose) for ParaView,
written by :mod:`morpho.vtk` (ASCII, double precision).
"""
from .. import vtk as _vtk
from ..vtk import merge_meshes
from . import _common
from .meshes import check_mesh_resolution, grain_meshes
from .registry import ExportFormat, register_format

__all__ = ["export_vtp", "write_vtp"]


def write_vtp(path, vertices, faces, cell_data=None, point_data=None, encoding="ascii", precision="double"):
    """Write one triangulated PolyData ``.vtp``: :func:`morpho.vtk.write_vtp` with this module's defaults (ASCII,
    double precision).

    Parameters
    ----------
    path : str or Path
    vertices : (nv, 3) float
    faces : (nf, 3) int
    cell_data : dict of str -> (nf,) or (nf, k) array, optional
    point_data : dict of str -> (nv,) or (nv, k) array, optional
    encoding : {"ascii", "binary"}
    precision : {"double", "single"}
    """
    _vtk.write_vtp(path, vertices, faces, cell_data=cell_data, point_data=point_data, encoding=encoding,
                   precision=precision)


def export_vtp(library, output, resolution=16, frame="world"):
    """One merged ``.vtp`` of all grains with a ``grain_id`` cell array (index in the library) for ParaView."""
    _common.nonempty(library)
    if frame not in ("world", "shape"):
        raise ValueError(f"frame must be 'world' or 'shape', got {frame!r}")
    resolution = check_mesh_resolution(library, resolution, "vtp")
    path = _common.resolve(output, "grains.vtp")
    v, f, gid = merge_meshes(grain_meshes(library, resolution, frame))
    write_vtp(path, v, f, {"grain_id": gid})
    return {"files": [path], "n_grains": len(library)}


register_format(ExportFormat(
    "vtp", export_vtp, description="one merged VTP PolyData of all grains (ParaView)", options=("resolution",),
    extensions=(".vtp",), default_name="grains.vtp"))
