"""VTK XML PolyData (``.vtp``) and ParaView collections (``.pvd``), without the ``vtk`` package.

The one VTP implementation of the project: :func:`morpho.export.export_vtp` and the frames of
:class:`dem.writers.VTPWriter` both write through :func:`write_vtp`, and both mesh their grains with
:func:`grain_meshes` (which caches the shape-frame mesh of each distinct shape).

* :func:`write_vtp` -- one triangulated ``PolyData`` piece with optional cell and point arrays, in VTK's XML
  ``"binary"`` (base64, UInt64 headers) or ``"ascii"`` encoding, single or double precision; written atomically;
* :func:`read_vtp` -- reads such files back (both encodings, UInt32 or UInt64 headers, Int32/Int64/Float32/Float64);
* :func:`write_pvd` -- a ParaView collection indexing frames by time;
* :func:`grain_meshes`, :func:`grain_mesh_list`, :func:`shape_mesh`, :func:`merge_meshes` -- world-frame triangle
  meshes of posed grains.
"""
import base64
import collections
import os
import re
import threading
import xml.etree.ElementTree as ET

import numpy as np

from ._atomic import atomic_write_text
from .shape import PolySuperellipsoid
from .transforms import quaternion_to_matrix

__all__ = ["write_vtp", "read_vtp", "write_pvd", "grain_meshes", "grain_mesh_list", "merge_meshes", "shape_mesh",
           "clear_mesh_cache", "set_mesh_cache_limit", "ENCODINGS", "PRECISIONS", "write_lines_vtp", "read_lines_vtp"]

ENCODINGS = ("binary", "ascii")
#: precision -> (VTK float type, NumPy float type, VTK integer type, NumPy integer type)
PRECISIONS = {"single": ("Float32", np.float32, "Int32", np.int32),
              "double": ("Float64", np.float64, "Int64", np.int64)}
_VTK_TYPES = {"Float32": np.float32, "Float64": np.float64, "Int8": np.int8, "UInt8": np.uint8,
              "Int16": np.int16, "UInt16": np.uint16, "Int32": np.int32, "UInt32": np.uint32,
              "Int64": np.int64, "UInt64": np.uint64}
_NAME = re.compile(r"^[A-Za-z0-9_.+\- ]+$")


# ------------------------------------------------------------------------------------------------ meshes
_MESH_CACHE = collections.OrderedDict()
_MESH_CACHE_BYTES = [0]
_MESH_CACHE_LIMIT = 512 * 2 ** 20  # bytes of cached vertex + face arrays (least recently used evicted first)
_MESH_LOCK = threading.Lock()


def clear_mesh_cache():
    """Empty the cache of shape-frame meshes used by :func:`shape_mesh`."""
    with _MESH_LOCK:
        _MESH_CACHE.clear()
        _MESH_CACHE_BYTES[0] = 0


def set_mesh_cache_limit(nbytes):
    """Set the size bound of the mesh cache (bytes of vertex and face arrays; default 512 MiB, about 30000 grains
    at resolution 6) and evict the least recently used meshes beyond it; returns the previous bound."""
    global _MESH_CACHE_LIMIT
    if isinstance(nbytes, bool) or not isinstance(nbytes, (int, np.integer)) or nbytes < 0:
        raise ValueError(f"nbytes must be a non-negative integer, got {nbytes!r}")
    with _MESH_LOCK:
        old, _MESH_CACHE_LIMIT = _MESH_CACHE_LIMIT, int(nbytes)
        while _MESH_CACHE and _MESH_CACHE_BYTES[0] > _MESH_CACHE_LIMIT:
            _, (ov, of) = _MESH_CACHE.popitem(last=False)
            _MESH_CACHE_BYTES[0] -= ov.nbytes + of.nbytes
    return old


def _shape_row(shape):
    params = getattr(shape, "params", None)
    row = np.asarray(params if params is not None else shape, dtype=np.float64)
    if row.shape != (8,):
        raise ValueError(f"a shape must be a PolySuperellipsoid or an (8,) row, got shape {row.shape}")
    return row


