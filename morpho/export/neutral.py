"""Neutral tables: CSV (:meth:`GrainLibrary.to_csv`) and the ``morpho-grains`` JSON that
:meth:`morpho.library.GrainLibrary.load` reads back (shapes, density, poses, ids, exact mass properties).
"""
import json

from ..atomic import atomic_write_text
from . import _common
from .registry import ExportFormat, register_format

__all__ = ["export_csv", "export_json"]


def _neutral_rows(library):
    lib = library
    mp = lib.mass_properties()
    rows = []
    gc = lib.geometric_centers() if lib.has_poses else None
    qp = lib.principal_quaternions_world() if lib.has_poses else None
    for i in range(len(lib)):
        r = {"grain_id": lib.grain_ids[i], "shape": lib.shapes[i].to_dict(), "density": lib.density,
             "volume": float(mp["volume"][i]), "mass": float(mp["mass"][i]),
             "centroid_shape_frame": mp["centroid"][i].tolist(),
             "principal_moments": mp["principal_moments"][i].tolist(),
             "principal_rotation_shape_frame": mp["rotation"][i].tolist()}
        if lib.has_poses:
            r.update({"mass_centre": lib.positions[i].tolist(), "quaternion": lib.quaternions[i].tolist(),
                      "geometric_centre": gc[i].tolist(), "principal_quaternion_world": qp[i].tolist()})
        rows.append(r)
    return rows


def export_json(library, output):
    """Neutral JSON (``morpho-grains``): per grain shape, pose (mass centre + shape quaternion), mass properties.

    :meth:`morpho.library.GrainLibrary.load` (and so ``morpho export``) reads it back (shapes, density, poses, ids).
    """
    _common.nonempty(library)
    path = _common.resolve(output, "grains.json")
    doc = {"format": "morpho-grains", "version": 1,
           "conventions": {"position": "world mass centre", "quaternion": "(w, x, y, z), shape frame -> world",
                           "radii": "(rx+, rx-, ry+, ry-, rz+, rz-)", "eps1": "xy exponent", "eps2": "z exponent",
                           "geometric_centre": "world position of the shape-frame origin (octant centre)",
                           "principal_quaternion_world": "principal frame -> world"},
           "grains": _neutral_rows(library)}
    atomic_write_text(path, json.dumps(doc))
    return {"files": [path], "n_grains": len(library)}


def export_csv(library, output):
    """Neutral CSV (:meth:`GrainLibrary.to_csv`: params, poses, exact mass properties, main descriptors)."""
    _common.nonempty(library)
    path = _common.resolve(output, "grains.csv")
    library.to_csv(path)
    return {"files": [path], "n_grains": len(library)}


def _table_writer(export):
    def write(library, output, **options):
        return export(library, output)  # the neutral tables take no options (as before the registry: ignored)

    write.__name__ = write.__qualname__ = export.__name__
    write.__doc__ = export.__doc__
    return write


register_format(ExportFormat(
    "csv", _table_writer(export_csv), description="neutral CSV table (params, poses, mass properties, descriptors)",
    extensions=(".csv",), default_name="grains.csv"))
register_format(ExportFormat(
    "json", _table_writer(export_json), description="neutral morpho-grains JSON (read back by GrainLibrary.load)",
    extensions=(".json",), default_name="grains.json"))
