"""Reports: exact mass properties of grains validated by quasi-Monte Carlo, as CSV/JSON/Markdown and a figure."""
import json
import logging
from pathlib import Path

import numpy as np

from ._atomic import atomic_write_text
from ._validate import check_positive
from .library import FORMAT as LIBRARY_FORMAT, GrainLibrary
from .mass import quasi_monte_carlo
from .shape import PolySuperellipsoid

logger = logging.getLogger(__name__)

__all__ = ["load_shapes", "mass_report"]


def load_shapes(path):
    """Read shapes from a JSON file.

    Accepted formats: ``morpho-shapes`` (``{"shapes": [shape dicts]}``), ``morpho-fit-results``
    (``{"grains": [{"shape": shape dict, ...}]}``), a grain library saved by :mod:`morpho.library`, or a plain list of
    shape dicts.

    Returns
    -------
    shapes : list of PolySuperellipsoid
    density : float or None
    """

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    if path.suffix.lower() in (".parquet", ".pq"):  # a grain library saved as Parquet
        return _library_shapes(GrainLibrary.load(path), path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{path} is not a readable JSON shape file: {exc}") from None
    density = None
    if isinstance(doc, dict) and doc.get("format") in (LIBRARY_FORMAT, "morpho-grains"):
        # a grain library (morpho library) or the neutral JSON of morpho export: the library reader checks it
        return _library_shapes(GrainLibrary.load(path), path)
    if isinstance(doc, list):
        items = doc
    elif isinstance(doc, dict) and "shapes" in doc:
        items, density = doc["shapes"], doc.get("density")
    elif isinstance(doc, dict) and "grains" in doc:
        if not isinstance(doc["grains"], list):
            raise ValueError(f"{path}: 'grains' must be a list")
        items = [g["shape"] if isinstance(g, dict) and "shape" in g else g for g in doc["grains"]]
        density = doc.get("density")
    else:
        fmt = doc.get("format") if isinstance(doc, dict) else None
        raise ValueError(f"{path}: unknown shape file format {fmt!r} (expected 'shapes', 'grains' or a grain "
                         f"library, format {LIBRARY_FORMAT!r})")
    if not isinstance(items, list):
        raise ValueError(f"{path}: the shapes must be a list")
    if not items:
        raise ValueError(f"{path} contains no shapes")
    shapes = []
    for k, s in enumerate(items):
        try:
            shapes.append(PolySuperellipsoid.from_dict(s))
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{path}: shape {k}: {exc}") from None
    if density is not None:
        try:
            density = check_positive(density, "density (kg/m^3)")
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{path}: {exc}") from None
    return shapes, density


def _library_shapes(lib, path):
    if len(lib) == 0:
        raise ValueError(f"{path}: the grain library has no grains")
    return list(lib.shapes), float(lib.density)


def _z_scores(exact, estimate, std_error):
    """(exact - estimate) / std_error, elementwise; NaN where the QMC standard error is zero.

    A zero standard error happens for tiny runs (every scramble gives the same estimate) or for quantities that
    vanish by symmetry; the difference is then not a z-score and is reported as NaN instead of dividing by zero.
    """
    exact = np.atleast_1d(np.asarray(exact, dtype=float))
    estimate = np.atleast_1d(np.asarray(estimate, dtype=float))
    se = np.broadcast_to(np.asarray(std_error, dtype=float), exact.shape)
    out = np.full(exact.shape, np.nan)
    ok = se > 0
    out[ok] = (exact[ok] - estimate[ok]) / se[ok]
    return out


def mass_report(shapes, out_dir, density=2650.0, n_points=2 ** 20, n_scrambles=8, seed=0, progress=False):
    """Closed-form mass properties of each shape, validated by scrambled-Sobol QMC, written to ``out_dir``.

    Files: ``mass_properties.csv`` (one row per grain: volume, mass, centroid, full inertia tensor, principal
    moments, QMC estimates and z-scores), ``mass_properties.json``, ``mass_report.md`` and ``mass_vs_qmc.png``.

    Parameters
    ----------
    shapes : sequence of PolySuperellipsoid
    out_dir : path
    density : float
    n_points, n_scrambles, seed
        Passed to :func:`morpho.mass.quasi_monte_carlo`.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    dict
        Summary: number of grains, the largest ``|z|`` over all validated quantities, paths written.
    """
    density = check_positive(density, "density (kg/m^3)")
    shapes = list(shapes)
    if not shapes:
        raise ValueError("no shapes given")
    if not all(isinstance(s, PolySuperellipsoid) for s in shapes):
        raise TypeError("shapes must be PolySuperellipsoid instances")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    iterator = shapes
    if progress:
        from tqdm import tqdm
        iterator = tqdm(shapes, desc="mass properties + QMC", unit="grain")
    rows = []
    for i, s in enumerate(iterator):
        mp = s.mass_properties(density)
        q = quasi_monte_carlo(s, n_points=n_points, n_scrambles=n_scrambles, seed=int(rng.integers(2 ** 31)),
                              density=density)
        iu = np.triu_indices(3)
        z = np.concatenate([_z_scores(mp.volume, q.volume, q.volume_se), _z_scores(mp.centroid, q.centroid, q.centroid_se),
                            _z_scores(mp.inertia, q.inertia, q.inertia_se)[iu]])
        rows.append({"grain": i, "params": s.params.tolist(), "volume": mp.volume, "mass": mp.mass,
                     "centroid": mp.centroid.tolist(), "inertia": mp.inertia.tolist(),
                     "principal_moments": mp.principal_moments.tolist(), "principal_rotation": mp.rotation.tolist(),
                     "qmc_volume": q.volume, "qmc_volume_se": q.volume_se, "qmc_centroid": q.centroid.tolist(),
                     "qmc_inertia": q.inertia.tolist(), "qmc_inertia_se": q.inertia_se.tolist(),
                     "z_scores": z.tolist(),
                     "max_abs_z": float(np.nanmax(np.abs(z))) if np.any(np.isfinite(z)) else float("nan")})
    header = ["grain", "rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2", "volume", "mass", "cx", "cy", "cz",
              "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "I1", "I2", "I3", "qmc_volume", "qmc_volume_se", "max_abs_z"]
    lines = [",".join(header)]
    for r in rows:
        I = np.asarray(r["inertia"])
        vals = [r["grain"], *r["params"], r["volume"], r["mass"], *r["centroid"], I[0, 0], I[1, 1], I[2, 2],
                I[0, 1], I[0, 2], I[1, 2], *r["principal_moments"], r["qmc_volume"], r["qmc_volume_se"],
                r["max_abs_z"]]
        lines.append(",".join(repr(float(v)) if not isinstance(v, int) else str(v) for v in vals))
    atomic_write_text(out / "mass_properties.csv", "\n".join(lines) + "\n")
    summary = {"grains": len(rows), "density": density, "qmc_points": int(n_points), "qmc_scrambles": n_scrambles,
               "max_abs_z": float(np.nanmax([r["max_abs_z"] for r in rows])) if any(np.isfinite(r["max_abs_z"]) for r in rows) else float("nan"),
               "median_rel_volume_diff": float(np.median([abs(r["volume"] - r["qmc_volume"]) / r["volume"]
                                                          for r in rows]))}
    atomic_write_text(out / "mass_properties.json", json.dumps({"summary": summary, "grains": rows}, indent=1))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    z = np.array([r["z_scores"] for r in rows])
    labels = ["V", "cx", "cy", "cz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz"]
    for k in range(z.shape[1]):
        ax[0].plot(np.full(len(rows), k) + np.linspace(-0.2, 0.2, len(rows)), z[:, k], "o", mfc="none")
    ax[0].axhspan(-3, 3, color="0.9")
    ax[0].set_xticks(range(len(labels)), labels)
    ax[0].set(ylabel="(exact - QMC) / standard error", title="closed form vs QMC, per quantity")
    m = np.array([r["mass"] for r in rows])
    mq = np.array([r["qmc_volume"] * density for r in rows])
    ax[1].loglog(m, mq, "o", mfc="none")
    lim = [m.min() * 0.7, m.max() * 1.4]
    ax[1].plot(lim, lim, "k-", lw=0.8)
    ax[1].set(xlabel="exact mass (kg)", ylabel="QMC mass (kg)", title="mass")
    fig.tight_layout()
    fig.savefig(out / "mass_vs_qmc.png", dpi=110)
    plt.close(fig)
    md = [f"# Mass properties of {len(rows)} grains (density {density} kg/m^3)\n",
          f"Closed forms validated by {n_scrambles} independent scrambles of {n_points // n_scrambles} Sobol "
          f"points each. Largest |z| over volume, centroid and the six tensor entries: {summary['max_abs_z']:.2f}.\n",
          "| grain | volume (m^3) | mass (kg) | I1, I2, I3 (kg m^2) | max abs z |", "|---|---|---|---|---|"]
    for r in rows:
        pm = ", ".join(f"{v:.4g}" for v in r["principal_moments"])
        md.append(f"| {r['grain']} | {r['volume']:.5g} | {r['mass']:.5g} | {pm} | {r['max_abs_z']:.2f} |")
    md.append("\n![mass vs QMC](mass_vs_qmc.png)\n")
    atomic_write_text(out / "mass_report.md", "\n".join(md) + "\n")
    summary["files"] = [str(out / f) for f in ("mass_properties.csv", "mass_properties.json", "mass_report.md",
                                              "mass_vs_qmc.png")]
    return summary
