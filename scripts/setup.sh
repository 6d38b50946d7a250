#!/usr/bin/env bash
# Set up everything on a fresh Debian/Ubuntu machine (root) or any machine with Python >= 3.10:
# system packages (libusb-1.0-0 for open3d; yade and liggghts to prove the DEM exports), a virtual
# environment in .venv and the project with its test, bench and peers extras (builds the Cython extensions;
# peers = the PyPI lammps + mpich wheels, so LAMMPS runs under mpirun without a system MPI).
# Idempotent: a second run only re-installs the project.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
SYSTEM_PACKAGES="libusb-1.0-0 libgomp1 python3-venv python3-dev build-essential yade liggghts"
if [ "${SKIP_APT:-0}" != 1 ] && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    if [ ! -f .venv/.apt-done ]; then
        echo "==> apt-get install $SYSTEM_PACKAGES"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq || echo "WARNING: apt-get update failed; trying the install anyway"
        apt-get install -y -qq --no-install-recommends $SYSTEM_PACKAGES >/dev/null \
            || echo "WARNING: apt-get could not install all of: $SYSTEM_PACKAGES (the export tests will skip yade/liggghts)"
    fi
else
    echo "NOTE: apt-get is not available (or not root). Install these with your package manager if missing:"
    echo "      libusb-1.0-0 (needed by open3d), a C compiler with OpenMP, and optionally yade and liggghts."
fi
if [ ! -x .venv/bin/python ]; then
    echo "==> creating .venv with $PY"
    "$PY" -m venv .venv
fi
mkdir -p .venv && touch .venv/.apt-done
echo "==> pip install -e .[test,bench,peers]"
.venv/bin/python -m pip install -q --upgrade pip "setuptools>=77" "Cython>=3.0"
.venv/bin/python -m pip install -q -e ".[test,bench,peers]"
.venv/bin/python -c "import morpho, dem._geometry; print('morpho', morpho.__version__, 'and dem extensions ready')"
# The lammps wheel's lmp links the mpich wheel's libmpi.so.12, which is not on the library path. morpho finds it
# (morpho.export.lammps_command, the exported run.sh); .venv/bin/lmp-mpi does the same for hand-written inputs:
#   .venv/bin/lmp-mpi NPROCS -in in.file
cat > .venv/bin/lmp-mpi <<'LMPMPI'
#!/usr/bin/env bash
# lmp-mpi NPROCS [lmp arguments]: the PyPI LAMMPS on NPROCS MPI ranks, the mpich wheel's library path set
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
NP="${1:?usage: lmp-mpi NPROCS [lmp arguments]}"
shift
eval "$("$HERE/python" -c 'from morpho.export import _lammps_paths as p; import shlex
d = p(); print(" ".join(k + "=" + shlex.quote(v) for k, v in d.items()))')"
if [ -n "$MPI_LIBDIR" ]; then export LD_LIBRARY_PATH="$MPI_LIBDIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"; fi
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
if [ "$NP" = 1 ]; then exec "${LMP_FOUND:-lmp}" "$@"; fi
exec "${MPIRUN_FOUND:-mpirun}" -np "$NP" "${LMP_FOUND:-lmp}" "$@"
LMPMPI
chmod +x .venv/bin/lmp-mpi
if .venv/bin/lmp-mpi 1 -h >/dev/null 2>&1; then
    echo "LAMMPS ready: $(.venv/bin/lmp-mpi 1 -h | grep -m1 'Simulator')"
else
    echo "WARNING: LAMMPS (pip lammps + mpich) does not run here; the LAMMPS peer tests will skip"
fi
