"""
A contact between two PSEs: normal and depth
============================================

:func:`dem.contact.detect_pairs` is the engine's narrow phase on its own: for posed pairs of poly-superellipsoids
it returns the penetration depth (``overlap > 0``; for separated pairs minus a lower bound of the gap), the unit
normal from A to B and the contact points on each surface, with the iterations and support calls it took. Every
reported contact is verified (collinear normals, the points on the other surface, a certified overlap).
"""
import matplotlib.pyplot as plt
import numpy as np

from dem.contact import METHODS, detect_pairs
from morpho import PolySuperellipsoid
from morpho.transforms import quaternion_to_matrix

a = PolySuperellipsoid([1.0, 0.6, 0.7, 0.5, 0.5, 0.5], eps1=0.4, eps2=1.0)     # box-like in xy
b = PolySuperellipsoid([0.8, 0.8, 0.45, 0.6, 0.5, 0.5], eps1=1.5, eps2=1.0)    # diamond-like in xy
qa = np.array([np.cos(0.15), 0.0, 0.0, np.sin(0.15)])                     # rotations about z only: the
qb = np.array([np.cos(-0.4), 0.0, 0.0, np.sin(-0.4)])                     # contact lies in the z = 0 plane
pa = np.zeros(3)
pb = np.array([1.50, 0.35, 0.0])
c = detect_pairs(a.params, pa, qa, b.params, pb, qb)
print(f"overlap {c.overlap[0]:.5f}, normal {np.round(c.normal[0], 5)}, {c.support_calls[0]} support calls, "
      f"decided by {METHODS[c.method[0]]}")
print("the contact points differ by the overlap along the normal:",
      np.allclose((c.point_a[0] - c.point_b[0]) @ c.normal[0], c.overlap[0]))

# %%
# The cross-section
# -----------------
# The boundaries of both grains in the plane z = 0 (where the inside-outside function of each, in its own
# geometric frame, equals 1), the two contact points and the normal; the depth is the distance between the
# points along the normal.
x, y = np.meshgrid(np.linspace(-1.2, 2.8, 500), np.linspace(-1.5, 1.8, 420))
grid = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
fig, ax = plt.subplots(figsize=(7, 5.2))
for shape, pos, q, colour in ((a, pa, qa, "tab:blue"), (b, pb, qb, "tab:orange")):
    local = (grid - pos) @ quaternion_to_matrix(q)          # world -> geometric frame: R^T (x - pos)
    f = shape.inside_outside(local, log=True).reshape(x.shape)
    ax.contourf(x, y, f, levels=[-50, 0], colors=[colour], alpha=0.3)
    ax.contour(x, y, f, levels=[0], colors=[colour])
pa_c, pb_c, n = c.point_a[0], c.point_b[0], c.normal[0]
ax.plot(*pa_c[:2], "o", color="tab:blue", label="point on A")
ax.plot(*pb_c[:2], "s", color="tab:orange", label="point on B")
ax.annotate("", xy=pa_c[:2] + 0.6 * n[:2], xytext=pa_c[:2], arrowprops=dict(arrowstyle="->", lw=2))
ax.text(*(pa_c[:2] + 0.65 * n[:2]), "normal A -> B", fontsize=9)
ax.set_aspect("equal")
ax.legend(loc="lower left", fontsize=8)
ax.set_title(f"depth {c.overlap[0]:.4f}")
inset = ax.inset_axes([0.62, 0.62, 0.36, 0.36])
for shape, pos, q, colour in ((a, pa, qa, "tab:blue"), (b, pb, qb, "tab:orange")):
    local = (grid - pos) @ quaternion_to_matrix(q)
    inset.contour(x, y, shape.inside_outside(local, log=True).reshape(x.shape), levels=[0], colors=[colour])
inset.plot([pa_c[0], pb_c[0]], [pa_c[1], pb_c[1]], "k-")
mid = 0.5 * (pa_c + pb_c)
inset.set_xlim(mid[0] - 0.15, mid[0] + 0.15)
inset.set_ylim(mid[1] - 0.15, mid[1] + 0.15)
inset.set_aspect("equal")
inset.set_xticks([])
inset.set_yticks([])

# %%
# Depth along an approach
# -----------------------
# Pairs are batched: B slides towards A along the centre line (200 poses in one call). The depth grows smoothly
# from contact and is continuous through it (negative values: a certified lower bound of the gap); the support
# calls per pair stay small.
s = np.linspace(-0.25, 0.3, 200)
direction = pb / np.linalg.norm(pb)
cs = detect_pairs(a.params, pa, qa, b.params, pb[None, :] - s[:, None] * direction, qb)
fig, ax = plt.subplots(figsize=(7, 3.6))
ax.plot(s, cs.overlap, label="overlap (depth > 0)")
ax.axhline(0, color="k", lw=0.8)
ax.set_xlabel("approach of B along the centre line")
ax.set_ylabel("overlap")
ax2 = ax.twinx()
ax2.plot(s, cs.support_calls, ".", ms=3, color="tab:green")
ax2.set_ylabel("support calls", color="tab:green")
ax.set_title("depth while B approaches A")
fig.tight_layout()
