"""Sphinx configuration of the pse-toolkit documentation (built by ``bash scripts/docs.sh``)."""
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))          # _ext: build-time generators (speed/accuracy page, CLI help)

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import morpho  # noqa: E402  (the installed project: scripts/setup.sh installs it editable)

project = "pse-toolkit"
author = "PSE toolkit developers"
copyright = "PSE toolkit developers, BSD-3-Clause"
version = release = morpho.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "_ext.generated",
]

templates_path = ["_templates"]
exclude_patterns = ["_build", "generated", "examples/README.rst", "**.ipynb_checkpoints", "sg_execution_times.rst"]
root_doc = "index"

# API reference: stub pages generated from the autosummary lists in api/*.rst
autosummary_generate = True
autosummary_generate_overwrite = True
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"
autoclass_content = "class"
numpydoc_show_class_members = False    # members are documented by the class template (autodoc :members:)
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks = set()

# gallery: every docs/examples/plot_*.py runs at build time, its figures go into the page
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"_common\.py",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "abort_on_example_error": True,
    "remove_config_comments": True,
    "show_memory": False,
    "min_reported_time": 0,
    "capture_repr": (),
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
    "write_computation_times": True,
}

html_theme = "pydata_sphinx_theme"
html_title = f"pse-toolkit {release}"
html_static_path = ["_static"]
html_css_files = ["custom.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "navbar_align": "left",
    "secondary_sidebar_items": ["page-toc"],
}
html_sidebars = {"**": ["sidebar-nav-bs"]}
html_show_sourcelink = False
pygments_style = "sphinx"


def _drop_builtin_type_docstring(app, what, name, obj, options, lines):
    """Module constants (a tuple, dict, str) have no docstring of their own: autodoc would show their type's."""
    doc = getattr(type(obj), "__doc__", None)
    if what in ("data", "attribute") and lines and doc and type(obj).__module__ == "builtins":
        if doc.strip().splitlines()[0].strip() in (line.strip() for line in lines):
            lines[:] = [f"Module constant ({type(obj).__name__}); its meaning is given in the module's documentation."]


def setup(app):
    app.connect("autodoc-process-docstring", _drop_builtin_type_docstring, priority=100)
