"""Stages 2-3 of ``morpho demo``: synthetic CT -> segmentation -> fits -> grain library -> descriptors -> exports."""
import json
import logging
from pathlib import Path

import numpy as np

from ._atomic import atomic_write_text
from .ct import fit_ct
from .descriptors import descriptor_histograms, zingg_diagram
from .export import export_library
from .library import GrainLibrary
from .shape import PolySuperellipsoid

logger = logging.getLogger(__name__)

DATA = Path(__file__).resolve().parents[1] / "data"


def run_ct_fit_library(out, preset="balanced", workers=2, seed=0):
    """Run the CT, fitting and library stages into ``out``; yield one summary line per stage."""

    out = Path(out)
    truth = json.loads((DATA / "synthetic_ct" / "truth.json").read_text())
    vs = float(truth["voxel_size"])
    fit_dir = out / "fit"
    fit_dir.mkdir(parents=True, exist_ok=True)
    doc = fit_ct(DATA / "synthetic_ct" / "volume.tif", voxel_size=vs, preset=preset, workers=workers,
                 progress=True, output=str(fit_dir / "grains.json"))
    grains = doc["grains"]
    summ = doc["summary"]
    vol_err = np.array([abs(g["volume_error"]) for g in grains if g.get("volume_error") is not None])
    iou = np.array([g["iou"] for g in grains if g.get("iou") is not None])
    _fit_figures(grains, fit_dir)
    # match fitted grains to the generator's truth by centre distance
    true_centers = np.array([g["center"] for g in truth["grains"]])
    rows = []
    for g in grains:
        d = np.linalg.norm(true_centers - np.asarray(g["center"]), axis=1)
        k = int(np.argmin(d))
        t = PolySuperellipsoid.from_dict(truth["grains"][k]["shape"])
        f = PolySuperellipsoid.from_dict(g["shape"])
        rows.append({"grain_id": g["grain_id"], "true_id": truth["grains"][k]["id"], "centre_offset_m": float(d[k]),
                     "true_volume": t.volume, "fit_volume": f.volume,
                     "volume_error_vs_truth": f.volume / t.volume - 1.0, "rms_m": g["rms"],
                     "converged": g["converged"]})
    atomic_write_text(fit_dir / "truth_comparison.json", json.dumps(rows, indent=1))
    vt = np.array([abs(r["volume_error_vs_truth"]) for r in rows])
    yield (f"2. [Fit](fit/): {len(grains)} grains segmented from the synthetic CT and fitted ({preset} preset), "
           f"{summ['n_fitted'] - summ['n_not_converged']} converged, "
           f"{len(doc['failures'])} failures; median |volume error| vs the voxel grain "
           f"{100 * np.median(vol_err):.1f}%, median IoU {np.median(iou):.3f}, median |volume error| vs the "
           f"generator's true grain {100 * np.median(vt):.1f}%.")

    lib_dir = out / "library"
    lib = GrainLibrary.from_fit_results(fit_dir / "grains.json", density=2650.0)
    big = lib.resample_fitted(200, seed=seed)
    lib.save(lib_dir / "library.json")
    big.save(lib_dir / "resampled_200.parquet")
    table = lib.descriptors()
    table.to_csv(lib_dir / "descriptors.csv")
    big_table = big.descriptors()
    zingg_diagram(big_table, lib_dir / "zingg.png", reference=table, label="resampled (200)",
                  reference_label=f"fitted ({len(lib)})", title="Zingg diagram of the demo grains")
    descriptor_histograms(big_table, lib_dir / "histograms.png", reference=table)
    exports = {}
    for fmt in ("vtp", "yade", "liggghts-multisphere", "json"):
        info = export_library(lib, fmt, lib_dir / "exports" / fmt.replace("-", "_"))
        exports[fmt] = [str(p) for p in info.get("files", [])]
    atomic_write_text(lib_dir / "exports.json", json.dumps(exports, indent=1))
    yield (f"3. [Library](library/): {len(lib)} fitted grains (library.json) and 200 resampled with their joint "
           f"distribution (resampled_200.parquet); descriptors.csv, zingg.png, histograms.png; exports to "
           f"{', '.join(exports)} in library/exports/.")


def _fit_figures(grains, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rms = np.array([g["rms"] for g in grains])
    ve = np.array([g["volume_error"] for g in grains if g.get("volume_error") is not None])
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    ax[0].hist(rms * 1e6, bins=20, color="tab:blue")
    ax[0].set(xlabel="RMS residual distance (um)", ylabel="grains", title="fit residuals")
    ax[1].hist(100 * ve, bins=20, color="tab:orange")
    ax[1].set(xlabel="volume error vs voxel grain (%)", ylabel="grains", title="volume error")
    fig.tight_layout()
    fig.savefig(out / "fit_summary.png", dpi=110)
    plt.close(fig)
