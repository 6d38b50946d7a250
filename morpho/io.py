"""Read and write point clouds and meshes with explicit length units.

Point clouds: PLY (ASCII and binary) and PCD (ascii, binary; binary_compressed via open3d), XYZ/TXT/CSV (the first
three numeric columns, an optional header line is skipped), NPY/NPZ. The readers are strict: a file shorter than its
header says, a malformed number, a changing column count or a NaN/inf coordinate is a ``ValueError`` naming the file
and the row (the 1-based line of the file and the 1-based data row). Meshes: STL, OBJ, PLY (trimesh); :func:`read_points` on a mesh returns its vertices or, with
``sample=n``, ``n`` area-uniform surface samples.

Units: every reader takes ``units`` (the unit the file is written in: "m", "mm", "um", ... or a factor to metres)
and ``scale`` (a further multiplier); the returned coordinates are ``file_value * unit_factor * scale``. By default
``units=None`` leaves the numbers as stored (no conversion). Writers take the same arguments and divide.
"""
import logging
import os

import numpy as np

from ._atomic import atomic_path
from ._validate import as_points

logger = logging.getLogger(__name__)

__all__ = ["read_points", "write_points", "read_mesh", "write_mesh", "unit_factor", "POINT_FORMATS",
           "MESH_FORMATS"]

POINT_FORMATS = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".npy", ".npz")
MESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb")

_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "micron": 1e-6, "nm": 1e-9, "km": 1e3,
          "in": 0.0254, "ft": 0.3048}


def unit_factor(units=None, scale=1.0):
    """Factor from file values to returned coordinates: ``unit (in metres) * scale`` (1 when ``units`` is None)."""
    if units is None:
        f = 1.0
    elif isinstance(units, str):
        key = units.strip().lower()
        if key not in _UNITS:
            raise ValueError(f"unknown length unit {units!r}; choose one of {sorted(_UNITS)} or give a factor")
        f = _UNITS[key]
    else:
        f = float(units)
    s = float(scale)
    if not (np.isfinite(f) and f > 0 and np.isfinite(s) and s > 0):
        raise ValueError(f"units and scale must give a finite positive factor, got units={units!r}, scale={scale!r}")
    return f * s


def _ext(path):
    return os.path.splitext(os.fspath(path))[1].lower()


