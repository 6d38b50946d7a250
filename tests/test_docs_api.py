"""The API reference (docs/api/*.rst) lists every public name of morpho and dem, and nothing that does not exist.

Public: the names in a module's ``__all__`` (without ``__version__``), or, for a module without ``__all__``, the
names not starting with ``_`` that are not modules and not imported from elsewhere. Public submodules: the modules
of each package whose names do not start with ``_``; each has a page ``docs/api/PACKAGE.MODULE.rst`` listed in the
package page's toctree. The lists are read from the ``.. autosummary::`` directives of the sources, so a new public
function, class or constant without an entry fails here (no Sphinx needed). ``python docs/_ext/api_pages.py`` writes
the pages from the code (then review and commit them).
"""
import importlib
import pkgutil
import re
import types
from pathlib import Path

import pytest

API = Path(__file__).resolve().parents[1] / "docs" / "api"
FIX = "(run .venv/bin/python docs/_ext/api_pages.py, review and commit the pages)"
PACKAGES = ("morpho", "dem")


def public_names(module):
    """Public names of a module: its ``__all__``, or what it defines without a leading underscore."""
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n, v in vars(module).items()
                 if not n.startswith("_") and not isinstance(v, types.ModuleType)
                 and getattr(v, "__module__", module.__name__) == module.__name__]
    return sorted(n for n in names if n != "__version__")


def public_submodules(package):
    """Every public module below ``package``, subpackages' modules included (e.g. ``dem.geomech.oedometer``)."""
    out = []
    for m in pkgutil.iter_modules(package.__path__):
        if m.name.startswith("_"):
            continue
        name = f"{package.__name__}.{m.name}"
        out.append(name)
        if m.ispkg:
            out += public_submodules(importlib.import_module(name))
    return sorted(out)


def _directive_blocks(text, directive):
    """The content lines (stripped, options and blanks dropped) of every ``.. directive::`` block of rst text."""
    blocks = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if re.match(rf"^\s*\.\. {directive}::\s*$", lines[i]):
            indent = len(lines[i]) - len(lines[i].lstrip())
            block = []
            i += 1
            while i < len(lines) and (not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) > indent):
                entry = lines[i].strip()
                if entry and not entry.startswith(":"):
                    block.append(entry)
                i += 1
            blocks.append(block)
        else:
            i += 1
    return blocks


def documented_entries(rst_text):
    """Autosummary entries of an rst page, as written (e.g. ``~fit.fit_points``, ``PRESETS``)."""
    return [e for block in _directive_blocks(rst_text, "autosummary") for e in block]


def undocumented(module, rst_text):
    """Public names of ``module`` that no autosummary entry of ``rst_text`` names (last dotted component)."""
    listed = {e.lstrip("~").split(".")[-1] for e in documented_entries(rst_text)}
    return [n for n in public_names(module) if n not in listed]


def _page(name):
    path = API / f"{name}.rst"
    assert path.exists(), f"no API page {path.relative_to(API.parents[1])} for {name} {FIX}"
    return path.read_text(encoding="utf-8")


def _current_module(rst_text, default):
    m = re.findall(r"^\.\. (?:currentmodule|automodule):: (\S+)", rst_text, flags=re.M)
    return m[-1] if m else default


@pytest.mark.parametrize("package", PACKAGES)
def test_package_exports_are_documented(package):
    pkg = importlib.import_module(package)
    text = _page(package)
    missing = undocumented(pkg, text)
    assert not missing, f"{package}: public names missing from docs/api/{package}.rst: {missing} {FIX}"


def _submodule_params():
    out = []
    for package in PACKAGES:
        out += public_submodules(importlib.import_module(package))
    return out


@pytest.mark.parametrize("module_name", _submodule_params())
def test_submodule_is_documented(module_name):
    module = importlib.import_module(module_name)
    package = module_name.rsplit(".", 1)[0]
    text = _page(module_name)
    missing = undocumented(module, text)
    assert not missing, f"{module_name}: public names missing from docs/api/{module_name}.rst: {missing} {FIX}"
    toctree = [e for block in _directive_blocks(_page(package), "toctree") for e in block]
    assert module_name in toctree, f"docs/api/{package}.rst does not list {module_name} in its toctree"


@pytest.mark.parametrize("name", PACKAGES + tuple(_submodule_params()))
def test_documented_entries_exist(name):
    """Every autosummary entry resolves to a real object (relative to the page's current module)."""
    text = _page(name)
    base = _current_module(text, name)
    for entry in documented_entries(text):
        dotted = entry.lstrip("~")
        obj = importlib.import_module(base)
        for part in dotted.split("."):
            assert hasattr(obj, part), f"docs/api/{name}.rst lists {entry!r}, which {base} does not have"
            obj = getattr(obj, part)


def test_every_api_page_is_reachable():
    index = [e for block in _directive_blocks(_page("index"), "toctree") for e in block]
    assert set(index) == set(PACKAGES)
    expected = {"index", *PACKAGES, *_submodule_params()}
    pages = {p.stem for p in API.glob("*.rst")}
    assert pages == expected, f"API pages without a module or modules without a page: {pages ^ expected} {FIX}"


def test_checker_flags_an_undocumented_name():
    """The checker itself: a module with a new public function that its page does not list is reported."""
    fake = types.ModuleType("fake")
    fake.__all__ = ["documented", "brand_new"]
    text = ".. currentmodule:: fake\n\n.. autosummary::\n   :toctree: generated/\n\n   documented\n\nMore text\n"
    assert undocumented(fake, text) == ["brand_new"]
    # names from a package page with relative, tilde-prefixed entries count by their last component
    assert undocumented(fake, ".. autosummary::\n\n   ~sub.documented\n   ~other.brand_new\n") == []
    # a module without __all__: what it defines, not what it imports
    bare = types.ModuleType("bare")
    exec("import os\nfrom math import sqrt\nLIMIT = 3\ndef main():\n    pass\ndef _private():\n    pass\n",
         bare.__dict__)
    assert public_names(bare) == ["LIMIT", "main"]