def shape_mesh(shape, resolution):
    """Shape-frame triangle mesh of one shape, cached by its parameters and the resolution.

    Parameters
    ----------
    shape : PolySuperellipsoid or (8,) float
        ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``.
    resolution : int
        Mesh intervals per cube edge (12 resolution^2 triangles), see :meth:`morpho.PolySuperellipsoid.mesh`.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        Read-only arrays shared with the cache.
    """
    row = _shape_row(shape)
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}")
    key = (tuple(np.round(row, 15).tolist()), int(resolution))
    with _MESH_LOCK:
        hit = _MESH_CACHE.get(key)
        if hit is not None:
            _MESH_CACHE.move_to_end(key)
            return hit
    m = PolySuperellipsoid.from_params(row).mesh(int(resolution))
    v = np.array(m.vertices, dtype=np.float64)
    f = np.array(m.faces, dtype=np.int64)
    v.flags.writeable = False
    f.flags.writeable = False
    with _MESH_LOCK:
        if key not in _MESH_CACHE:
            _MESH_CACHE[key] = (v, f)
            _MESH_CACHE_BYTES[0] += v.nbytes + f.nbytes
            while _MESH_CACHE_BYTES[0] > _MESH_CACHE_LIMIT and len(_MESH_CACHE) > 1:
                _, (ov, of) = _MESH_CACHE.popitem(last=False)
                _MESH_CACHE_BYTES[0] -= ov.nbytes + of.nbytes
    return v, f


def grain_mesh_list(shapes, centres=None, quaternions=None, resolution=6, _copy=True):
    """Triangle meshes of many grains, one ``(vertices, faces)`` pair per grain.

    Parameters
    ----------
    shapes : (N, 8) float or sequence of PolySuperellipsoid
    centres : (N, 3) float, optional
        Geometric centres (octant origins) in the world; None leaves the meshes in their shape frames.
    quaternions : (N, 4) float, optional
        Shape-frame orientations (w, x, y, z); None means unrotated.
    resolution : int
        Mesh intervals per cube edge (12 resolution^2 triangles per grain).

    Returns
    -------
    list of ((V_k, 3) float64, (F_k, 3) int64)
    """
    if isinstance(shapes, np.ndarray) or (len(shapes) and not hasattr(shapes[0], "params")):
        rows = np.asarray(shapes, dtype=np.float64)
        rows = rows.reshape(1, 8) if rows.shape == (8,) else rows
        if rows.ndim != 2 or (len(rows) and rows.shape[1] != 8):
            raise ValueError(f"shapes must be (N, 8), got shape {rows.shape}")
    else:
        rows = [_shape_row(s) for s in shapes]
    n = len(rows)
    if centres is not None:
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        if len(centres) != n:
            raise ValueError(f"centres has {len(centres)} rows, expected {n}")
    R = None
    if quaternions is not None:
        quaternions = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
        if len(quaternions) != n:
            raise ValueError(f"quaternions has {len(quaternions)} rows, expected {n}")
        if n:
            R = quaternion_to_matrix(quaternions)
    out = []
    for k in range(n):
        v, f = shape_mesh(rows[k], resolution)
        if R is not None:
            v = v @ R[k].T
        if centres is not None:
            v = v + centres[k]
        out.append((v.copy() if _copy and not v.flags.writeable else v, f.copy() if _copy else f))
    return out


def grain_meshes(shapes, centres=None, quaternions=None, resolution=6):
    """Merged triangle mesh of many grains (see :func:`grain_mesh_list` for the parameters).

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        Indices into the merged vertices.
    grain_of_face : (F,) int64
        Index of the grain each triangle belongs to.
    """
    return merge_meshes(grain_mesh_list(shapes, centres, quaternions, resolution, _copy=False))


def merge_meshes(meshes):
    """Merge ``[(vertices_k, faces_k), ...]`` into one mesh.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    part_of_face : (F,) int64
        Index ``k`` of the input mesh each triangle comes from.
    """
    meshes = list(meshes)
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
    faces = np.vstack([np.asarray(f, np.int64) + o for (_, f), o in zip(meshes, offsets)])
    part = np.concatenate([np.full(len(f), k, np.int64) for k, (_, f) in enumerate(meshes)])
    return np.vstack([np.asarray(v, np.float64) for v, _ in meshes]), faces, part


# ------------------------------------------------------------------------------------------------ VTP
def _b64(arr):
    raw = np.ascontiguousarray(arr).tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")


def _ascii(arr):
    a = np.ascontiguousarray(arr).ravel()
    if a.dtype.kind == "f":
        # repr of the float64 value round-trips exactly (also for float32 values)
        return " ".join(map(repr, a.astype(np.float64).tolist()))
    return " ".join(map(str, a.tolist()))


def _data_array(a, name, vtk_type, ncomp, encoding):
    name_attr = "" if name is None else f' Name="{name}"'
    comp = "" if ncomp is None else f' NumberOfComponents="{ncomp}"'
    text = _b64(a) if encoding == "binary" else _ascii(a)
    return f'<DataArray type="{vtk_type}"{name_attr}{comp} format="{encoding}">{text}</DataArray>'


