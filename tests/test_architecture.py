"""The packages' architecture rules, checked on the source (no import of the packages themselves).

* no import circle among the modules of ``dem`` and ``morpho`` (every import counts, at module top or not);
* the lower layers of the engine never import the simulation that composes them (``dem.state``, ``dem.walls``,
  ``dem.updaters``, ``dem.cell``, ``dem.materials``, ``dem.laws`` and what they import);
* ``morpho`` never imports ``dem``;
* no module reaches into another's private attributes: ``obj._x`` only on ``self``/``cls``/``super()`` or for a
  member that a class of the same module defines; ``from M import _x`` only for a package-private *module*;
* imports at module top, except optional heavy third-party packages imported where they are used (plots, meshes,
  solvers, clusters), so that ``import dem`` / ``import morpho`` stay light.

Each failure lists ``file:line`` of every offence.
"""
import ast
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dem", "morpho")

#: third-party packages a function may import where it needs them (heavy to import, used by a few paths)
LAZY_OK = {"matplotlib", "trimesh", "open3d", "pyceres", "skimage", "tifffile", "dask", "distributed", "pyarrow",
           "pandas", "mpmath", "scipy", "tqdm", "vtk", "numba", "lammps", "yaml", "mpl_toolkits"}
#: underscore members that are public API of the standard library (namedtuple)
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}
#: modules of the engine below the simulation (they must not import it, directly or through others)
LOWER = ("dem.state", "dem.walls", "dem.updaters", "dem.cell", "dem.materials", "dem.laws", "dem.motions",
         "dem.particles", "dem.wallset")


def _modules():
    out = {}
    for pkg in PACKAGES:
        for dirpath, dirnames, filenames in os.walk(ROOT / pkg):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            for f in filenames:
                if f.endswith(".py"):
                    p = Path(dirpath) / f
                    name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
                    if name.endswith(".__init__"):
                        name = name[: -len(".__init__")]
                    out[name] = p
    return out


MODULES = _modules()
_TREES = {name: ast.parse(p.read_text(), filename=str(p)) for name, p in MODULES.items()}


def _is_package(name):
    return MODULES[name].name == "__init__.py"


def _is_module(dotted):
    """True for a module of the packages, compiled or not (``dem._engine`` counts)."""
    if dotted in MODULES:
        return True
    parts = dotted.split(".")
    base = ROOT.joinpath(*parts)
    return base.with_suffix(".pyx").exists() or base.is_dir()


def _resolve(name, node):
    """Absolute module names an import node of module ``name`` refers to (within the packages only)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] in PACKAGES]
    if node.level:
        base = name.split(".") if _is_package(name) else name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        mod = ".".join(base + ([node.module] if node.module else []))
    else:
        mod = node.module or ""
    if mod.split(".")[0] not in PACKAGES:
        return []
    out = []
    for a in node.names:
        sub = f"{mod}.{a.name}"
        out.append(sub if _is_module(sub) else mod)
    return out


def _loc(name, node):
    return f"{MODULES[name].relative_to(ROOT)}:{node.lineno}"


def _edges():
    edges = {}
    for name, tree in _TREES.items():
        deps = {}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _resolve(name, node):
                    while target not in MODULES and "." in target:
                        target = target.rsplit(".", 1)[0]
                    if target in MODULES and target != name:
                        deps.setdefault(target, _loc(name, node))
        edges[name] = deps
    return edges


EDGES = _edges()


def _cycles():
    """Strongly connected components with more than one module (Tarjan), package __init__ re-exports excluded:
    a package importing its own submodules to re-export them is not a circle unless a submodule imports the
    package back, which then shows as an edge submodule -> package."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in EDGES[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(EDGES):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    problems = []
    for comp in _cycles():
        members = set(comp)
        links = [f"{a} -> {b} ({EDGES[a][b]})" for a in comp for b in EDGES[a] if b in members]
        problems.append("circle: " + ", ".join(comp) + "\n    " + "\n    ".join(links))
    assert not problems, "\n".join(problems)


