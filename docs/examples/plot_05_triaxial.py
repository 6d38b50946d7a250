"""
A small triaxial test and its q/p curve
=======================================

:func:`dem.run_triaxial` prepares a specimen from a grain library and tests it in three stages: expansion packing
(grains on a lattice at half size, grown back with :class:`dem.RadiusGrowth`), isotropic consolidation by six
servo walls (:class:`dem.WallServo`) to the confining stress, and triaxial compression (the z walls at a constant
true strain rate, :class:`dem.StrainRate`, x and y held at the confining stress). The command line is
``dem triaxial --library lib.json --n 100 --confining 100e3 --strain 0.1 --dt auto --out T/``; rerunning it on
the same folder resumes a killed run exactly. Here: 100 grains of the paper's triaxial distribution to 10% axial
strain, ``dt="auto"`` (a fifth of the critical step estimate), one thread.
"""
import tempfile

import matplotlib.pyplot as plt
import numpy as np

import dem
from dem.triaxial import read_log
from morpho import GrainLibrary

library = GrainLibrary.from_distribution(200, seed=0, preset="triaxial")
config = dem.TriaxialConfig(n=100, confining=100e3, strain=0.1, dt="auto", seed=0, log_every=500)
out = tempfile.mkdtemp()
summary = dem.run_triaxial(library, out, config)
cons = summary["stages"]["consolidation"]
print(f"dt {summary['dt']:.3g} s; consolidated: void ratio {cons['void_ratio']:.3f}, coordination "
      f"{cons['coordination']:.2f}, p {cons['p'] / 1e3:.1f} kPa ({cons['stop_reason']}); peak q/p "
      f"{summary['peak_q_over_p']:.3f} at eps_z {summary['peak_eps_z']:.3f}, eps_v at the end "
      f"{summary['final_eps_v']:.3f}; {summary['wall_clock_s_this_call']:.0f} s")

# %%
# The stress-strain curves
# ------------------------
# ``log.csv`` (read with :func:`dem.triaxial.read_log`) holds one row per ``log_every`` steps of every stage:
# strains ``eps_z = ln(H0/H)`` and ``eps_v = ln(V0/V)``, the Love-Weber ``p`` and ``q``, coordination, void ratio,
# the unbalanced force ratio, the inertial number, and the wall stresses per axis.
log = read_log(f"{out}/log.csv")
stage = np.asarray(log["stage"])
shear = stage == "shear"
eps_z, eps_v = np.asarray(log["eps_z"])[shear], np.asarray(log["eps_v"])[shear]
q, p = np.asarray(log["q"])[shear], np.asarray(log["p"])[shear]
fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
axes[0].plot(eps_z, q / p)
axes[0].set_xlabel("axial strain eps_z")
axes[0].set_ylabel("q / p")
axes[0].set_title("stress ratio")
axes[1].plot(eps_z, eps_v)
axes[1].set_xlabel("axial strain eps_z")
axes[1].set_ylabel("volumetric strain eps_v (compression > 0)")
axes[1].set_title("dilatancy")
cons_rows = stage == "consolidation"
axes[2].semilogy(np.asarray(log["step"])[cons_rows], np.asarray(log["unbalanced_force"])[cons_rows])
axes[2].axhline(config.unbalanced_tolerance, color="k", ls=":", label="tolerance")
axes[2].set_xlabel("step")
axes[2].set_ylabel("unbalanced force ratio")
axes[2].set_title("consolidation")
axes[2].legend(fontsize=8)
fig.tight_layout()
