"""Pictures of DEM states framed on the grains, and the triaxial specimen at the start and end of shear.

:func:`render_grains` draws posed grains (matplotlib 3-D, shaded triangles, orthographic view) with the axes limits
taken from the grains' extent plus a margin, so that the grains fill the picture; the box (walls or periodic cell)
is drawn faintly, clipped to that frame (a tall drop box shows as its floor and the lower part of its edges around
the settled bed). Large scenes draw only what can be seen: back faces are dropped, and from 300 grains on only the
grains within two grain sizes of the visible faces of the frame.

:func:`triaxial_stage_snapshot` is the hook of :func:`dem.triaxial.run_triaxial`: at the start of the shear stage
and at its end it writes ``shear_start.png`` / ``shear_end.png`` (as the paper's Fig. 24) and the ParaView files
``vtk/shear_start.vtp``, ``vtk/shear_start_contacts.vtp`` (same for the end) indexed by ``vtk/grains.pvd`` and
``vtk/contacts.pvd``. It only reads the state (the forces it reads are those the pipeline has just computed), so a
run with the pictures equals one without.
"""
import logging
import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from .writers import grain_meshes, save_png, write_frame, write_pvd

logger = logging.getLogger(__name__)

__all__ = ["render_grains", "frame_limits", "grain_colours", "box_bounds", "triaxial_stage_snapshot",
           "TRIAXIAL_SNAPSHOTS", "CULL_FROM"]

#: grains from which :func:`render_grains` draws only the ones near the visible faces of the frame
CULL_FROM = 300
#: fraction of the picture the framed extent fills (along its tighter direction)
FILL = 0.94
#: what :func:`triaxial_stage_snapshot` writes into the run folder
TRIAXIAL_SNAPSHOTS = ("shear_start.png", "shear_end.png", "vtk")


def _view_vectors(elev, azim):
    """Unit vectors (towards the viewer, screen right, screen up) of a matplotlib 3-D view (degrees)."""
    e, a = math.radians(elev), math.radians(azim)
    eye = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    right = np.array([-math.sin(a), math.cos(a), 0.0])
    up = np.cross(eye, right)
    return eye, right, up


