"""
From a CT volume to fitted grains
=================================

The real X-ray micro-CT of snow (``../shared/data/ct/snow.tif`` beside the repository, 100^3 voxels, grains
bright; when it is absent the shipped synthetic scan ``data/synthetic_ct/volume.tif`` is used) goes through
:func:`morpho.ct.segment` (denoise, threshold, distance-transform watershed, boundary grains and specks dropped,
marching-cubes surfaces) and :func:`morpho.ct.fit_ct` (segment + fit every interior grain; each result carries its
volume error and IoU against the voxel grain). The command line does the same:
``morpho fit ../shared/data/ct/snow.tif --ct --voxel-size 1 -o snow.json``.
"""
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from morpho import ct


def repo_root():
    here = Path(globals().get("__file__", Path.cwd() / "x")).resolve().parent
    return next(p for p in [here, *here.parents] if (p / "pyproject.toml").exists())


ROOT = repo_root()
path = ROOT.parent / "shared" / "data" / "ct" / "snow.tif"
voxel_size = 1.0                     # the snow scan's lengths are given in voxels
if not path.exists():
    path, voxel_size = ROOT / "data" / "synthetic_ct" / "volume.tif", 1e-5
volume = ct.load_volume(path)
print(f"{path.name}: {volume.shape} {volume.dtype}, grey values {volume.min()}-{volume.max()}")

# %%
# Thresholds
# ----------
# ``threshold=None`` (the default, ``"midpoint"``) takes Otsu's split and then the level half-way between the
# two classes' histogram modes, which puts the surface where partial-volume voxels are half grain; ``"otsu"`` is
# Otsu's level itself. Both come from the denoised volume's histogram.
otsu, mid = ct.otsu_threshold(volume), ct.midpoint_threshold(volume)
grains, labels = ct.segment(volume, voxel_size=voxel_size, return_labels=True)
k = volume.shape[2] // 2
fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
axes[0].imshow(volume[:, :, k].T, cmap="gray", origin="lower")
axes[0].set_title(f"slice z = {k}")
rng = np.random.default_rng(0)
colours = rng.random((labels.max() + 1, 3))
colours[0] = 0
axes[1].imshow(colours[labels[:, :, k].T], origin="lower")
axes[1].set_title(f"watershed labels ({len(grains)} interior grains kept)")
axes[2].hist(volume.ravel(), bins=200, color="0.4")
axes[2].axvline(otsu, color="tab:blue", label=f"otsu {otsu:.0f}")
axes[2].axvline(mid, color="tab:orange", label=f"midpoint {mid:.0f}")
axes[2].set_yscale("log")
axes[2].set_xlabel("grey value")
axes[2].legend()
fig.tight_layout()

# %%
# Segmentation choices and their failure modes
# --------------------------------------------
# The watershed seeds are the maxima of the (smoothed) distance map at least ``min_distance`` voxels apart. Too
# small a distance splits elongated grains into pieces (over-segmentation: many small, round "grains"); too large
# merges touching grains (under-segmentation: few, large, non-convex ones that no PSE fits). ``min_voxels`` drops
# specks and ``drop_boundary`` the grains cut by the field of view, which would otherwise be fitted as flat-sided.
counts = {}
for md in (2, 3, 5, 8):
    gs = ct.segment(volume, voxel_size=voxel_size, min_distance=md)
    counts[md] = [g.n_voxels for g in gs]
fig, ax = plt.subplots(figsize=(6, 3.4))
for md, nv in counts.items():
    ax.hist(nv, bins=np.geomspace(100, 1e5, 30), histtype="step", lw=1.5, label=f"min_distance={md}: {len(nv)} grains")
ax.set_xscale("log")
ax.set_xlabel("voxels per grain")
ax.set_ylabel("grains")
ax.legend(fontsize=8)
ax.set_title("watershed seed distance")
fig.tight_layout()

# %%
# Fit every interior grain
# ------------------------
# ``fit_ct`` returns the batch document that ``morpho fit`` writes (``grains``, ``failures``, ``summary``); the
# ``fast`` preset fits a snow grain in about 10-20 ms. Snow grains are not PSEs: the misfit is the grain's
# deviation from the model, and the compiled LM converges on fewer grains than Ceres does
# (``backend="ceres"`` where every grain must converge, see :doc:`/speed_accuracy`).
doc = ct.fit_ct(volume, voxel_size=voxel_size, preset="fast")
s = doc["summary"]
print(f"{s['n_fitted']} grains fitted, {s['n_not_converged']} not converged, {s['wall_time']:.1f} s; median |volume "
      f"error| {100 * s['abs_volume_error']['median']:.1f}%, median IoU with the voxels {s['iou']['median']:.3f}")
fits = doc["grains"]
eps = np.array([[g["shape"]["eps1"], g["shape"]["eps2"]] for g in fits])
verr = np.array([g["volume_error"] for g in fits])
conv = np.array([g["converged"] for g in fits])
fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
axes[0].scatter(eps[conv, 0], eps[conv, 1], s=8, label="converged")
axes[0].scatter(eps[~conv, 0], eps[~conv, 1], s=8, marker="x", label="not converged")
axes[0].set_xlabel("eps1 (xy)")
axes[0].set_ylabel("eps2 (z)")
axes[0].legend(fontsize=8)
axes[0].set_title("fitted exponents")
axes[1].hist(100 * verr, bins=30, color="tab:green")
axes[1].set_xlabel("volume error against the voxel grain (%)")
axes[1].set_ylabel("grains")
axes[1].set_title("fit quality")
fig.tight_layout()