def _reachable(start):
    seen, todo = set(), [start]
    while todo:
        v = todo.pop()
        for w in EDGES.get(v, ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def test_lower_layers_never_import_the_simulation():
    problems = []
    for name in MODULES:
        if any(name == low or name.startswith(low + ".") for low in LOWER):
            if "dem.simulation" in _reachable(name):
                direct = EDGES[name].get("dem.simulation")
                problems.append(f"{name} imports dem.simulation" + (f" ({direct})" if direct else " (through others)"))
    assert not problems, "\n".join(problems)


def test_morpho_never_imports_dem():
    problems = [f"{name} -> {t} ({where})" for name in MODULES if name.startswith("morpho")
                for t, where in EDGES[name].items() if t.startswith("dem")]
    assert not problems, "\n".join(problems)


def _own_members(tree):
    """Underscore names defined as members by the classes of one module (``self._x = ...``, methods, class
    attributes), and its own module-level underscore names."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    own.add(item.name)
                elif isinstance(item, (ast.Assign, ast.AnnAssign)):
                    targets = item.targets if isinstance(item, ast.Assign) else [item.target]
                    for t in targets:
                        if isinstance(t, ast.Name):
                            own.add(t.id)
            for sub in ast.walk(node):
                if (isinstance(sub, ast.Attribute) and isinstance(sub.ctx, ast.Store)
                        and isinstance(sub.value, ast.Name) and sub.value.id in ("self", "cls")):
                    own.add(sub.attr)
                if (isinstance(sub, ast.Assign) and len(sub.targets) == 1 and isinstance(sub.targets[0], ast.Name)
                        and sub.targets[0].id == "__slots__" and isinstance(sub.value, (ast.Tuple, ast.List))):
                    own.update(e.value for e in sub.value.elts if isinstance(e, ast.Constant))
    return own


def _reach_ins(name, tree, where):
    """``where(node)`` -> location text; returns the offences of one module."""
    problems = []
    own = _own_members(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            a = node.attr
            if not a.startswith("_") or a.startswith("__") or a in PUBLIC_UNDERSCORE or a in own:
                continue
            v = node.value
            if isinstance(v, ast.Name) and v.id in ("self", "cls"):
                continue
            if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id == "super":
                continue
            problems.append(f"{where(node)}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    if node.level == 0 and (node.module or "").split(".")[0] not in PACKAGES:
                        problems.append(f"{where(node)}: from {node.module} import {alias.name}")
                        continue
                    targets = _resolve(name, ast.ImportFrom(module=node.module, names=[alias], level=node.level))
                    if not targets or not targets[0].endswith("." + alias.name):
                        problems.append(f"{where(node)}: from {'.' * node.level}{node.module or ''} "
                                        f"import {alias.name}")
    return problems


def _inner_imports(tree, where):
    problems = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                tops = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                tops = ["." if node.level else (node.module or "").split(".")[0]]
            else:
                continue
            if not all(t in LAZY_OK for t in tops):
                problems.append(f"{where(node)}: {ast.unparse(node)}")
    return sorted(set(problems))


def test_no_private_reach_ins():
    problems = []
    for name, tree in _TREES.items():
        problems += _reach_ins(name, tree, lambda node, name=name: _loc(name, node))
    assert not problems, f"{len(problems)} private reach-ins:\n" + "\n".join(problems)


def test_imports_at_module_top():
    problems = []
    for name, tree in _TREES.items():
        problems += _inner_imports(tree, lambda node, name=name: _loc(name, node))
    assert not problems, f"{len(problems)} imports inside functions:\n" + "\n".join(problems)


@pytest.mark.parametrize("rule", ["cycle", "reach-in", "lazy"])
def test_the_checks_catch_what_they_are_for(rule, tmp_path, monkeypatch):
    """The rules are not vacuous: each fires on a small constructed offence."""
    if rule == "cycle":
        saved = {k: dict(v) for k, v in EDGES.items()}
        try:
            EDGES["dem.laws"]["dem.simulation"] = "constructed"
            EDGES["dem.simulation"]["dem.laws"] = "constructed"
            assert any({"dem.laws", "dem.simulation"} <= set(c) for c in _cycles())
        finally:
            EDGES.clear()
            EDGES.update(saved)
    elif rule == "reach-in":
        at = lambda node: str(node.lineno)  # noqa: E731
        bad = ast.parse("from .ct import _check\ndef f(sim):\n    return sim._engine\n")
        assert _reach_ins("dem.laws", bad, at) == ["1: from .ct import _check", "3: sim._engine"]
        ok = ast.parse("from . import _engine\nclass A:\n    def __init__(self):\n        self._x = 1\n"
                       "    def eq(self, o):\n        return o._x + super()._y + self._z\n")
        assert _reach_ins("dem.laws", ok, at) == []
    else:
        at = lambda node: str(node.lineno)  # noqa: E731
        tree = ast.parse("import os\ndef f():\n    from .simulation import Simulation\n    import matplotlib\n"
                         "    import json\n")
        assert _inner_imports(tree, at) == ["3: from .simulation import Simulation", "5: import json"]