def _named_arrays(data, n, what, encoding, precision):
    """The ``<DataArray>`` elements of the named (n,) / (n, k) arrays of ``data`` (point or cell data), validated."""
    ftype, fnp, itype, inp = PRECISIONS[precision]
    out = []
    for name, a in (data or {}).items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"{what} array name {name!r} must be a plain name (letters, digits, _ . + - space)")
        a = np.asarray(a)
        if a.ndim not in (1, 2) or a.shape[0] != n:
            raise ValueError(f"{what} array {name!r} has shape {a.shape}, expected ({n},) or ({n}, k)")
        ncomp = 1 if a.ndim == 1 else a.shape[1]
        if a.dtype.kind in "iub":
            out.append(_data_array(a.astype(inp), name, itype, ncomp, encoding))
        else:
            out.append(_data_array(a.astype(fnp), name, ftype, ncomp, encoding))
    return "\n        ".join(out)


def write_vtp(path, vertices, faces, cell_data=None, point_data=None, encoding="binary", precision="single"):
    """Write a triangulated PolyData ``.vtp`` (VTK XML) atomically.

    Parameters
    ----------
    path : str or Path
    vertices : (V, 3) float
    faces : (F, 3) int
        Vertex indices of each triangle, in ``[0, V)``.
    cell_data : dict of str -> (F,) or (F, k) array, optional
    point_data : dict of str -> (V,) or (V, k) array, optional
        Integer and boolean arrays are written as integers, the others as floats.
    encoding : {"binary", "ascii"}
        ``"binary"``: base64 with UInt64 size headers (compact, exact for the chosen precision); ``"ascii"``:
        whitespace-separated numbers (floats written with the shortest repr that reads back exactly).
    precision : {"single", "double"}
        ``"single"``: Float32 / Int32 arrays; ``"double"``: Float64 / Int64. The arrays read back by
        :func:`read_vtp` are the same for both encodings.
    """
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
    v = np.asarray(vertices, dtype=np.float64)
    if v.size == 0:
        v = v.reshape(0, 3)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3).astype(np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if f.dtype.kind not in "iu":
        raise TypeError(f"faces must be an integer array, got dtype {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    scalars = ' Scalars="grain_id"' if cell_data and "grain_id" in cell_data else ""
    atomic_write_text(path, _polydata_text(v, f, "Polys", point_data, cell_data, encoding, precision, scalars))


def _polydata_text(points, cells, kind, point_data, cell_data, encoding, precision, scalars=""):
    """The VTK XML text of one PolyData piece whose cells (``kind``: ``"Polys"`` or ``"Lines"``) all have
    ``cells.shape[1]`` points (validated arrays; the data arrays are validated by :func:`_named_arrays`)."""
    ftype, fnp, itype, inp = PRECISIONS[precision]
    nv, nc, k = len(points), len(cells), cells.shape[1]
    counts = {"Verts": 0, "Lines": 0, "Strips": 0, "Polys": 0}
    counts[kind] = nc
    attrs = " ".join(f'NumberOf{name}="{num}"' for name, num in counts.items())
    conn = _data_array(cells.astype(inp), "connectivity", itype, None, encoding)
    offs = _data_array(np.arange(k, k * nc + 1, k, dtype=inp), "offsets", itype, None, encoding)
    return f"""<?xml version="1.0"?>
<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">
  <PolyData>
    <Piece NumberOfPoints="{nv}" {attrs}>
      <PointData>
        {_named_arrays(point_data, nv, "point", encoding, precision)}
      </PointData>
      <CellData{scalars}>
        {_named_arrays(cell_data, nc, "cell", encoding, precision)}
      </CellData>
      <Points>
        {_data_array(points.astype(fnp), None, ftype, 3, encoding)}
      </Points>
      <{kind}>
        {conn}
        {offs}
      </{kind}>
    </Piece>
  </PolyData>
</VTKFile>
"""


def _open_piece(path):
    """The PolyData piece of a ``.vtp`` and a decoder of its DataArray elements (shared by the readers)."""
    root = ET.parse(os.fspath(path)).getroot()
    if root.tag != "VTKFile" or root.get("type") != "PolyData":
        raise ValueError(f"{path}: not a VTK PolyData file")
    if root.get("byte_order", "LittleEndian") != "LittleEndian":
        raise ValueError(f"{path}: only little-endian files are supported")
    if root.get("compressor"):
        raise ValueError(f"{path}: compressed files are not supported")
    header = {"UInt64": np.uint64, "UInt32": np.uint32}.get(root.get("header_type", "UInt32"))
    if header is None:
        raise ValueError(f"{path}: unsupported header_type {root.get('header_type')!r}")
    piece = root.find("PolyData/Piece")
    if piece is None:
        raise ValueError(f"{path}: no PolyData piece")

    def decode(el):
        typ = el.get("type")
        if typ not in _VTK_TYPES:
            raise ValueError(f"{path}: unsupported DataArray type {typ!r}")
        dt = np.dtype(_VTK_TYPES[typ])
        fmt = el.get("format", "ascii")
        text = (el.text or "").strip()
        if fmt == "binary":
            raw = base64.b64decode(text)
            hs = np.dtype(header).itemsize
            nbytes = int(np.frombuffer(raw[:hs], header)[0]) if raw else 0
            a = np.frombuffer(raw[hs:hs + nbytes], dt).copy()
        elif fmt == "ascii":
            a = np.array(text.split(), dtype=np.float64 if dt.kind == "f" else np.int64).astype(dt)
        else:
            raise ValueError(f"{path}: unsupported DataArray format {fmt!r}")
        nc = int(el.get("NumberOfComponents", "1"))
        return a.reshape(-1, nc) if nc > 1 else a

    return piece, decode


def read_vtp(path):
    """Read a triangulated ``.vtp`` as written by :func:`write_vtp` (binary or ascii).

    Returns
    -------
    vertices : (V, 3) array
    faces : (F, 3) int array
    cell_data : dict of str -> (F,) or (F, k) array
    point_data : dict of str -> (V,) or (V, k) array
    """
    piece, decode = _open_piece(path)

    verts = decode(piece.find("Points/DataArray")).reshape(-1, 3)
    polys = {el.get("Name"): decode(el) for el in piece.find("Polys")}
    off = polys["offsets"]
    if not np.array_equal(np.diff(np.concatenate([[0], off])), np.full(len(off), 3)):
        raise ValueError(f"{path}: polygons are not all triangles")
    faces = polys["connectivity"].reshape(-1, 3)

    def section(tag):
        el = piece.find(tag)
        return {} if el is None else {a.get("Name"): decode(a) for a in el}

    return verts, faces, section("CellData"), section("PointData")


def write_pvd(path, entries):
    """Write a ParaView collection ``.pvd`` atomically.

    Parameters
    ----------
    path : str or Path
    entries : sequence of (float, str)
        ``(time, file name relative to the .pvd)`` of each frame.
    """
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, f in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{f}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))


