"""Packaging: the wheel carries the Python modules and the compiled extensions (no generated C, no Cython sources),
the sdist what the build needs; the built wheel runs in a fresh venv outside the tree (scripts/check_wheel.sh);
CITATION.cff names the method's paper and the package version."""
import ast
import os
import re
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CYTHON = (".c", ".pyx", ".pxd", ".pxi", ".h")


def _source_version():
    tree = ast.parse((REPO / "morpho" / "_version.py").read_text())
    return next(n.value.value for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "__version__")


def _copy_project(dst):
    """The files setuptools reads (no extension is compiled: DEM_EXTENSIONS names none)."""
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE"):
        shutil.copy2(REPO / name, dst / name)
    for pkg in ("morpho", "dem"):
        shutil.copytree(REPO / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    # in-place build products sit beside the sources in a developer tree: they must not leak into any artefact
    (dst / "dem" / "_stale_generated.c").write_text("/* generated */\n")
    (dst / "dem" / "_stale.cpython-311-x86_64-linux-gnu.so").write_bytes(b"\x7fELF")


def _setup(cwd, *args):
    env = dict(os.environ, DEM_EXTENSIONS="__none__", PYTHONWARNINGS="ignore")
    res = subprocess.run([sys.executable, "setup.py", "-q", *args], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]


def test_build_py_carries_modules_not_c_or_cython_sources(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _copy_project(src)
    _setup(src, "build_py", "-d", str(tmp_path / "lib"))
    built = {p.relative_to(tmp_path / "lib").as_posix() for p in (tmp_path / "lib").rglob("*") if p.is_file()}
    modules = {f"{pkg}/{p.name}" for pkg in ("morpho", "dem") for p in (REPO / pkg).glob("*.py")}
    assert modules <= built, sorted(modules - built)
    assert not [b for b in built if b.endswith(CYTHON + (".so",))], sorted(built - modules)


def test_sdist_carries_the_build_sources_not_generated_c(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _copy_project(src)
    _setup(src, "sdist", "-d", str(tmp_path / "dist"))
    (sdist,) = (tmp_path / "dist").glob("*.tar.gz")
    names = {n.split("/", 1)[1] for n in tarfile.open(sdist).getnames() if "/" in n}
    need = {f"{pkg}/{p.name}" for pkg in ("morpho", "dem") for ext in ("py", "pyx", "pxd", "pxi", "h")
            for p in (REPO / pkg).glob("*." + ext)}
    need |= {"pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE"}
    assert need <= names, sorted(need - names)
    assert not [n for n in names if n.endswith((".c", ".so"))]


def test_extensions_are_built_without_debug_information():
    # Python's CFLAGS carry -g: 80% of the extensions' size; setup.py adds -g0 (machine code unchanged)
    text = (REPO / "setup.py").read_text()
    assert re.search(r'compile_args\.append\("-g0"\)', text)


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_tree():
    """scripts/check_wheel.sh: build (compiles every extension: ~1.5-4 min), install in a fresh venv, run."""
    if shutil.which("git") is None:
        pytest.skip("git is needed to list the sources")
    res = subprocess.run(["bash", str(REPO / "scripts" / "check_wheel.sh")], capture_output=True, text=True,
                         timeout=1800, env=dict(os.environ, PYTHON=sys.executable))
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert "wheel check passed" in res.stdout
    assert f"metadata {_source_version()}, source {_source_version()}" in res.stdout


# ------------------------------------------------------------------------------------------------ CITATION.cff
def _load_cff():
    text = (REPO / "CITATION.cff").read_text()
    try:
        import yaml
    except ImportError:
        yaml = None
    if yaml is not None:
        return yaml.safe_load(text), text
    # minimal check without PyYAML: the top-level keys and scalars
    data = {}
    for line in text.splitlines():
        m = re.match(r'^([A-Za-z-]+):\s*(.*)$', line)
        if m:
            data[m.group(1)] = m.group(2).strip().strip('"') or None
    return data, text


def test_citation_cff_names_the_paper_and_the_version():
    data, text = _load_cff()
    assert data["cff-version"] == "1.2.0"
    assert data["type"] == "software" and data["title"] and data["message"]
    assert str(data["version"]) == _source_version()
    import morpho
    assert str(data["version"]) == morpho.__version__
    assert "10.1002/nag.2951" in text and "poly-superellipsoid-based approach on particle morphology" in text
    if isinstance(data.get("preferred-citation"), dict):
        paper = data["preferred-citation"]
        assert paper["type"] == "article" and paper["doi"] == "10.1002/nag.2951"
        assert [a["family-names"] for a in paper["authors"]] == ["Zhao", "Zhao"]
        assert (paper["year"], paper["volume"], paper["issue"], paper["start"], paper["end"]) == \
            (2019, 43, 13, 2147, 2169)
        assert paper["journal"] == "International Journal for Numerical and Analytical Methods in Geomechanics"
        assert any(r.get("doi") == "10.1002/nag.2951" for r in data["references"])
        assert all("name" in a or "family-names" in a for a in data["authors"])