def is_mesh_ply(path):
    """True if a PLY file declares faces (a mesh, not a point cloud)."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    end = head.find(b"end_header")
    header = head[:end if end > 0 else len(head)].decode("latin-1", "replace")
    for line in header.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "element" and parts[1] == "face" and parts[2].isdigit() and int(parts[2]) > 0:
            return True
    return False


# ------------------------------------------------------------------------------------------ strict readers
# Every reader below checks that the file holds exactly what its header (or its first data row) announces: a short
# file, a malformed number, a wrong column count or a NaN/inf coordinate is a ValueError naming the file and the row
# (open3d's PLY/PCD readers pad a short file with zeros or leave memory uninitialised, so they are not used for the
# formats parsed here).
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_MAX_HEADER = 1 << 16


def _first_bad_row(values, path, what, first_line=None):
    """Raise naming the first row of ``values`` (n, k) with a NaN or infinite entry."""
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
    if bad.size:
        i = int(bad[0])
        where = f"{what} {i + 1}" if first_line is None else f"line {first_line[i]} ({what} {i + 1})"
        raise ValueError(f"{path}: {where} has a NaN or infinite coordinate: "
                         f"{values[i].tolist()} ({bad.size} such row(s) in all)")


def _parse_rows(lines, path, ncols, what, line_numbers, delimiter=None):
    """Parse text rows of exactly ``ncols`` numbers each; errors name the line (1-based) and the data row."""
    try:
        data = np.loadtxt(lines, delimiter=delimiter, ndmin=2, comments=None, dtype=np.float64)
        if data.shape != (len(lines), ncols):
            raise ValueError("shape")
    except ValueError:
        for k, line in enumerate(lines):
            toks = line.split(delimiter) if delimiter else line.split()
            where = f"{path}: line {line_numbers[k]} ({what} {k + 1})"
            if len(toks) != ncols:
                raise ValueError(f"{where}: expected {ncols} values, found {len(toks)}: {line.strip()[:80]!r}") \
                    from None
            for t in toks:
                try:
                    float(t)
                except ValueError:
                    raise ValueError(f"{where}: {t.strip()[:40]!r} is not a number") from None
        raise ValueError(f"{path}: could not parse the {what}s") from None
    return data


def _ply_header(fh, path):
    """Parse a PLY header: ``(format, elements, n_header_lines)``; elements are ``(name, count, props)`` with
    props ``(name, dtype)`` or ``(name, ("list", count_dtype, item_dtype))``."""
    lines = []
    size = 0
    while True:
        raw = fh.readline()
        if not raw:
            raise ValueError(f"{path}: PLY header has no end_header line")
        size += len(raw)
        if size > _MAX_HEADER:
            raise ValueError(f"{path}: PLY header longer than {_MAX_HEADER} bytes (no end_header?)")
        line = raw.decode("latin-1").strip()
        lines.append(line)
        if line == "end_header":
            break
    if not lines or lines[0] != "ply":
        raise ValueError(f"{path}: not a PLY file (first line {lines[0][:20]!r})")
    fmt = None
    elements = []
    for no, line in enumerate(lines[1:-1], start=2):
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        try:
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[0] == "element":
                elements.append((parts[1], int(parts[2]), []))
            elif parts[0] == "property":
                if not elements:
                    raise ValueError("property before any element")
                if parts[1] == "list":
                    elements[-1][2].append((parts[4], ("list", _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]])))
                else:
                    elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
            else:
                raise ValueError(f"unknown keyword {parts[0]!r}")
        except (IndexError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: bad PLY header line {no}: {line!r} ({exc})") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{path}: unknown PLY format {fmt!r}")
    for name, count, _ in elements:
        if count < 0:
            raise ValueError(f"{path}: PLY element {name!r} has a negative count")
    return fmt, elements, len(lines)


def _read_ply_points(path):
    """Vertices ``(n, 3)`` of a PLY point cloud, strictly checked against the header's vertex count."""
    with open(path, "rb") as fh:
        fmt, elements, n_header = _ply_header(fh, path)
        names = [e[0] for e in elements]
        if "vertex" not in names:
            raise ValueError(f"{path}: PLY file has no vertex element")
        iv = names.index("vertex")
        _, n, props = elements[iv]
        pnames = [p[0] for p in props]
        for c in "xyz":
            if c not in pnames:
                raise ValueError(f"{path}: PLY vertex element has no property {c!r} (has {pnames})")
        if any(isinstance(p[1], tuple) for p in props):
            raise ValueError(f"{path}: PLY vertex element with list properties is not supported")
        if fmt == "ascii":
            text = fh.read().decode("latin-1")
            rows = text.splitlines()
            skip = sum(e[1] for e in elements[:iv])
            lines = rows[skip:skip + n]
            first = n_header + skip + 1
            if len(lines) < n:
                raise ValueError(f"{path}: the header declares {n} vertices but the file ends after "
                                 f"{len(lines)} vertex rows (line {first + len(lines) - 1}); truncated file?")
            numbers = list(range(first, first + n))
            data = _parse_rows(lines, path, len(props), "vertex row", numbers)
            xyz = data[:, [pnames.index(c) for c in "xyz"]]
            _first_bad_row(xyz, path, "vertex row", numbers)
            return xyz
        endian = "<" if fmt == "binary_little_endian" else ">"
        for name, count, eprops in elements[:iv]:
            if any(isinstance(p[1], tuple) for p in eprops):
                raise ValueError(f"{path}: PLY element {name!r} with list properties before the vertices is not "
                                 f"supported")
            fh.seek(count * np.dtype([(p[0], endian + p[1]) for p in eprops]).itemsize, os.SEEK_CUR)
        dt = np.dtype([(p[0], endian + p[1]) for p in props])
        buf = fh.read(n * dt.itemsize)
    if len(buf) < n * dt.itemsize:
        raise ValueError(f"{path}: the header declares {n} vertices but the file holds only "
                         f"{len(buf) // dt.itemsize} complete vertex rows (row {len(buf) // dt.itemsize + 1} is "
                         f"missing or cut); truncated file?")
    rec = np.frombuffer(buf, dtype=dt, count=n)
    xyz = np.column_stack([rec[c].astype(np.float64) for c in "xyz"]) if n else np.zeros((0, 3))
    _first_bad_row(xyz, path, "vertex row")
    return xyz


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd_points(path):
    """Points ``(n, 3)`` of a PCD file (ascii or binary parsed here, binary_compressed via open3d), checked against
    the header's POINTS count."""
    head = {}
    n_header = 0
    with open(path, "rb") as fh:
        while True:
            raw = fh.readline()
            if not raw:
                raise ValueError(f"{path}: PCD header has no DATA line")
            n_header += 1
            if fh.tell() > _MAX_HEADER:
                raise ValueError(f"{path}: PCD header longer than {_MAX_HEADER} bytes (no DATA line?)")
            line = raw.decode("latin-1").strip()
            if not line or line.startswith("#"):
                continue
            key, _, rest = line.partition(" ")
            head[key.upper()] = rest.split()
            if key.upper() == "DATA":
                break
        try:
            fields = head["FIELDS"]
            sizes = [int(x) for x in head.get("SIZE", ["4"] * len(fields))]
            types = head.get("TYPE", ["F"] * len(fields))
            counts = [int(x) for x in head.get("COUNT", ["1"] * len(fields))]
            n = int(head["POINTS"][0]) if "POINTS" in head else int(head["WIDTH"][0]) * int(head["HEIGHT"][0])
            mode = head["DATA"][0].lower()
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(f"{path}: bad PCD header ({exc})") from None
        if not (len(sizes) == len(types) == len(counts) == len(fields)):
            raise ValueError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT have different lengths")
        for c in "xyz":
            if c not in fields:
                raise ValueError(f"{path}: PCD file has no field {c!r} (has {fields})")
        # column of each field's first value in a row
        col, start = {}, 0
        for f, k in zip(fields, counts):
            col[f] = start
            start += k
        if mode == "ascii":
            rows = fh.read().decode("latin-1").splitlines()
            lines = [r for r in rows[:n]]
            if len(lines) < n:
                raise ValueError(f"{path}: the header declares {n} points but the file ends after {len(lines)} "
                                 f"data rows (line {n_header + len(lines)}); truncated file?")
            numbers = list(range(n_header + 1, n_header + 1 + n))
            data = _parse_rows(lines, path, start, "point row", numbers)
            xyz = data[:, [col[c] for c in "xyz"]]
            _first_bad_row(xyz, path, "point row", numbers)
            return xyz
        if mode == "binary":
            try:
                dt = np.dtype([(f, (("<" + _PCD_TYPES[(t.upper(), s)]), (k,))) for f, s, t, k in
                               zip(fields, sizes, types, counts)])
            except KeyError as exc:
                raise ValueError(f"{path}: unsupported PCD field type {exc}") from None
            buf = fh.read(n * dt.itemsize)
            if len(buf) < n * dt.itemsize:
                raise ValueError(f"{path}: the header declares {n} points but the file holds only "
                                 f"{len(buf) // dt.itemsize} complete point rows; truncated file?")
            rec = np.frombuffer(buf, dtype=dt, count=n)
            xyz = np.column_stack([rec[c][:, 0].astype(np.float64) for c in "xyz"]) if n else np.zeros((0, 3))
            _first_bad_row(xyz, path, "point row")
            return xyz
    if mode != "binary_compressed":
        raise ValueError(f"{path}: unknown PCD DATA mode {mode!r}")
    import open3d as o3d
    pc = o3d.io.read_point_cloud(path, remove_nan_points=False, remove_infinite_points=False)
    xyz = np.asarray(pc.points, dtype=np.float64)
    if len(xyz) != n:
        raise ValueError(f"{path}: the header declares {n} points but {len(xyz)} could be read; truncated or "
                         f"corrupt file?")
    _first_bad_row(xyz, path, "point row")
    return xyz


