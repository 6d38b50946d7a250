#!/usr/bin/env bash
# Build the wheel the way `pip wheel .` does, install it in a fresh venv outside the source tree and run it there.
#
#   bash scripts/check_wheel.sh            # build from the work tree (tracked + untracked, not ignored files)
#   WHEEL=dist/x.whl bash scripts/check_wheel.sh   # check a wheel built elsewhere
#   KEEP=1 bash scripts/check_wheel.sh     # keep the temporary folder (printed) for a look
#
# Steps, each printed: copy the sources to a temporary folder (the work tree is never written to), `pip wheel
# --no-build-isolation --no-deps` with the project venv's setuptools/Cython/NumPy; the wheel must hold every Python
# module and every compiled extension of morpho and dem, and no generated C or Cython source; a fresh venv
# (`python -m venv`, pip from ensurepip, offline) gets the wheel (`--no-deps --no-index`) and the third-party
# dependencies of the project venv through a .pth over a folder of links to its site-packages, with the project
# itself (editable finder, metadata, morpho, dem) left out, so the source tree cannot be imported; then, from a
# folder outside the tree: `morpho --help`, `dem --help`, `python -m morpho/dem --version` and the console scripts'
# `--version` equal to the installed metadata and to morpho/_version.py, `dem run` of a two-sphere TOML scene and
# `dem demo pack` of 8 grains. Exits non-zero at the first failure.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="${PYTHON:-$ROOT/.venv/bin/python}"
T0=$(date +%s)
TMP="$(mktemp -d "${TMPDIR:-/tmp}/check_wheel.XXXXXX")"
if [ "${KEEP:-0}" = 1 ]; then
    echo "==> temporary folder kept: $TMP"
else
    trap 'rm -rf "$TMP"' EXIT
fi
fail() { echo "check_wheel: FAILED: $*" >&2; exit 1; }
step() { echo "==> [$(( $(date +%s) - T0 )) s] $*"; }

