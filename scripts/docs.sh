#!/usr/bin/env bash
# Build the documentation site into docs/_build/html (entry page: docs/_build/html/index.html).
# Installs the `docs` extra (Sphinx, numpydoc, sphinx-gallery, the theme) into .venv (setting the machine up first
# with scripts/setup.sh when .venv is missing), then runs sphinx-build with warnings as errors. The gallery
# (docs/examples/plot_*.py) runs at build time; the speed/accuracy page is regenerated from benchmarks/*.json.
# Extra arguments go to sphinx-build. A clean build (gallery rerun too): rm -rf docs/_build docs/auto_examples first.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    bash scripts/setup.sh
fi
# the docs extra of pyproject.toml, installed as requirements (the project itself is already installed editable, so
# its Cython extensions are not rebuilt); quick when they are already there
mapfile -t DOCS_REQS < <(.venv/bin/python -c '
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli, a dependency of the project there
    import tomli as tomllib
with open("pyproject.toml", "rb") as f:
    print("\n".join(tomllib.load(f)["project"]["optional-dependencies"]["docs"]))')
.venv/bin/python -m pip install -q "${DOCS_REQS[@]}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" MPLBACKEND=Agg
start=$(date +%s)
# -E: a fresh environment every time (every page re-read, so a module or name added since the last build never
# leaves a stale page or a missing stub); the gallery keeps its own cache (an unchanged example is not rerun)
.venv/bin/python -m sphinx -b html -E -W --keep-going -j 1 docs docs/_build/html "$@"
echo "docs built in $(( $(date +%s) - start )) s: docs/_build/html/index.html"
