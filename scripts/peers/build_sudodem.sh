#!/usr/bin/env bash
# Build SudoDEM (the paper's own code, GPL-3.0, https://github.com/SudoDEM/SudoDEM) headless on Debian 12.
#
#   scripts/peers/build_sudodem.sh SRC [PREFIX]
#
# SRC     a SudoDEM source tree you cloned yourself (the folder holding SudoDEM3D/); no SudoDEM code is part of
#         this repository and this script is not part of CI.
# PREFIX  install prefix (default SRC/build-headless/install); the binary is PREFIX/bin/sudodem3d.
#
# What it does (each step is logged to SRC/build-headless/build.log; a failure exits non-zero naming the step):
#   deps       apt-get the Debian packages it needs (SKIP_APT=1 skips; nothing is downloaded outside Debian/PyPI:
#              the upstream scripts fetch pinned Boost/Eigen/minieigen/QGLViewer tarballs, we use Debian's instead)
#   copy       copies SRC/SudoDEM3D to SRC/build-headless/src once (the user's tree is never modified)
#   patch      patches the COPY (listed in SRC/build-headless/patches.log):
#                * Python 3.8 -> the Debian interpreter /usr/bin/python3 (3.11) and its libpython
#                * -lboost_python38 -> -lboost_python311 (Debian libboost-python1.74-dev), Boost and Eigen from
#                  /usr instead of the bundled ../3rdlib/HeaderLib
#                * GUI off: _utils no longer links _GLViewer; its OpenGL includes and SaveSnapshot are guarded by
#                  SUDODEM_OPENGL (as the rest of the tree already is)
#                * GUI off: lib/nogl_stubs.cpp gives the Gl1_* render functors (declared unguarded upstream) their
#                  vtables; core/main/sudodem.cpp gets #include <sstream> (gcc 12)
#                * drops -save-temps (writes GBs of .ii files), install prefix from the PREFIX argument
#                * FAST_BUILD=1 (default): the per-step code of a PolySuperellipsoid run (core/, lib/, the collider,
#                  dispatchers, interaction loop, walls, PolySuperellipsoid*.cpp, NewtonIntegrator.cpp: $HOT below)
#                  keeps the upstream Release flags (-O3), combined 7 to a file, and comes first in the link (so the
#                  linker keeps its copies of inline functions); every other translation unit (other shapes, FEM,
#                  GJK, engines not used per step, the Python wrappers) is compiled with -O0, combined 8 to a file
#                  (upstream's CombineSources, as its CHUNKSIZE option). Several times less compile work on a
#                  shared 2-core machine. FAST_BUILD=0: upstream
#                  flags everywhere.
#   configure  cmake -DENABLE_GUI=OFF (Release, OpenMP on; run with OMP_NUM_THREADS / -j1 for one thread)
#   build      nice -n 10 make -j${JOBS:-2}
#   install    make install into PREFIX
#   smoke      sudodem3d -n (started by name with PREFIX/bin on PATH: it finds its libraries from there) on a
#              two-PolySuperellipsoid script. Run your scripts the same way: PATH=PREFIX/bin:$PATH sudodem3d -n x.py
# Idempotent: rerunning skips the copy/patch when done and lets make rebuild only what changed.
# STOP_AFTER=configure (or deps, copy, patch, build, install) stops after that step.
set -u -o pipefail

SRC=${1:?usage: build_sudodem.sh SRC [PREFIX]}
SRC=$(cd "$SRC" && pwd) || { echo "build_sudodem: SRC '$1' is not a directory" >&2; exit 2; }
WORK=${BUILD_DIR:-$SRC/build-headless}
PREFIX=${2:-$WORK/install}
JOBS=${JOBS:-2}
PY=${SUDODEM_PYTHON:-/usr/bin/python3}
mkdir -p "$WORK" "$PREFIX"
PREFIX=$(cd "$PREFIX" && pwd)
LOG=$WORK/build.log
STEP=start

log() { echo "[$(date -u +%H:%M:%S)] $*" | tee -a "$LOG"; }
fail() { log "FAILED at step '$STEP' (see $LOG)"; exit 1; }
step() { # STOP_AFTER=<step> ends the run (exit 0) when the next step would start, e.g. to check the patches
    if [ -n "${STOP_AFTER:-}" ] && [ "$STEP" = "$STOP_AFTER" ]; then log "STOP_AFTER=$STOP_AFTER: done"; exit 0; fi
    STEP=$1; log "== step: $1"; }
