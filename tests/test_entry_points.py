"""``python -m morpho`` / ``python -m dem`` behave as the console scripts; ``--version`` is the package metadata."""
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import dem
import morpho
from morpho import _version

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*args, cwd=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(list(args), capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


def _installed_version():
    try:
        return metadata.version("pse-toolkit")
    except metadata.PackageNotFoundError:
        return None


@pytest.mark.parametrize("pkg", ["morpho", "dem"])
def test_python_m_help_matches_console_script(pkg, tmp_path):
    mod = _run(sys.executable, "-m", pkg, "--help", cwd=tmp_path)
    assert mod.returncode == 0, mod.stderr
    assert f"usage: {pkg} " in mod.stdout
    script = BIN / pkg
    if script.exists():
        con = _run(str(script), "--help", cwd=tmp_path)
        assert con.returncode == 0
        assert con.stdout == mod.stdout


@pytest.mark.parametrize("pkg, argv, code", [
    ("morpho", [], 2),                              # no command: the help and exit code 2
    ("dem", [], 2),                                 # argparse: the command is required
    ("dem", ["run", "no_such_scene.toml"], 2),      # a library error: message, exit code 2
    ("morpho", ["mass", "no_such_file.json"], 1),   # a library error: message, exit code 1
    ("dem", ["demo", "nonsense"], 2),
])
def test_python_m_exit_codes_propagate(pkg, argv, code, tmp_path):
    mod = _run(sys.executable, "-m", pkg, *argv, cwd=tmp_path)
    assert mod.returncode == code, (mod.stdout, mod.stderr)
    script = BIN / pkg
    if script.exists():
        con = _run(str(script), *argv, cwd=tmp_path)
        assert con.returncode == mod.returncode
        assert con.stderr == mod.stderr


@pytest.mark.parametrize("pkg", ["morpho", "dem"])
def test_version_is_the_package_metadata(pkg, tmp_path):
    out = _run(sys.executable, "-m", pkg, "--version", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    installed = _installed_version()
    expected = installed if installed is not None else morpho.__version__
    assert out.stdout.strip() == f"{pkg} {expected}"


def test_one_version_everywhere():
    # morpho/_version.py is the single source: both packages re-export it and pyproject reads it
    assert morpho.__version__ is _version.__version__
    assert dem.__version__ is _version.__version__
    text = (REPO / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in text and "morpho._version.__version__" in text
    assert "\nversion = " not in text.split("[project]", 1)[1].split("\n[", 1)[0]
    installed = _installed_version()
    if installed is not None:
        assert installed == morpho.__version__
    assert _version.distribution_version() == (installed or morpho.__version__)


def test_distribution_version_falls_back(monkeypatch):
    def missing(name):
        raise metadata.PackageNotFoundError(name)
    monkeypatch.setattr(metadata, "version", missing)
    assert _version.distribution_version() == _version.__version__
