"""Figures of descriptor tables: the Zingg diagram and descriptor histograms (matplotlib, written atomically)."""
import os

import numpy as np

from .._atomic import atomic_path
from .definitions import ZINGG_THRESHOLD

__all__ = ["save_figure", "zingg_diagram", "descriptor_histograms"]


def save_figure(fig, path):
    """Save a matplotlib figure atomically (format from the extension, PNG by default) and close it."""
    ext = os.path.splitext(os.fspath(path))[1] or ".png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format=ext.lstrip("."))


def zingg_diagram(table, path, reference=None, label="library", reference_label="reference", title=None):
    """Zingg diagram (elongation I/L on x, flatness S/I on y) with the 2/3 class boundaries, written to ``path``.

    Parameters
    ----------
    table : DescriptorTable or mapping with ``flatness`` and ``elongation``
    path : str
        Image file (PNG recommended).
    reference : DescriptorTable, optional
        A second table drawn underneath (e.g. a real sand).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 5))
    if reference is not None:
        ax.scatter(reference["elongation"], reference["flatness"], s=5, alpha=0.35, color="tab:gray",
                   label=f"{reference_label} (n={len(reference['flatness'])})")
    ax.scatter(table["elongation"], table["flatness"], s=5, alpha=0.5, color="tab:blue",
               label=f"{label} (n={len(table['flatness'])})")
    ax.axvline(ZINGG_THRESHOLD, color="k", lw=0.8)
    ax.axhline(ZINGG_THRESHOLD, color="k", lw=0.8)
    for (x, y, t) in ((0.83, 0.83, "sphere"), (0.83, 0.3, "disc"), (0.3, 0.83, "rod"), (0.3, 0.3, "blade")):
        ax.text(x, y, t, ha="center", va="center", fontsize=10, color="0.3")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("elongation I/L")
    ax.set_ylabel("flatness S/I")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)
    if title:
        ax.set_title(title)
    save_figure(fig, path)
    plt.close(fig)


def descriptor_histograms(table, path, columns=("flatness", "elongation", "equivalent_diameter", "sphericity"),
                          reference=None, label="library", reference_label="reference", bins=30):
    """Histograms (densities) of selected descriptor columns, optionally over a reference table, to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [c for c in columns if c in table]
    if not cols:
        raise ValueError(f"none of the columns {list(columns)} is in the table")
    fig, axes = plt.subplots(1, len(cols), figsize=(3.4 * len(cols), 3))
    axes = np.atleast_1d(axes)
    for ax, c in zip(axes, cols):
        v = np.asarray(table[c], dtype=float)
        v = v[np.isfinite(v)]
        scale, unit = (1e3, " [mm]") if c in ("equivalent_diameter", "major_axis_length", "middle_axis_length",
                                               "minor_axis_length") else (1.0, "")
        data = [v * scale]
        if reference is not None and c in reference:
            r = np.asarray(reference[c], dtype=float)
            r = r[np.isfinite(r)]
            if len(r):
                data.append(r * scale)
        lo = min(float(d.min()) for d in data if len(d))
        hi = max(float(d.max()) for d in data if len(d))
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-12, bins + 1)
        if len(data) > 1:
            ax.hist(data[1], bins=edges, density=True, alpha=0.45, color="tab:gray", label=reference_label)
        ax.hist(data[0], bins=edges, density=True, histtype="step", lw=1.6, color="tab:blue", label=label)
        ax.set_xlabel(c.replace("_", " ") + unit)
    axes[0].set_ylabel("density")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