# ------------------------------------------------------------------------------------------------ line sets
def write_lines_vtp(path, points, lines, cell_data=None, point_data=None, encoding="binary", precision="single"):
    """Write a ``.vtp`` of line segments (PolyData ``Lines``, e.g. the contact network of a DEM frame) atomically.

    Parameters
    ----------
    path : str or Path
    points : (P, 3) float
    lines : (L, 2) int
        Point indices of each segment, in ``[0, P)``.
    cell_data : dict of str -> (L,) or (L, k) array, optional
        One value per segment.
    point_data : dict of str -> (P,) or (P, k) array, optional
    encoding, precision
        As in :func:`write_vtp`.
    """
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
    p = np.asarray(points, dtype=np.float64)
    p = p.reshape(0, 3) if p.size == 0 else p
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {p.shape}")
    ln = np.asarray(lines)
    ln = ln.reshape(0, 2).astype(np.int64) if ln.size == 0 else ln
    if ln.ndim != 2 or ln.shape[1] != 2:
        raise ValueError(f"lines must have shape (L, 2), got {ln.shape}")
    if ln.dtype.kind not in "iu":
        raise TypeError(f"lines must be an integer array, got dtype {ln.dtype}")
    if len(ln) and (ln.min() < 0 or ln.max() >= len(p)):
        raise ValueError(f"line point indices must lie in [0, {len(p)}), got [{ln.min()}, {ln.max()}]")
    atomic_write_text(path, _polydata_text(p, ln, "Lines", point_data, cell_data, encoding, precision))


def read_lines_vtp(path):
    """Read a ``.vtp`` of line segments as written by :func:`write_lines_vtp`.

    Returns
    -------
    points : (P, 3) array
    lines : (L, 2) int array
    cell_data : dict of str -> (L,) or (L, k) array
    point_data : dict of str -> (P,) or (P, k) array
    """
    piece, decode = _open_piece(path)
    points = decode(piece.find("Points/DataArray")).reshape(-1, 3)
    el = piece.find("Lines")
    if el is None:
        raise ValueError(f"{path}: no Lines in the PolyData piece")
    arr = {a.get("Name"): decode(a) for a in el}
    off = arr["offsets"]
    if not np.array_equal(np.diff(np.concatenate([[0], off])), np.full(len(off), 2)):
        raise ValueError(f"{path}: lines are not all two-point segments")

    def section(tag):
        sec = piece.find(tag)
        return {} if sec is None else {a.get("Name"): decode(a) for a in sec}

    return points, arr["connectivity"].reshape(-1, 2), section("CellData"), section("PointData")