[ -x "$PY" ] || fail "no python at $PY (run bash scripts/setup.sh, or set PYTHON)"
case "$TMP" in "$ROOT"/*) fail "the temporary folder $TMP is inside the source tree";; esac

# ------------------------------------------------------------------------------------------------ build
if [ -n "${WHEEL:-}" ]; then
    [ -f "$WHEEL" ] || fail "WHEEL=$WHEEL is not a file"
    WHL="$(cd "$(dirname "$WHEEL")" && pwd)/$(basename "$WHEEL")"
    step "checking the given wheel $WHL"
else
    step "copying the sources of $ROOT to $TMP/src"
    mkdir -p "$TMP/src" "$TMP/dist"
    if git -C "$ROOT" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
        (cd "$ROOT" && git ls-files -z --cached --others --exclude-standard \
            | tar --null --ignore-failed-read -T - -cf - 2>/dev/null) | tar -x -C "$TMP/src"
    else
        (cd "$ROOT" && tar --exclude=./.venv --exclude=./build --exclude='*.so' --exclude='*.c' -cf - .) \
            | tar -x -C "$TMP/src"
    fi
    step "sdist (setuptools build_meta): the Cython sources and headers the build needs, no generated C"
    (cd "$TMP/src" && "$PY" -c "from setuptools import build_meta as b; print(b.build_sdist('$TMP/sdist'))" \
        > "$TMP/sdist.log" 2>&1) || { tail -30 "$TMP/sdist.log" >&2; fail "building the sdist failed"; }
    "$PY" - "$TMP/src" "$TMP"/sdist/*.tar.gz <<'PY' || fail "the sdist's contents are wrong (above)"
import glob, os, sys, tarfile
src, sdist = sys.argv[1], sys.argv[2]
names = {n.split("/", 1)[1] for n in tarfile.open(sdist).getnames() if "/" in n}
need = {"pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE"}
need |= {os.path.relpath(p, src) for pkg in ("dem", "morpho")
         for ext in ("py", "pyx", "pxd", "pxi", "h") for p in glob.glob(os.path.join(src, pkg, "*." + ext))}
bad = sorted(n for n in names if n.endswith((".c", ".so", ".pyd", ".pyc")))
missing = sorted(need - names)
print(f"    {os.path.basename(sdist)}: {len(names)} files, {os.path.getsize(sdist) / 1e6:.2f} MB")
if bad:
    print(f"    generated or built files in the sdist: {bad}")
if missing:
    print(f"    missing from the sdist: {missing}")
sys.exit(1 if bad or missing else 0)
PY
    step "pip wheel --no-build-isolation --no-deps (compiles every extension)"
    B0=$(date +%s)
    "$PY" -m pip wheel "$TMP/src" --no-build-isolation --no-deps -q -w "$TMP/dist" > "$TMP/build.log" 2>&1 \
        || { tail -30 "$TMP/build.log" >&2; fail "pip wheel failed (log above)"; }
    echo "    built in $(( $(date +%s) - B0 )) s"
    WHL="$(ls "$TMP"/dist/pse_toolkit-*.whl 2>/dev/null | head -1)"
    [ -n "$WHL" ] || fail "pip wheel wrote no pse_toolkit wheel"
fi

# ------------------------------------------------------------------------------------------------ contents
step "wheel contents: $(basename "$WHL")"
SRC="${TMP}/src"
[ -d "$SRC" ] || SRC="$ROOT"
"$PY" - "$WHL" "$SRC" <<'PY' || fail "the wheel's contents are wrong (above)"
import glob, os, sys, zipfile
whl, src = sys.argv[1], sys.argv[2]
names = zipfile.ZipFile(whl).namelist()
size = os.path.getsize(whl)
print(f"    {len(names)} files, {size / 1e6:.2f} MB")
bad = [n for n in names if n.endswith((".c", ".pyx", ".pxd", ".pxi", ".h", ".cpp"))]
missing = []
for pkg in ("morpho", "dem"):
    for py in sorted(glob.glob(os.path.join(src, pkg, "*.py"))):
        rel = f"{pkg}/{os.path.basename(py)}"
        if rel not in names:
            missing.append(rel)
    for pyx in sorted(glob.glob(os.path.join(src, pkg, "*.pyx"))):
        stem = os.path.splitext(os.path.basename(pyx))[0]
        if not any(n.startswith(f"{pkg}/{stem}.") and n.endswith((".so", ".pyd")) for n in names):
            missing.append(f"{pkg}/{stem}.*.so")
exts = [n for n in names if n.endswith((".so", ".pyd"))]
print(f"    {len(exts)} compiled extensions: {', '.join(sorted(os.path.basename(e).split('.')[0] for e in exts))}")
if bad:
    print(f"    generated C / Cython sources in the wheel: {bad}")
if missing:
    print(f"    missing from the wheel: {missing}")
sys.exit(1 if bad or missing else 0)
PY

# ------------------------------------------------------------------------------------------------ fresh venv
VENV="$TMP/venv"
step "fresh venv $VENV (ensurepip, offline) and pip install --no-deps --no-index of the wheel"
"$PY" -m venv "$VENV" || fail "python -m venv failed"
"$VENV/bin/python" -m pip install -q --no-deps --no-index --disable-pip-version-check "$WHL" \
    || fail "pip install of the wheel failed"
# third-party dependencies: links to the project venv's site-packages, without the project itself
DEPS="$TMP/deps"
mkdir -p "$DEPS"
PURELIB="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
for entry in "$PURELIB"/* "$PURELIB"/.[!.]*; do
    [ -e "$entry" ] || continue
    name="$(basename "$entry")"
    case "$name" in
        morpho|dem|pse_toolkit*|__editable__*|__pycache__|pip|pip-*|_distutils_hack|distutils-precedence.pth) ;;
        *) ln -s "$entry" "$DEPS/$name" ;;
    esac
done
VPURE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
# appended after the venv's own site-packages (the wheel first); site.addsitedir runs the deps' own .pth files
echo "import site; site.addsitedir('$DEPS')" > "$VPURE/zz_check_wheel_deps.pth"

RUN="$TMP/run"
mkdir -p "$RUN"
cd "$RUN"
export PYTHONPATH="" PYTHONNOUSERSITE=1 MPLBACKEND=Agg
unset PYTHONHOME || true
step "the installed packages come from the venv, not from $ROOT"
"$VENV/bin/python" - "$ROOT" "$VENV" <<'PY' || fail "the wheel's packages are not the ones imported"
import importlib.metadata as md, os, sys
root, venv = (os.path.realpath(p) for p in sys.argv[1:3])
import importlib
import dem, morpho, dem._engine, morpho._fit_cy
# every package of the source tree is in the wheel (a subpackage left out of the package list is caught here)
subs = sorted(os.path.relpath(d, root).replace(os.sep, ".") for top in ("morpho", "dem")
              for d, _, files in os.walk(os.path.join(root, top)) if "__init__.py" in files)
mods = [importlib.import_module(name) for name in subs]
for m in (morpho, dem, dem._engine, morpho._fit_cy, *mods):
    f = os.path.realpath(m.__file__)
    print(f"    {m.__name__}: {f}")
    if not f.startswith(venv + os.sep) or f.startswith(root + os.sep):
        sys.exit(f"{m.__name__} imported from {f}, not from the venv")
dist = md.distribution("pse-toolkit")
loc = os.path.realpath(str(dist.locate_file("")))
if not loc.startswith(venv + os.sep):
    sys.exit(f"the pse-toolkit metadata found is at {loc}, not in the venv")
if any(os.path.realpath(p) == root for p in sys.path if p):
    sys.exit(f"the source tree {root} is on sys.path")
PY
for s in morpho dem; do
    head -1 "$VENV/bin/$s" | grep -q "^#!$VENV/bin/python" || fail "$VENV/bin/$s does not run the venv's python"
done

step "morpho --help, dem --help (console scripts and python -m)"
"$VENV/bin/morpho" --help > help_morpho.txt || fail "morpho --help"
"$VENV/bin/dem" --help > help_dem.txt || fail "dem --help"
grep -q "usage: morpho" help_morpho.txt || fail "morpho --help printed no usage"
grep -q "usage: dem" help_dem.txt || fail "dem --help printed no usage"
for s in morpho dem; do
    "$VENV/bin/python" -m $s --help | cmp -s - "help_$s.txt" || fail "python -m $s --help differs from $s --help"
done

step "--version equals the package metadata and morpho/_version.py"
META="$("$VENV/bin/python" -c 'import importlib.metadata as m; print(m.version("pse-toolkit"))')"
SRCV="$(sed -n 's/^__version__ = "\(.*\)"$/\1/p' "$SRC/morpho/_version.py")"
echo "    metadata $META, source $SRCV"
[ "$META" = "$SRCV" ] || fail "the wheel's metadata version $META is not the source's $SRCV"
for s in morpho dem; do
    for cmd in "$VENV/bin/$s" "$VENV/bin/python -m $s"; do
        got="$($cmd --version)"
        [ "$got" = "$s $META" ] || fail "'$cmd --version' printed '$got', expected '$s $META'"
    done
done

step "dem run: two spheres falling on a floor"
cat > two_spheres.toml <<'TOML'
[simulation]
dt = 1e-5
steps = 2000
contact_model = "linear"
damping = 0.1

[materials.grain]
density = 2650.0
kn = 1e4
kt = 7e3
friction = 0.3

[materials.wall]
rigid = true
friction = 0.3

[[walls]]
type = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "wall"

[[grids]]
shapes = "sphere"
radius = 0.005
counts = [2, 1, 1]
lo = [-0.012, -0.006, 0.0055]
hi = [0.012, 0.006, 0.0175]
material = "grain"
random_orientation = false
TOML
"$VENV/bin/dem" run two_spheres.toml --out run_out -q > run_summary.json || fail "dem run of the two-sphere scene"
"$VENV/bin/python" - <<'PY' || fail "dem run: wrong summary"
import json
s = json.load(open("run_summary.json"))
assert s["particles"] == 2 and s["steps"] == 2000, s
assert json.load(open("run_out/summary.json"))["steps"] == 2000
print(f"    2 particles, {s['steps']} steps, kinetic energy at the end {s['kinetic']:.3g} J")
PY

step "dem demo pack: 8 grains"
ROW="[1e-3, 8e-4, 9e-4, 1e-3, 7e-4, 9e-4, 0.8, 1.2]"     # rx+ rx- ry+ ry- rz+ rz- (m), eps1, eps2
"$VENV/bin/python" -c "import numpy as np; np.save('rows.npy', np.tile($ROW, (8, 1)))"
"$VENV/bin/dem" demo pack --library rows.npy --out pack_out --n-grains 8 --steps 400 -q > pack_summary.json \
    || fail "dem demo pack"
"$VENV/bin/python" - <<'PY' || fail "dem demo pack: wrong outputs"
import json, os
s = json.load(open("pack_out/summary.json"))
assert s["n_grains"] == 8 and s["n_steps"] == 400, s
for f in ("energies.csv", "energies.png", "vtp/grains.pvd"):
    assert os.path.getsize(os.path.join("pack_out", f)) > 0, f
print(f"    8 grains, 400 steps, files: {sorted(os.listdir('pack_out'))}")
PY

step "wheel check passed: $(basename "$WHL") ($(du -k "$WHL" | cut -f1) kB) in $(( $(date +%s) - T0 )) s"
