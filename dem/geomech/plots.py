"""Plots of the element tests: the triaxial shear curves (:func:`plot_triaxial`) and the oedometric compression
(:func:`plot_compression`). Matplotlib (optional) is imported when a plot is drawn."""
import numpy as np

from ..writers import save_png

__all__ = ["plot_triaxial", "plot_compression"]


def plot_triaxial(log, path_stress, path_fabric, title=""):
    """The shear curves of a triaxial log (:func:`dem.geomech.logs.read_log`): ``q/p`` and ``eps_v`` against ``eps_z`` (``path_stress``),
    coordination and mean normal force against ``eps_z`` (``path_fabric``); PNG files written atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = log["stage"] == "shear"
    ez = log["eps_z"][sel]
    with np.errstate(invalid="ignore", divide="ignore"):
        qp = log["q"][sel] / log["p"][sel]
    for path, panels in ((path_stress, (("q/p", qp), ("eps_v", log["eps_v"][sel]))),
                         (path_fabric, (("coordination", log["coordination"][sel]),
                                        ("mean normal force (N)", log["mean_normal_force"][sel])))):
        fig, axes = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
        for ax, (lab, y) in zip(axes, panels):
            ax.plot(ez, y, "-", lw=1.2)
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("eps_z = ln(H0/H)")
        axes[0].set_title(title, fontsize=9)
        fig.tight_layout()
        save_png(fig, path)


def plot_compression(log, stages, path, title=""):
    """``e`` against ``sigma_v`` (log axis) and ``K0`` against ``sigma_v`` of an oedometer log
    (:func:`dem.geomech.oedometer.read_log`): the logged path of the oedometric stages (line) and the stage ends
    (markers); PNG written atomically.

    Parameters
    ----------
    log : dict of arrays
    stages : list of dict
        The ``summary["stages"]["oedometer"]`` entries (``name``, ``sigma_v``, ``void_ratio``, ``K0``).
    path : str
    title : str
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = np.array([s.startswith(("load_", "unload_")) for s in log["stage"]], bool)
    sel &= log["sigma_v"] > 0
    fig, axes = plt.subplots(2, 1, figsize=(5, 6.5), sharex=True)
    axes[0].semilogx(log["sigma_v"][sel], log["void_ratio"][sel], "-", lw=0.8, color="0.6", label="path")
    axes[1].semilogx(log["sigma_v"][sel], log["K0"][sel], "-", lw=0.8, color="0.6")
    loading = [s for s in stages if s["name"].startswith("load_")]
    for kind, mk, col in (("load_", "o", "C0"), ("unload_", "s", "C3")):
        pts = [s for s in stages if s["name"].startswith(kind)]
        if pts and kind == "unload_" and loading:
            pts = loading[-1:] + pts        # the unloading branch starts at the last loading stage
        if pts:
            sv = [s["sigma_v"] for s in pts]
            axes[0].semilogx(sv, [s["void_ratio"] for s in pts], mk + "-", color=col,
                             label="loading" if kind == "load_" else "unloading")
            axes[1].semilogx(sv, [s["K0"] for s in pts], mk + "-", color=col)
    axes[0].set_ylabel("void ratio e")
    axes[1].set_ylabel("K0 = sigma_h / sigma_v")
    axes[1].set_xlabel("sigma_v (Pa)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
