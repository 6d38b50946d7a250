"""
A grain library matched to a Sand Atlas table
=============================================

:meth:`morpho.GrainLibrary.match_descriptors` builds a library whose flatness S/I, elongation I/L and equivalent
diameter follow a real sand's descriptor table (rows drawn with replacement, so their joint distribution is kept;
each row becomes a PSE with random exponents and eccentricities whose inertia-equivalent ratios equal the row's).
The table here is Ottawa sand at 7.3 um from the Sand Atlas (``../shared/data/sand_atlas/ottawa-0000009.csv``
beside the repository, or the shipped Hamburg sand table ``data/sand_tables/`` when absent). Command line:
``morpho library --match ottawa-0000009.csv --n 2000 -o ottawa.json`` then ``morpho describe ottawa.json -o d/``.
"""
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from morpho import GrainLibrary
from morpho.descriptors import read_sand_atlas_csv, zingg_class, zingg_diagram


def repo_root():
    here = Path(globals().get("__file__", Path.cwd() / "x")).resolve().parent
    return next(p for p in [here, *here.parents] if (p / "pyproject.toml").exists())


ROOT = repo_root()
table_path = ROOT.parent / "shared" / "data" / "sand_atlas" / "ottawa-0000009.csv"
if not table_path.exists():
    table_path = next((ROOT / "data" / "sand_tables").glob("*.csv"))
sand = read_sand_atlas_csv(table_path)            # lengths converted to metres from the header's unit
print(f"{table_path.name}: {len(sand)} grains, median equivalent diameter "
      f"{1e6 * np.median(sand['equivalent_diameter']):.0f} um")

library = GrainLibrary.match_descriptors(table_path, n=1000, seed=0)
print(f"library: {len(library.params)} grains, KS distances to the table: "
      + ", ".join(f"{k} {v:.3f}" for k, v in library.metadata["ks_distances"].items()))

# %%
# The Zingg diagram
# -----------------
# :func:`morpho.descriptors.zingg_diagram` writes the figure that ``morpho describe`` makes: elongation I/L
# against flatness S/I with the 2/3 class boundaries (sphere, disc, rod, blade), the library over the sand.
desc = library.descriptors(surface_area=False)
out = Path(tempfile.mkdtemp()) / "zingg.png"
zingg_diagram(desc, out, reference=sand, label="matched library", reference_label=table_path.stem,
              title="Zingg diagram")
fig, ax = plt.subplots(figsize=(5.5, 5.3))
ax.imshow(plt.imread(out))
ax.set_axis_off()

# %%
# The matched distributions
# -------------------------
fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
for ax, col, scale, unit in zip(axes, ("flatness", "elongation", "equivalent_diameter"), (1, 1, 1e6),
                                ("", "", " (um)")):
    ref = np.asarray(sand[col]) * scale
    lib = np.asarray(desc[col]) * scale
    bins = np.linspace(min(ref.min(), lib.min()), max(ref.max(), lib.max()), 30)
    ax.hist(ref, bins=bins, density=True, alpha=0.5, color="0.5", label="Sand Atlas")
    ax.hist(lib, bins=bins, density=True, histtype="step", lw=2, color="tab:blue", label="library")
    ax.set_xlabel(col + unit)
axes[0].legend(fontsize=8)
fig.tight_layout()
classes, counts = np.unique(zingg_class(desc["flatness"], desc["elongation"]), return_counts=True)
print("Zingg classes of the library:", dict(zip(classes.tolist(), counts.tolist())))
