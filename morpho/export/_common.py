"""Helpers shared by the export formats (package-private; imported as a module: ``from . import _common``).

Input checks (a library with grains, poses), escaping of grain ids in comments, the number format of the text
input files, output path resolution (a file or a folder) and the default planned outputs of a single-file format.
"""
import json
import logging
import os

import numpy as np

logger = logging.getLogger(__name__)


def nonempty(library):
    """Refuse a library without grains (every export needs at least one)."""
    if len(library) == 0:
        raise ValueError("library has no grains: nothing to export")
    return library


def comment_text(text):
    """``text`` (e.g. a grain id) made safe inside one comment line of a text input file (LIGGGHTS, LAMMPS, YADE):
    control characters (newlines, tabs, NUL ...), non-ASCII characters, quotes and backslashes are escaped as in a
    JSON string, so ``"a\nb"`` is written ``a\\nb`` and a comment never spills onto the next line."""
    return json.dumps(str(text), ensure_ascii=True)[1:-1]


def posed(library, seed=0):
    """The library itself when it has poses, else a copy on grid poses (:meth:`GrainLibrary.with_grid_poses`)."""
    nonempty(library)
    if library.has_poses:
        return library
    logger.info("library has no poses: placing the grains on a grid with random orientations (seed %s)", seed)
    return library.with_grid_poses(seed=seed)


def velocities(v, n):
    """(n, 3) initial velocities from one (3,) vector or an (n, 3) array."""
    a = np.asarray(v, dtype=np.float64)
    if a.shape == (3,):
        a = np.tile(a, (n, 1))
    if a.shape != (n, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"initial_velocity must be (3,) or ({n}, 3) finite values, got shape {np.shape(v)}")
    return a


def floor_z(library):
    """Height (m) of the lowest point of the grains' bounding spheres."""
    return float(np.min(library.positions[:, 2] - library.bounding_radii()))


def num(x):
    """A number as written in the text input files: ``repr(float(x))`` (shortest round-trip, SI units)."""
    return repr(float(x))


def is_folder_output(output):
    """Whether ``output`` names a folder (ends with a separator, is a folder, or has no extension)."""
    output = os.fspath(output)
    return output.endswith(os.sep) or os.path.isdir(output) or not os.path.splitext(output)[1]


def resolve(output, default_name):
    """The file an export writes: ``output`` itself, or ``output/default_name`` when ``output`` is a folder
    (created, as is the parent folder of a file)."""
    output = os.fspath(output)
    if is_folder_output(output):
        os.makedirs(output, exist_ok=True)
        return os.path.join(output, default_name)
    os.makedirs(os.path.dirname(os.path.abspath(output)), exist_ok=True)
    return output


def single_file_targets(output, default_name):
    """Planned outputs ``(files, folders)`` of a format that writes one file: ``output`` or
    ``output/default_name``; without a default name, a folder output is claimed as a whole."""
    out = os.fspath(output)
    if default_name is None:
        return ([], [out]) if is_folder_output(out) else ([out], [])
    return [os.path.join(out, default_name) if is_folder_output(out) else out], []


def folder_only(output, fmt, what):
    """Refuse an existing file as the output folder of a format that writes a folder (``what`` says what)."""
    out = os.fspath(output)
    if os.path.exists(out) and not os.path.isdir(out):
        raise FileExistsError(f"--format {fmt} writes {what}, and {out} is an existing file; choose a folder")
    return out