def _read_text(path):
    """The first three columns of a whitespace- or comma-separated table (one optional header line; lines
    starting with ``#`` and blank lines are skipped); every data row must have the same number of numbers."""
    try:
        with open(path, "r", encoding="utf-8") as fh:
            text = fh.read()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); a point table must be "
                         f"plain numbers (save it as UTF-8 or ASCII)") from None
    numbered = [(k, ln) for k, ln in enumerate(text.splitlines(), start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{path}: no data rows")
    first = numbered[0][1]
    delim = "," if ("," in first or _ext(path) == ".csv") else None
    try:
        [float(t) for t in (first.split(delim) if delim else first.split())]
    except ValueError:
        numbered = numbered[1:]  # a header line
        if not numbered:
            raise ValueError(f"{path}: no data rows after the header line") from None
    ncols = len(numbered[0][1].split(delim) if delim else numbered[0][1].split())
    if ncols < 3:
        raise ValueError(f"{path}: line {numbered[0][0]}: need at least three numeric columns (x, y, z), "
                         f"found {ncols}")
    numbers = [k for k, _ in numbered]
    data = _parse_rows([ln for _, ln in numbered], path, ncols, "data row", numbers, delimiter=delim)
    _first_bad_row(data[:, :3], path, "data row", numbers)
    return data[:, :3]


def read_points(path, units=None, scale=1.0, sample=None, seed=0):
    """Read a point cloud (or a mesh's vertices / surface samples).

    Parameters
    ----------
    path : str or os.PathLike
    units : str or float, optional
        Unit of the numbers in the file ("m", "mm", "um", ...) or its size in metres.
    scale : float
        Extra factor.
    sample : int, optional
        For meshes: draw this many area-uniform surface points instead of returning the vertices.
    seed : int
        Seed of the surface sampling.

    Returns
    -------
    (n, 3) float64
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such point cloud: {path}")
    ext = _ext(path)
    f = unit_factor(units, scale)
    if ext in (".stl", ".obj", ".off", ".glb") or (ext == ".ply" and (sample or is_mesh_ply(path))):
        mesh = read_mesh(path)
        if sample:
            pts, _ = sample_mesh(mesh, int(sample), seed)
        else:
            pts = np.asarray(mesh.vertices, dtype=np.float64)
    elif ext == ".ply":
        pts = _read_ply_points(path)
        if len(pts) == 0:
            raise ValueError(f"{path}: no points could be read")
    elif ext == ".pcd":
        pts = _read_pcd_points(path)
        if len(pts) == 0:
            raise ValueError(f"{path}: no points could be read")
    elif ext in (".xyz", ".txt", ".csv", ".pts"):
        pts = _read_text(path)
    elif ext == ".npy":
        pts = np.load(path, allow_pickle=False)
    elif ext == ".npz":
        with np.load(path, allow_pickle=False) as z:
            key = "points" if "points" in z.files else z.files[0]
            pts = z[key]
    else:
        raise ValueError(f"unsupported point-cloud format {ext!r}; supported: {POINT_FORMATS + MESH_FORMATS}")
    return as_points(pts, name=os.path.basename(path)) * f


def sample_mesh(mesh, n, seed):
    """``n`` points sampled uniformly on a mesh surface (seeded): ``(points (n, 3) float, face index (n,) int)``."""
    import trimesh
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64), face


def read_mesh(path, units=None, scale=1.0):
    """Read a triangle mesh (STL, OBJ, PLY, OFF) with trimesh, scaled to the requested units.

    Returns
    -------
    trimesh.Trimesh
    """
    import trimesh

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such mesh: {path}")
    mesh = trimesh.load(path, force="mesh", process=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: not a triangle mesh")
    f = unit_factor(units, scale)
    if f != 1.0:
        mesh.apply_scale(f)
    return mesh


def _atomic(path, writer):
    with atomic_path(path) as tmp:
        writer(tmp)


def write_points(path, points, units=None, scale=1.0):
    """Write a point cloud atomically (PLY/PCD via open3d, XYZ/TXT/CSV, NPY, NPZ key ``points``).

    Coordinates are divided by ``unit_factor(units, scale)`` so that :func:`read_points` with the same arguments
    returns the input.
    """
    p = as_points(points) / unit_factor(units, scale)
    ext = _ext(path)

    def w(tmp):
        if ext in (".ply", ".pcd"):
            import open3d as o3d
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(p)))
            if not o3d.io.write_point_cloud(tmp, pc, write_ascii=False):
                raise OSError(f"open3d could not write {path}")
        elif ext in (".xyz", ".txt", ".pts"):
            np.savetxt(tmp, p, fmt="%.17g")
        elif ext == ".csv":
            np.savetxt(tmp, p, fmt="%.17g", delimiter=",", header="x,y,z", comments="")
        elif ext == ".npy":
            with open(tmp, "wb") as fh:
                np.save(fh, p)
        elif ext == ".npz":
            with open(tmp, "wb") as fh:
                np.savez(fh, points=p)
        else:
            raise ValueError(f"unsupported point-cloud format {ext!r}; supported: {POINT_FORMATS}")

    _atomic(path, w)


def write_mesh(path, mesh, units=None, scale=1.0):
    """Write a trimesh.Trimesh atomically (format from the extension), coordinates divided by the unit factor."""
    m = mesh.copy()
    f = unit_factor(units, scale)
    if f != 1.0:
        m.apply_scale(1.0 / f)
    ext = _ext(path)
    if ext not in MESH_FORMATS:
        raise ValueError(f"unsupported mesh format {ext!r}; supported: {MESH_FORMATS}")
    _atomic(path, lambda tmp: m.export(tmp, file_type=ext[1:]))