run() { log "+ $*"; "$@" >>"$LOG" 2>&1 || fail; }

step check-source
[ -f "$SRC/SudoDEM3D/CMakeLists.txt" ] || { log "no SudoDEM3D/CMakeLists.txt under $SRC"; fail; }
grep -q "boost_python" "$SRC/SudoDEM3D/CMakeLists.txt" || { log "unexpected CMakeLists.txt (no boost_python)"; fail; }

step deps
PKGS="build-essential cmake python3-dev python3-numpy python3-tk python3-minieigen libeigen3-dev libbz2-dev
zlib1g-dev libboost-python1.74-dev libboost-thread1.74-dev libboost-filesystem1.74-dev libboost-iostreams1.74-dev
libboost-regex1.74-dev libboost-serialization1.74-dev libboost-system1.74-dev libboost-date-time1.74-dev"
if [ "${SKIP_APT:-0}" = 1 ]; then
    log "SKIP_APT=1: not installing"
else
    missing=""
    for p in $PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
    if [ -n "$missing" ]; then
        run apt-get update -qq
        run env DEBIAN_FRONTEND=noninteractive apt-get install -y -q $missing
    else
        log "all Debian packages present"
    fi
fi
PYVER=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])') || fail
PYNODOT=${PYVER/./}
PYINC=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])') || fail
PYLIB=$("$PY" -c 'import sysconfig, os; print(os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("MULTIARCH") or "", "libpython%s.so" % sysconfig.get_python_version()))') || fail
[ -e "$PYLIB" ] || PYLIB=$(ls /usr/lib/*/libpython$PYVER.so 2>/dev/null | head -1)
MULTI=$(gcc -print-multiarch)
BOOSTPY=/usr/lib/$MULTI/libboost_python$PYNODOT.so
[ -e "$BOOSTPY" ] || { log "missing $BOOSTPY (Boost.Python for Python $PYVER)"; fail; }
"$PY" -c 'import minieigen, numpy, tkinter' >>"$LOG" 2>&1 || { log "$PY lacks minieigen/numpy/tkinter"; fail; }
log "python $PY ($PYVER) inc $PYINC lib $PYLIB; boost python $BOOSTPY"

step copy
if [ ! -f "$WORK/.copied" ]; then
    rm -rf "$WORK/src"
    run cp -a "$SRC/SudoDEM3D" "$WORK/src"
    touch "$WORK/.copied"
else
    log "copy present ($WORK/src)"
fi

step patch
if [ ! -f "$WORK/.patched" ]; then
    C=$WORK/src/CMakeLists.txt
    : >"$WORK/patches.log"
    p() { # file sed-expression description
        local f=$1 e=$2 d=$3
        cp "$f" "$f.orig.$$"
        sed -i -e "$e" "$f" || fail
        if cmp -s "$f" "$f.orig.$$"; then log "patch did not apply: $d ($f)"; rm -f "$f.orig.$$"; fail; fi
        { echo "## $d ($f)"; diff -u "$f.orig.$$" "$f"; } >>"$WORK/patches.log"
        rm -f "$f.orig.$$"; log "patched: $d"
    }
    p "$C" "s/set(Python_ADDITIONAL_VERSIONS 3.8)/set(Python_ADDITIONAL_VERSIONS $PYVER)/;s/find_package( PythonInterp 3.8 REQUIRED )/find_package( PythonInterp $PYVER REQUIRED )/;s/find_package( PythonLibs 3.8 REQUIRED)/find_package( PythonLibs $PYVER REQUIRED)/" "Python 3.8 -> $PYVER"
    p "$C" "s/-lboost_python38/-lboost_python$PYNODOT/" "boost_python38 -> boost_python$PYNODOT"
    p "$C" "s|^set(BOOST_ROOT .*|set(BOOST_ROOT \"/usr\")|;s|^set(BOOST_INCLUDE_DIRS .*|set(BOOST_INCLUDE_DIRS \"\")|;s|^set(BOOST_LIBRARY_DIRS .*|set(BOOST_LIBRARY_DIRS \"/usr/lib/$MULTI\")|" "Boost from Debian (/usr) instead of ../3rdlib/HeaderLib"
    p "$C" "s|^set(EIGEN3_INCLUDE_DIR .*|set(EIGEN3_INCLUDE_DIR \"/usr/include/eigen3\")|" "Eigen from Debian libeigen3-dev"
    p "$C" "s/ -ftrack-macro-expansion=0 -save-temps\")/ -ftrack-macro-expansion=0\")/" "drop -save-temps"
    p "$C" "s|^SET(CMAKE_INSTALL_PREFIX .*|SET(CMAKE_INSTALL_PREFIX \"\${SUDODEM_PREFIX}\")|" "install prefix from SUDODEM_PREFIX"
    p "$WORK/src/py/CMakeLists.txt" "s/^TARGET_LINK_LIBRARIES(_utils sudodem _GLViewer)/TARGET_LINK_LIBRARIES(_utils sudodem)/" "_utils: no _GLViewer (GUI off)"
    p "$WORK/src/py/_utils.cpp" 's|^#include<sudodem/lib/opengl/OpenGLWrapper.hpp>$|#ifdef SUDODEM_OPENGL\n&|;s|^#include<sudodem/gui/qt5/OpenGLManager.hpp>$|&\n#endif|;s|^//#ifdef SUDODEM_OPENGL$|#ifdef SUDODEM_OPENGL|;s|^//#endif /\* SUDODEM_OPENGL \*/|#endif|;s|^\(\s*py::def("SaveSnapshot".*\)$|#ifdef SUDODEM_OPENGL\n\1\n#endif|' "_utils.cpp: OpenGL parts guarded by SUDODEM_OPENGL"
    p "$C" 's|^  ADD_LIBRARY(sudodem SHARED ${SRC_CORE} ${SRC_PKG} ${SRC_LIB})$|  IF (SUDODEM_HOT)\
    # build_sudodem.sh FAST_BUILD: hot sources first (upstream flags), the rest at SUDODEM_COLD_FLAGS, combined\
    SET(_hot "")\
    FOREACH(f ${SUDODEM_HOT})\
      LIST(APPEND _hot "${CMAKE_SOURCE_DIR}/${f}")\
    ENDFOREACH()\
    SET(_hotsrc ${_hot})\
    SET(_cold "")\
    FOREACH(f ${SRC_CORE} ${SRC_PKG} ${SRC_LIB})\
      GET_FILENAME_COMPONENT(a "${f}" ABSOLUTE BASE_DIR "${CMAKE_SOURCE_DIR}")\
      LIST(FIND _hot "${a}" i)\
      IF (i EQUAL -1)\
        LIST(APPEND _cold "${a}")\
      ENDIF ()\
    ENDFOREACH()\
    LIST(REMOVE_DUPLICATES _cold)\
    INCLUDE(CombineSources)\
    IF (SUDODEM_HOT_CHUNK)\
      COMBINE_SOURCES(${CMAKE_BINARY_DIR}/hot "${_hot}" ${SUDODEM_HOT_CHUNK})\
      FILE(GLOB _hotsrc "${CMAKE_BINARY_DIR}/hot.*.cpp")\
    ENDIF ()\
    IF (SUDODEM_COLD_CHUNK)\
      COMBINE_SOURCES(${CMAKE_BINARY_DIR}/cold "${_cold}" ${SUDODEM_COLD_CHUNK})\
      FILE(GLOB _cold "${CMAKE_BINARY_DIR}/cold.*.cpp")\
    ENDIF ()\
    SET_SOURCE_FILES_PROPERTIES(${_cold} PROPERTIES COMPILE_OPTIONS "${SUDODEM_COLD_FLAGS}")\
    ADD_LIBRARY(sudodem SHARED ${_hotsrc} ${_cold})\
  ELSE ()\
    ADD_LIBRARY(sudodem SHARED ${SRC_CORE} ${SRC_PKG} ${SRC_LIB})\
  ENDIF ()|' "FAST_BUILD hook: hot sources first at upstream flags, the others at SUDODEM_COLD_FLAGS (combined)"
    p "$WORK/src/py/CMakeLists.txt" '1s|^|IF (SUDODEM_COLD_FLAGS)\
  SET_SOURCE_FILES_PROPERTIES(_utils.cpp wrapper/sudodemWrapper.cpp wrapper/customConverters.cpp _superquadrics_utils.cpp _fem_utils.cpp _gjkparticle_utils.cpp PROPERTIES COMPILE_OPTIONS "${SUDODEM_COLD_FLAGS}")\
ENDIF ()\
|' "FAST_BUILD hook: Python wrapper modules at SUDODEM_COLD_FLAGS"
    # GUI off: upstream declares and registers the Gl1_* render functors unguarded but defines them under
    # SUDODEM_OPENGL, so libsudodem.so would not load ("undefined symbol: _ZTV9Gl1_Facet"): give them empty bodies
    cat >"$WORK/src/lib/nogl_stubs.cpp" <<'CPPEOF'
// Added by build_sudodem.sh (GUI off). Upstream declares the Gl1_* render functors in headers without the
// SUDODEM_OPENGL guard that protects their definitions, and registers them (REGISTER_SERIALIZABLE), so a build
// without OpenGL leaves their vtables undefined and libsudodem.so fails to load. Empty bodies of their key
// functions give them vtables; nothing calls them without a GUI.
#ifndef SUDODEM_OPENGL
#include <sudodem/pkg/common/Aabb.hpp>
#include <sudodem/pkg/common/Box.hpp>
#include <sudodem/pkg/common/Facet.hpp>
#include <sudodem/pkg/common/Sphere.hpp>
#include <sudodem/pkg/fem/TriElement.hpp>
void Gl1_Aabb::go(const shared_ptr<Bound>&, Scene*) {}
void Gl1_Box::go(const shared_ptr<Shape>&, const shared_ptr<State>&, bool, const GLViewInfo&) {}
void Gl1_Facet::go(const shared_ptr<Shape>&, const shared_ptr<State>&, bool, const GLViewInfo&) {}
void Gl1_Sphere::go(const shared_ptr<Shape>&, const shared_ptr<State>&, bool, const GLViewInfo&) {}
void Gl1_TriElement::go(const shared_ptr<Shape>&, const shared_ptr<State>&, bool, const GLViewInfo&) {}
// their static attributes (upstream defines them inside the guarded blocks too)
bool Gl1_Facet::normals = false;
Real Gl1_Sphere::quality = 1.0;
bool Gl1_Sphere::wire = false;
bool Gl1_Sphere::stripes = false;
bool Gl1_Sphere::localSpecView = true;
int Gl1_Sphere::glutSlices = 12;
int Gl1_Sphere::glutStacks = 6;
bool Gl1_TriElement::wire = true;
bool Gl1_TriElement::normals = false;
#endif
CPPEOF
    { echo "## new file lib/nogl_stubs.cpp (GUI off: vtables and static attributes of the Gl1_* functors)";
      cat "$WORK/src/lib/nogl_stubs.cpp"; } >>"$WORK/patches.log"
    log "patched: lib/nogl_stubs.cpp (Gl1_* functors of a GUI-off build)"
    if [ "${FAST_BUILD:-1}" = 1 ]; then
        p "$WORK/src/py/CMakeLists.txt" '/^ADD_LIBRARY(_fem_utils /,/^INSTALL(TARGETS _fem_utils /{s/^/#FAST_BUILD (not needed) /};/^ADD_LIBRARY(_gjkparticle_utils /,/^INSTALL(TARGETS _gjkparticle_utils /{s/^/#FAST_BUILD (not needed) /}' "FAST_BUILD: Python modules _fem_utils and _gjkparticle_utils not built (nothing imports them)"
    fi
    if [ -n "${EXTRA_PATCH_HOOK:-}" ]; then run bash "$EXTRA_PATCH_HOOK" "$WORK/src"; fi
    touch "$WORK/.patched"
else
    log "patches already applied (see $WORK/patches.log)"
fi
# source-level fixes for newer compilers / libraries found while building (idempotent, logged)
fix() { # file grep-pattern-present-once-fixed sed-expression description
    local f=$WORK/src/$1
    if ! grep -q -e "$2" "$f"; then
        cp "$f" "$f.orig.fix"; sed -i -e "$3" "$f" || fail
        { echo "## $4 ($f)"; diff -u "$f.orig.fix" "$f"; } >>"$WORK/patches.log"; rm -f "$f.orig.fix"
        log "patched: $4"
    fi
}
# (filled in below as the build shows what gcc 12 / Boost 1.74 / Eigen 3.4 / Python 3.11 need)
fix core/main/sudodem.cpp 'build_sudodem.sh: std::istringstream' 's|^#include <iostream>$|&\n#include <sstream>  // build_sudodem.sh: std::istringstream (gcc 12 no longer pulls it in)\n#include <iterator>\n#include <cstring>|' "sudodem.cpp: #include <sstream> for std::istringstream (gcc 12)"

step configure
# per-step code of a PolySuperellipsoid simulation (FAST_BUILD keeps these at the upstream Release flags)
HOT="core/Scene.cpp;core/Body.cpp;core/BodyContainer.cpp;core/Interaction.cpp;core/InteractionContainer.cpp"
HOT="$HOT;core/State.cpp;core/Omega.cpp;core/SimulationFlow.cpp;core/ThreadRunner.cpp;core/ThreadWorker.cpp"
HOT="$HOT;lib/base/Math.cpp;pkg/common/Aabb.cpp;pkg/common/Collider.cpp;pkg/common/Dispatching.cpp"
HOT="$HOT;pkg/common/InsertionSortCollider.cpp;pkg/common/InteractionLoop.cpp;pkg/common/Wall.cpp;pkg/common/common.cpp"
HOT="$HOT;pkg/dem/PolySuperellipsoid.cpp;pkg/dem/PolySuperellipsoid_Ig2.cpp;pkg/dem/NewtonIntegrator.cpp"
if [ "${FAST_BUILD:-1}" = 1 ]; then
    FAST_ARGS=(-DSUDODEM_HOT="$HOT" -DSUDODEM_COLD_FLAGS="-O0;-g0" -DSUDODEM_COLD_CHUNK="${COLD_CHUNK:-8}"
               -DSUDODEM_HOT_CHUNK="${HOT_CHUNK:-7}")
    log "FAST_BUILD=1: hot sources at upstream flags combined by ${HOT_CHUNK:-7}, others -O0 combined by ${COLD_CHUNK:-8}"
else
    FAST_ARGS=(-USUDODEM_HOT -USUDODEM_COLD_FLAGS -USUDODEM_COLD_CHUNK -USUDODEM_HOT_CHUNK)
fi
mkdir -p "$WORK/build"
cd "$WORK/build" || fail
CMAKE_ARGS=("$WORK/src" -DENABLE_GUI=OFF -DSUDODEM_PREFIX="$PREFIX" -DPYTHON_EXECUTABLE="$PY"
    -DPYTHON_INCLUDE_DIR="$PYINC" -DPYTHON_LIBRARY="$PYLIB" -DCMAKE_BUILD_TYPE=Release "${FAST_ARGS[@]}")
# configure again only when something changed (a new cmake run rewrites the combined sources: full rebuild)
if [ -f Makefile ] && [ Makefile -nt "$WORK/src/CMakeLists.txt" ] && [ -f .configure_args ] \
        && [ "$(cat .configure_args)" = "${CMAKE_ARGS[*]}" ]; then
    log "configured already with the same arguments"
else
    run cmake "${CMAKE_ARGS[@]}"
    echo "${CMAKE_ARGS[*]}" > .configure_args
fi

step build
T0=$(date +%s)
run nice -n 10 make -k -j"$JOBS"
log "build took $(( $(date +%s) - T0 )) s"

step install
run make install
[ -x "$PREFIX/bin/sudodem3d" ] || { log "no $PREFIX/bin/sudodem3d after install"; fail; }

step smoke
cat >"$WORK/smoke.py" <<'PYEOF'
import sys
from sudodem._superquadrics_utils import *
O.materials.append(FrictMat(young=1e7, poisson=0.3, frictionAngle=0.3, density=2650, label='m'))
for i in range(2):
    b = NewPolySuperellipsoid([1.0, 1.0], [1e-3, 1e-3, 0.8e-3, 0.8e-3, 0.6e-3, 0.6e-3], O.materials[0], True, True)
    b.state.pos = Vector3(0, 0, 2.1e-3 * i)
    O.bodies.append(b)
print('SMOKE bodies', len(O.bodies))
sys.stdout.flush()
sys.exit(0)
PYEOF
cd "$WORK" || fail
log "+ sudodem3d -n smoke.py"
# sudodem3d locates its libraries from its own path only when started by name through PATH
env OMP_NUM_THREADS=1 PATH="$PREFIX/bin:$PATH" sudodem3d -n "$WORK/smoke.py" </dev/null >>"$LOG" 2>&1 || fail
grep -q "SMOKE bodies 2" "$LOG" || { log "smoke script did not report its bodies"; fail; }
log "OK: $PREFIX/bin/sudodem3d"
