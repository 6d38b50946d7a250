"""Write the API reference pages ``docs/api/PACKAGE.rst`` and ``docs/api/PACKAGE.MODULE.rst`` from the code.

Run ``.venv/bin/python docs/_ext/api_pages.py`` after adding or removing a public name or module of ``morpho`` or
``dem`` (``tests/test_docs_api.py`` fails until the pages list it), then review the diff and commit the pages.
``--check`` only reports the pages that would change (exit status 1 if any).

Public names are those of ``tests/test_docs_api.py``: a module's ``__all__`` (without ``__version__``), or the names
it defines without a leading underscore. Each module page has an ``automodule`` (the module docstring) and one
``autosummary`` list (stub pages in ``api/generated/``) per kind: classes, functions, constants. A package page
lists the package's exports, each linked to the page of the module that defines it, and a toctree of its modules.
``docs/api/index.rst`` is written by hand.
"""
import importlib
import inspect
import pkgutil
import sys
import types
from pathlib import Path

API = Path(__file__).resolve().parents[1] / "api"
PACKAGES = ("morpho", "dem")
KINDS = ("Classes", "Functions", "Constants")


def public_names(module):
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n, v in vars(module).items()
                 if not n.startswith("_") and not isinstance(v, types.ModuleType)
                 and getattr(v, "__module__", module.__name__) == module.__name__]
    return [n for n in names if n != "__version__"]


def _kind(obj):
    if isinstance(obj, types.ModuleType):
        return "Modules"
    if inspect.isclass(obj):
        return "Classes"
    return "Functions" if callable(obj) else "Constants"


def _title(text, char):
    return [text, char * len(text), ""]


def _autosummary(entries, toctree):
    out = [".. autosummary::"]
    if toctree:
        out.append("   :toctree: generated/")
    return out + [""] + [f"   {e}" for e in entries] + [""]


def module_page(name):
    module = importlib.import_module(name)
    groups = {}
    for n in public_names(module):
        groups.setdefault(_kind(getattr(module, n)), []).append(n)
    out = _title(f"``{name}``", "=") + [f".. automodule:: {name}", "", f".. currentmodule:: {name}", ""]
    for kind in KINDS:
        if kind in groups:
            out += _title(kind, "-") + _autosummary(groups[kind], toctree=True)
    return "\n".join(out)


def package_page(package, modules):
    pkg = importlib.import_module(package)
    groups = {}
    for n in public_names(pkg):
        obj = getattr(pkg, n)
        if isinstance(obj, types.ModuleType):
            groups.setdefault("Modules", []).append(obj.__name__.split(".", 1)[1])
            continue
        home = next((m for m in modules if n in public_names(importlib.import_module(m))
                     and getattr(importlib.import_module(m), n) is obj), None)
        if home is None:
            raise ValueError(f"{package}.{n} is exported but no public module of {package} lists it")
        groups.setdefault(_kind(obj), []).append(f"~{home.split('.', 1)[1]}.{n}")
    out = _title(f"``{package}``", "=") + [f".. automodule:: {package}", "",
                                           f"Names exported by ``{package}`` (each documented in its module below).",
                                           ""]
    for kind in ("Classes", "Functions", "Modules"):
        if kind in groups:
            out += _title(kind, "-") + _autosummary(groups[kind], toctree=False)
    out += _title(f"Modules of ``{package}``", "-") + [".. toctree::", "   :maxdepth: 1", ""]
    out += [f"   {m}" for m in modules] + [""]
    return "\n".join(out)


def children(package):
    """The public modules and subpackages directly below ``package`` (dotted names, sorted)."""
    pkg = importlib.import_module(package)
    return sorted(f"{package}.{m.name}" for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))


def pages():
    """{file name: text} of every generated page (subpackages such as ``dem.geomech`` get a module page that
    lists their own modules, each with its page)."""
    out = {}
    for package in PACKAGES:
        modules = children(package)
        out[f"{package}.rst"] = package_page(package, modules)
        todo = list(modules)
        while todo:
            m = todo.pop(0)
            text = module_page(m)
            if hasattr(importlib.import_module(m), "__path__"):
                kids = children(m)
                text += "\n" + "\n".join(_title(f"Modules of ``{m}``", "-") + [".. toctree::", "   :maxdepth: 1", ""]
                                          + [f"   {k}" for k in kids] + [""])
                todo += kids
            out[f"{m}.rst"] = text
    return out


def main(argv):
    check = "--check" in argv
    want = pages()
    have = {p.name for p in API.glob("*.rst") if p.name != "index.rst"}
    changed = [n for n, t in want.items() if not (API / n).exists() or (API / n).read_text(encoding="utf-8") != t]
    stale = sorted(have - set(want))
    for n in changed:
        print(("would write " if check else "wrote ") + f"docs/api/{n}")
        if not check:
            (API / n).write_text(want[n], encoding="utf-8")
    for n in stale:
        print(("would remove " if check else "removed ") + f"docs/api/{n}")
        if not check:
            (API / n).unlink()
    return 1 if check and (changed or stale) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
