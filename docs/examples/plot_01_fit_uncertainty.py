"""
Fit a noisy point cloud and plot its uncertainty
================================================

A known poly-superellipsoid (PSE) in a random pose is sampled at 2000 surface points with 1% Gaussian noise and
fitted with :func:`morpho.fit.fit_points`. Every :class:`morpho.fit.FitResult` carries ``covariance`` (14 x 14 over
the six radii, the two exponents, the centre and a rotation vector) and ``shape_std`` (the standard errors of the
eight shape parameters). Refitting 20 fresh noisy clouds shows that these error bars are calibrated for independent
noise: the z-scores ``(fit - true) / std`` spread by about one. (On CT surfaces they are a lower bound, see
:doc:`/guides/ct_to_grains`.)
"""
import matplotlib.pyplot as plt
import numpy as np

from morpho import PolySuperellipsoid
from morpho.fit import align_shape_parameters, fit_points
from morpho.transforms import quaternion_to_matrix, random_quaternions

# the true grain: radii (rx+, rx-, ry+, ry-, rz+, rz-) in metres, eps1 (xy) and eps2 (z)
truth = PolySuperellipsoid([1.0e-3, 0.8e-3, 0.7e-3, 0.6e-3, 0.45e-3, 0.5e-3], eps1=0.7, eps2=1.2)
rotation = quaternion_to_matrix(random_quaternions(1, seed=3)[0])
center = np.array([2e-3, -1e-3, 5e-4])
noise = 0.01e-3                      # 1% of the largest half-axis
rng = np.random.default_rng(0)


def noisy_cloud(seed):
    pts = truth.sample_surface(2000, seed=seed) @ rotation.T + center
    return pts + noise * rng.normal(size=pts.shape)


points = noisy_cloud(1)
result = fit_points(points, preset="balanced")
params, cov, angle = align_shape_parameters(result, rotation)   # the labelling of the true pose
std = np.sqrt(np.diagonal(cov))
print(f"converged: {result.converged} ({result.termination}), RMS distance {result.rms * 1e6:.2f} um, "
      f"{1e3 * result.time:.1f} ms")
names = ["rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2"]
true = np.r_[truth.radii, truth.eps1, truth.eps2]
for n, t, f, s in zip(names, true, params, std):
    print(f"{n:>5}: true {t:.5g}  fit {f:.5g} +- {s:.2g}")

# %%
# The cloud and the fitted surface
# --------------------------------
# ``result.to_local`` maps world points into the fitted shape's geometric frame; the mesh of the fitted shape is
# mapped back with ``result.to_world``.
mesh = result.shape.mesh(32)
verts = result.to_world(mesh.vertices)
fig = plt.figure(figsize=(9, 4))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.scatter(*(points[::3] * 1e3).T, s=1, c="k", alpha=0.4)
ax.plot_trisurf(*(verts * 1e3).T, triangles=mesh.faces, color="tab:orange", alpha=0.35, linewidth=0)
ax.set_box_aspect(np.ptp(verts, axis=0))
ax.set_title("noisy cloud and fitted PSE (mm)")
ax = fig.add_subplot(1, 2, 2)
dist = result.residuals(points)
ax.hist(dist * 1e6, bins=40, color="tab:blue")
ax.axvline(0, color="k", lw=0.8)
ax.set_xlabel("signed radial distance to the fitted surface (um)")
ax.set_ylabel("points")
ax.set_title(f"residuals (noise sigma {noise * 1e6:.0f} um)")
fig.tight_layout()

# %%
# Error bars, and are they right?
# -------------------------------
# Left: each shape parameter's error against its +-2 standard errors. Right: z-scores of 20 independent refits;
# for calibrated errors they scatter with a standard deviation near 1 (dashed band).
z = []
for k in range(20):
    r = fit_points(noisy_cloud(100 + k), preset="balanced")
    est, c, _ = align_shape_parameters(r, rotation)
    z.append((est - true) / np.sqrt(np.diagonal(c)))
z = np.array(z)
fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
ax = axes[0]
x = np.arange(8)
ax.errorbar(x[:6], (params - true)[:6] * 1e6, yerr=2 * std[:6] * 1e6, fmt="o", capsize=3)
ax.axhline(0, color="k", lw=0.8)
ax.set_xticks(x[:6], names[:6])
ax.set_ylabel("fit - true (um), bars: 2 std")
ax2 = ax.twinx()
ax2.errorbar(x[6:], (params - true)[6:], yerr=2 * std[6:], fmt="s", color="tab:red", capsize=3)
ax2.set_ylabel("eps: fit - true", color="tab:red")
ax.set_xticks(x, names)
ax.set_title("one fit")
ax = axes[1]
for j in range(8):
    ax.plot(np.full(len(z), j) + rng.uniform(-0.15, 0.15, len(z)), z[:, j], ".", color="tab:blue")
ax.axhspan(-1, 1, color="0.85", zorder=0)
ax.set_xticks(x, names)
ax.set_ylabel("z = (fit - true) / std")
ax.set_title("20 refits: spread of z " + ", ".join(f"{s:.2f}" for s in z.std(axis=0, ddof=1)[[0, 6, 7]])
             + " (rx+, eps1, eps2)", fontsize=9)
fig.tight_layout()
print("spread of the z-scores per parameter:", np.round(z.std(axis=0, ddof=1), 2))
