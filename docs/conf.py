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


_HOMES = {}


def _home_module(package, name):
    """The public module of ``package`` that documents ``package.name`` (the API pages' canonical place)."""
    import importlib
    import pkgutil

    key = (package, name)
    if key not in _HOMES:
        _HOMES[key] = None
        pkg = importlib.import_module(package)
        obj = getattr(pkg, name, None)
        if obj is not None and not isinstance(obj, type(sys)):
            for m in sorted(i.name for i in pkgutil.iter_modules(pkg.__path__) if not i.name.startswith("_")):
                mod = importlib.import_module(f"{package}.{m}")
                if name in getattr(mod, "__all__", ()) and getattr(mod, name, None) is obj:
                    _HOMES[key] = mod.__name__
                    break
    return _HOMES[key]


def _resolve_package_alias(app, env, node, contnode):
    """Cross-references to package exports (``dem.Simulation.run``, ``morpho.GrainLibrary``) resolve to the page of
    the module that documents them (``dem.simulation.Simulation.run``)."""
    if node.get("refdomain") != "py":
        return None
    parts = node.get("reftarget", "").lstrip("~.").split(".")
    if len(parts) >= 2 and parts[0] in ("morpho", "dem"):
        home, rest = _home_module(parts[0], parts[1]), parts[1:]
    else:   # an unqualified export in a docstring (``Simulation``, ``FitResult.covariance``): unique across packages
        homes = {h for h in (_home_module(p, parts[0]) for p in ("morpho", "dem")) if h}
        home, rest = (homes.pop() if len(homes) == 1 else None), parts
    if home is None:
        return None
    target = ".".join([home] + rest)
    return env.get_domain("py").resolve_xref(env, node.get("refdoc"), app.builder, node.get("reftype"), target,
                                             node, contnode)


def setup(app):
    app.connect("autodoc-process-docstring", _drop_builtin_type_docstring, priority=100)
    app.connect("missing-reference", _resolve_package_alias)
