"""Build the Cython extensions of the ``dem`` and ``morpho`` packages.

Every ``dem/*.pyx`` file becomes an extension ``dem.<name>``, every ``morpho/*.pyx`` one ``morpho.<name>`` (the
fitting kernel ``_fit_cy`` and the clump kernel ``_clump_cy``; ``morpho`` never imports ``dem``). Extensions are
compiled with -O3, and with OpenMP
when the compiler accepts ``-fopenmp`` (serial otherwise; the sources never ``cimport openmp`` directly).
"""
import glob
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
from Cython.Build import cythonize
from setuptools import Extension, setup


def _compiler_has_openmp():
    if os.environ.get("DEM_NO_OPENMP"):
        return False
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return False
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "t.c")
        with open(src, "w") as fh:
            fh.write("#include <omp.h>\nint main(void){return omp_get_max_threads() > 0 ? 0 : 1;}\n")
        try:
            res = subprocess.run([cc, "-fopenmp", src, "-o", os.path.join(tmp, "t")],
                                 capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return False
        return res.returncode == 0


OPENMP = _compiler_has_openmp() and sys.platform != "win32"
# no FMA contraction: the interleaved and the single support kernels must round alike (bit-identical), whatever
# the target's default (GCC contracts by default on aarch64)
compile_args = ["-O3", "-fno-math-errno", "-ffp-contract=off"] if sys.platform != "win32" else ["/O2"]
# no debug information (Python's CFLAGS carry -g): it was 80% of the extensions' size (wheel 5.9 -> 1.4 MB) and does
# not change the generated code; DEM_DEBUG_INFO=1 keeps it (profilers, gdb)
if sys.platform != "win32" and not os.environ.get("DEM_DEBUG_INFO"):
    compile_args.append("-g0")
link_args = []
if OPENMP:
    compile_args.append("-fopenmp")
    link_args.append("-fopenmp")

# per-extension extra flags: the engine's per-contact pipeline (geometry -> law -> record) is a chain of small inline
# functions behind the registry's interfaces; a larger inlining budget lets GCC fold them into the contact loops
_EXTRA_ARGS = {"dem._engine": ["--param=max-inline-insns-single=1200", "--param=large-function-growth=400", "-fno-tree-slp-vectorize"]
               if sys.platform != "win32" else []}

# DEM_EXTENSIONS=_contact,_engine restricts an in-place developer build to the named modules (of either package)
_only = {s.strip() for s in os.environ.get("DEM_EXTENSIONS", "").split(",") if s.strip()}
extensions = []
# every dem/*.pyx -> dem.<stem> and every morpho/*.pyx -> morpho.<stem>, same flags
for pkg in ("dem", "morpho"):
    for pyx in sorted(glob.glob(os.path.join(pkg, "*.pyx"))):
        stem = os.path.splitext(os.path.basename(pyx))[0]
        if _only and stem not in _only:
            continue
        name = pkg + "." + stem
        extensions.append(Extension(
            name, [pyx],
            include_dirs=[pkg, np.get_include()],
            # the inline math kernels (dem/_fastmath.h and its generated tables) are included by the C sources; the
            # engine's .pxi parts and the laws' .pxd headers are included by the .pyx (a change to one rebuilds)
            depends=sorted(glob.glob(os.path.join(pkg, "*.h")) + glob.glob(os.path.join(pkg, "*.pxi"))
                           + glob.glob(os.path.join(pkg, "*.pxd"))),
            define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
            extra_compile_args=compile_args + _EXTRA_ARGS.get(name, []),
            extra_link_args=link_args,
            # link libm explicitly so the kernels bind to the current versioned libm symbols (measured: <1% faster)
            libraries=["m"] if sys.platform.startswith("linux") else [],
        ))

setup(
    ext_modules=cythonize(
        extensions,
        compiler_directives={"language_level": "3", "boundscheck": False, "wraparound": False,
                             "cdivision": True, "initializedcheck": False},
        compile_time_env={"HAVE_OPENMP": OPENMP},
    ),
)
