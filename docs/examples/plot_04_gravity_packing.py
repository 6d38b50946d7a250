"""
A gravity packing and its energy balance
========================================

:func:`dem.demo.pack_library` drops the grains of a library from a jittered grid into a box sized to them (the
settled bed about four grain sizes deep), under gravity, with the linear contact law and local damping, and runs
until the bed is at rest. It writes ParaView frames (``vtp/grains.pvd``), ``energies.csv`` and a summary; the
command line is ``dem demo pack --library lib.parquet --out packing/``. Here: 120 grains of the paper's packing
distribution (:meth:`morpho.GrainLibrary.from_distribution`).
"""
import tempfile

import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from dem.demo import pack_library
from dem.writers import grain_meshes
from morpho import GrainLibrary

library = GrainLibrary.from_distribution(120, seed=0, preset="packing")
out = tempfile.mkdtemp()
summary = pack_library(library, out, seed=0, snapshots=[], progress=False)
print(f"{summary['n_grains']} grains, {summary['n_steps']} steps of dt {summary['dt']:.3g} s "
      f"({summary['wall_clock_s']:.1f} s): packing fraction {summary['packing_fraction']:.3f}, mean coordination "
      f"{summary['mean_coordination']:.2f}, at rest: {summary['at_rest']}, grains outside the box: "
      f"{summary['grains_outside_box']}")

# %%
# The energy curve
# ----------------
# ``energies.csv`` holds the kinetic (translation, rotation), potential, elastic and dissipated energies: the
# potential energy released by the fall ends as dissipation (damping, restitution, friction), and their sum, the
# total, stays constant when the integration is accurate.
e = np.genfromtxt(f"{out}/energies.csv", delimiter=",", names=True)
released = e["potential"][0] - e["potential"]
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
ax = axes[0]
ax.plot(e["time"], e["kinetic_translational"] + e["kinetic_rotational"], label="kinetic")
ax.plot(e["time"], e["elastic"], label="elastic")
ax.plot(e["time"], released, label="potential released")
ax.plot(e["time"], e["dissipated"], label="dissipated")
ax.set_xlabel("time (s)")
ax.set_ylabel("energy (J)")
ax.legend(fontsize=8)
ax.set_title("energies")
ax = axes[1]
ax.plot(e["time"], (e["total"] - e["total"][0]) / e["potential"][0] * 100)
ax.set_xlabel("time (s)")
ax.set_ylabel("total energy change (% of initial potential)")
ax.set_title("energy balance")
fig.tight_layout()

# %%
# The settled bed
# ---------------
# The simulation is in the summary (``summary["simulation"]``); its grains are meshed in their world poses with
# :func:`dem.writers.grain_meshes` (the same meshes as the VTP frames) and the view is framed on the bed, with the
# box drawn faintly around it.
sim = summary["simulation"]
v, f, g = grain_meshes(sim.shapes, sim.geometric_centres, sim.quaternions, 6)
tri = v[f]
nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
shade = 0.35 + 0.65 * np.abs(nrm @ np.array([0.4, -0.5, 0.77]) / np.linalg.norm([0.4, -0.5, 0.77]))
colours = plt.get_cmap("tab20")(np.random.default_rng(0).integers(0, 20, g.max() + 1))[:, :3]
fig = plt.figure(figsize=(6, 5))
ax = fig.add_subplot(projection="3d")
ax.add_collection3d(Poly3DCollection(tri, facecolors=colours[g] * shade[:, None], edgecolors="none"))
lo, hi = np.array(summary["box_lo"]), np.array(summary["box_hi"])
top = min(hi[2], v[:, 2].max())
for x in (lo[0], hi[0]):
    for y in (lo[1], hi[1]):
        ax.plot([x, x], [y, y], [lo[2], top], color="0.6", lw=0.6)
for z in (lo[2], top):
    ax.plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], [z] * 5, color="0.6", lw=0.6)
ax.set_xlim(lo[0], hi[0])
ax.set_ylim(lo[1], hi[1])
ax.set_zlim(lo[2], top)
ax.set_box_aspect((hi[0] - lo[0], hi[1] - lo[1], top - lo[2]))
ax.set_title(f"settled bed, {summary['n_grains']} PSEs (box cut at the bed top)")
ax.set_axis_off()