def frame_limits(grain_lo, grain_hi, margin=0.06):
    """Axes limits framed on the grains: their extent grown by ``margin`` times its largest side on every side.

    Parameters
    ----------
    grain_lo, grain_hi : (3,) float
        Extent of the grains (e.g. of their surface meshes).
    margin : float
        Fraction of the largest side added on each side (>= 0).

    Returns
    -------
    lo, hi : (3,) float
    """
    lo, hi = np.asarray(grain_lo, float), np.asarray(grain_hi, float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
        raise ValueError("grain_lo and grain_hi must be finite (3,) corners")
    if np.any(hi < lo):
        raise ValueError(f"grain_hi {hi} lies below grain_lo {lo}")
    if not (math.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
    side = float(np.max(hi - lo))
    pad = margin * side if side > 0 else 1.0
    return lo - pad, hi + pad


def _box_segments(lo, hi, lim_lo, lim_hi):
    """The 12 edges of the box [lo, hi] clipped to the frame [lim_lo, lim_hi] (edges outside it dropped)."""
    out = []
    corners = (lo, hi)
    for axis in range(3):
        b, c = [k for k in range(3) if k != axis]
        for sb in (0, 1):
            for sc in (0, 1):
                p = np.empty(3)
                p[b] = corners[sb][b]
                p[c] = corners[sc][c]
                if not (lim_lo[b] <= p[b] <= lim_hi[b] and lim_lo[c] <= p[c] <= lim_hi[c]):
                    continue
                t0, t1 = max(lo[axis], lim_lo[axis]), min(hi[axis], lim_hi[axis])
                if t1 <= t0:
                    continue
                q0, q1 = p.copy(), p.copy()
                q0[axis], q1[axis] = t0, t1
                out.append((q0, q1))
    return out


def grain_colours(n, seed=0):
    """(n, 3) RGB colours of grains, one of the 20 of matplotlib's ``tab20`` per grain (seeded, by grain index)."""
    import matplotlib
    rng = np.random.default_rng(seed)
    return matplotlib.colormaps["tab20"](rng.integers(0, 20, max(int(n), 1)))[:int(n), :3]


def _visible_grains(centres, radii, lim_lo, lim_hi, eye):
    """Grains within two grain sizes of a face of the frame that the viewer sees."""
    d = 4.0 * float(np.median(radii))
    keep = np.zeros(len(centres), bool)
    for axis in range(3):
        if eye[axis] > 1e-6:
            keep |= lim_hi[axis] - centres[:, axis] < d + radii
        elif eye[axis] < -1e-6:
            keep |= centres[:, axis] - lim_lo[axis] < d + radii
    return keep


def render_grains(shapes, centres, quaternions, path, box=None, title="", resolution=4, elev=12.0, azim=-60.0,
                  colours=None, margin=0.06, width=5.0, dpi=110, cull=None, include=None):
    """Render posed grains to a PNG, framed on the grains, with the box drawn faintly around them.

    Parameters
    ----------
    shapes : (N, 8) float
        Shape rows (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2).
    centres : (N, 3) float
        Geometric centres (octant origins).
    quaternions : (N, 4) float
        Shape-frame orientations (w, x, y, z).
    path : str or Path
        PNG written atomically.
    box : ((3,), (3,)), optional
        Corners of the box (walls or periodic cell), drawn as faint edges clipped to the frame.
    title : str
    resolution : int
        Mesh intervals per cube edge of each grain (12 resolution^2 triangles).
    elev, azim : float
        View angles (degrees), as matplotlib's ``view_init``.
    colours : (N, 3) float, optional
        RGB per grain; default :func:`grain_colours`.
    margin : float
        See :func:`frame_limits`.
    width : float
        Figure width (inches); the height follows the framed extent's projected aspect.
    dpi : int
    cull : bool, optional
        Draw only the grains near the visible faces (default: from :data:`CULL_FROM` grains on).
    include : ((3,), (3,)), optional
        A region the frame must also hold (e.g. the specimen at the start of shear, so that the pictures of the
        start and the end share one frame).

    Returns
    -------
    dict
        ``limits`` ((3,), (3,)) the axes limits, ``grain_extent`` ((3,), (3,)) of the grain surfaces,
        ``n_grains_drawn``, ``n_triangles`` drawn, ``figsize`` (inches).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d import proj3d
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    shapes = np.asarray(shapes, float).reshape(-1, 8)
    centres = np.asarray(centres, float).reshape(-1, 3)
    quaternions = np.asarray(quaternions, float).reshape(-1, 4)
    n = len(shapes)
    if n == 0:
        raise ValueError("render_grains needs at least one grain")
    if len(centres) != n or len(quaternions) != n:
        raise ValueError(f"shapes, centres and quaternions must have one row per grain, got {n}, {len(centres)}, "
                         f"{len(quaternions)}")
    eye, right, up = _view_vectors(elev, azim)
    v, f, g = grain_meshes(shapes, centres, quaternions, resolution)
    glo, ghi = v.min(axis=0), v.max(axis=0)
    if include is not None:
        ilo, ihi = (np.asarray(b, float).reshape(3) for b in include)
        lim_lo, lim_hi = frame_limits(np.minimum(glo, ilo), np.maximum(ghi, ihi), margin)
    else:
        lim_lo, lim_hi = frame_limits(glo, ghi, margin)
    sel = np.ones(n, bool)
    if cull if cull is not None else n >= CULL_FROM:
        # bounding radius about the geometric centre: the farthest octant corner
        rad = np.sqrt(np.max(shapes[:, 0:2], axis=1) ** 2 + np.max(shapes[:, 2:4], axis=1) ** 2
                      + np.max(shapes[:, 4:6], axis=1) ** 2)
        sel = _visible_grains(centres, rad, glo, ghi, eye)
        keep = sel[g]
        f, g = f[keep], g[keep]
    idx = np.flatnonzero(sel)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    # outward normals (a PSE is star-shaped about its geometric centre), then drop the faces turned away
    out = np.einsum("ij,ij->i", nrm, tri.mean(axis=1) - centres[g])
    nrm *= np.where(out < 0, -1.0, 1.0)[:, None]
    front = nrm @ eye > -1e-3
    tri, nrm, g = tri[front], nrm[front], g[front]
    light = 0.8 * eye + 0.35 * up + 0.25 * right
    light /= np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.clip(nrm @ light, 0, 1)
    base = grain_colours(n) if colours is None else np.asarray(colours, float).reshape(n, 3)
    col = base[g] * shade[:, None]

    size = lim_hi - lim_lo
    corners = np.array([[lim_lo[0] + size[0] * a, lim_lo[1] + size[1] * b, lim_lo[2] + size[2] * c]
                        for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    title_h = 0.3 if title else 0.0

    def setup(ax, zoom):
        ax.set_proj_type("ortho")
        ax.set_xlim(lim_lo[0], lim_hi[0])
        ax.set_ylim(lim_lo[1], lim_hi[1])
        ax.set_zlim(lim_lo[2], lim_hi[2])
        ax.set_box_aspect(size, zoom=zoom)
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()

    # where the frame's corners land, measured on an empty square axes (a 3-D axes is always drawn in a square)
    fig = plt.figure(figsize=(width, width))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")
    setup(ax, 1.0)
    fig.canvas.draw()
    xs, ys, _ = proj3d.proj_transform(corners[:, 0], corners[:, 1], corners[:, 2], ax.get_proj())
    px = ax.transData.transform(np.column_stack([xs, ys])) / (width * fig.dpi)     # in units of the square side
    plt.close(fig)
    bw, bh = np.ptp(px[:, 0]), np.ptp(px[:, 1])
    centre = 0.5 * (px.min(axis=0) + px.max(axis=0)) - 0.5
    # the picture takes the frame's projected aspect; the square (side = the longer side of the picture) is
    # zoomed so that the frame fills the picture (FILL of it) and shifted so that the frame is centred
    height = float(np.clip(width * bh / bw, 0.4 * width, 3.0 * width))
    side = max(width, height)
    zoom = FILL * min(width / (bw * side), height / (bh * side))
    total = height + title_h
    fig = plt.figure(figsize=(width, total))
    x0 = 0.5 * width - 0.5 * side - centre[0] * zoom * side
    y0 = 0.5 * height - 0.5 * side - centre[1] * zoom * side
    ax = fig.add_axes((x0 / width, y0 / total, side / width, side / total), projection="3d")
    setup(ax, zoom)
    # edges in the face colour: no antialiasing seams between the triangles of a grain
    ax.add_collection3d(Poly3DCollection(tri, facecolors=col, edgecolors=col, linewidths=0.25))
    if box is not None:
        blo, bhi = (np.asarray(b, float) for b in box)
        segs = _box_segments(blo, bhi, lim_lo, lim_hi)
        if segs:
            ax.add_collection3d(Line3DCollection(segs, colors=(0.35, 0.35, 0.35, 0.45), linewidths=0.7))
    if title:
        fig.text(0.5, 1.0 - 0.5 * title_h / total, title, fontsize=9, ha="center", va="center")
    save_png(fig, path, dpi=dpi)
    return {"limits": (lim_lo, lim_hi), "grain_extent": (glo, ghi), "n_grains_drawn": int(len(idx)),
            "n_triangles": int(len(tri)), "figsize": (width, total)}


def box_bounds(sim):
    """Corners ``(lo, hi)`` of the periodic cell (orthorhombic part) or of the first box of walls of ``sim``, or
    None when it has neither."""
    if sim.cell is not None:
        c = sim.cell
        o = np.asarray(c.origin, float)
        return o.copy(), o + np.diag(np.asarray(c.matrix, float))
    boxes = sim.walls.box_indices
    if boxes:
        box = list(boxes[0])
        p = sim.wall_points
        return (np.array([p[box[2 * a]][a] for a in range(3)]), np.array([p[box[2 * a + 1]][a] for a in range(3)]))
    return None


def _pvd_entries(path):
    if not os.path.exists(path):
        return []
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError:
        return []
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def _specimen_box(out_dir):
    """The box (walls or cell) of the specimen at the start of shear, from ``specimen.npz``, or None."""
    path = os.path.join(out_dir, "specimen.npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            return np.asarray(z["box_lo"], float), np.asarray(z["box_hi"], float)
    except (OSError, KeyError, ValueError):
        return None


def _write_stage(out_dir, sim, which, title, resolution=4):

    lo_hi = box_bounds(sim)
    # one frame for the start and the end pictures: the grains and the specimen at the start of shear
    info = render_grains(sim.shapes, sim.geometric_centres, sim.quaternions, os.path.join(out_dir, which + ".png"),
                         box=lo_hi, title=title, resolution=resolution, include=_specimen_box(out_dir))
    vdir = os.path.join(out_dir, "vtk")
    files = write_frame(sim, vdir, which, resolution=resolution)    # the meshes of the picture, cached
    for pvd, key in (("grains.pvd", "grains"), ("contacts.pvd", "contacts")):
        p = os.path.join(vdir, pvd)
        entries = [e for e in _pvd_entries(p) if e[1] != files[key]] + [(sim.time, files[key])]
        write_pvd(p, sorted(entries))
    return dict(info, **files)


def triaxial_stage_snapshot(out_dir, sim, meta):
    """Pictures and ParaView files of the triaxial specimen at the start and at the end of shear.

    Called by :func:`dem.triaxial.run_triaxial` with every checkpoint it saves; acts on two of them: the shear
    stage's first (``meta["stage"] == "shear"`` at its start step) writes ``shear_start.*``, the end
    (``"done"``) writes ``shear_end.*`` (see the module docstring). Reads the state only.

    Returns
    -------
    dict or None
        What :func:`render_grains` and :func:`dem.writers.write_frame` report, None for the other checkpoints.
    """
    stage = meta.get("stage")
    if stage == "shear" and int(sim.step) == int(meta.get("stage_start", -1)):
        which, label = "shear_start", "start of shear"
    elif stage == "done":
        which, label = "shear_end", "end of shear"
    else:
        return None
    title = f"{label}: {sim.n_particles} grains, step {sim.step}"
    ref = meta.get("ref") or {}
    lo_hi = box_bounds(sim)
    if lo_hi is not None and ref.get("L0") is not None:
        lz = float(lo_hi[1][2] - lo_hi[0][2])
        title += f", axial strain {100 * math.log(float(ref['L0'][2]) / lz):.1f}%"
    info = _write_stage(out_dir, sim, which, title)
    logger.info("triaxial: %s.png and vtk/%s (%d contacts) in %s", which, info["grains"], info["n_contacts"], out_dir)
    return info
