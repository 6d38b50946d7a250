"""The same poly-superellipsoid specimen in ``dem`` (this repository) and in SudoDEM (the paper's own code).

Usage (SudoDEM built with ``scripts/peers/build_sudodem.sh SRC``)::

    .venv/bin/python scripts/peers/sudodem_side_by_side.py --sudodem SRC/build-headless/install/bin/sudodem3d

What it does, one code after the other in the same run, one thread each:

1. **Specimen.** ``n`` grains of the paper's section 6.1 shapes (:func:`dem.demo.paper_shapes`: ``lx`` 0.1 m,
   ``ly, lz`` 0.02-0.1 m, eccentricities 0.2-0.8, both eps 0.4-1.6) dropped from a grid into a six-wall box and
   settled under gravity in ``dem``; the settled poses are saved as a posed :class:`morpho.library.GrainLibrary`.
2. **Export.** ``morpho export --format sudodem`` writes the SudoDEM script of that library. Its ``GRAINS`` and
   ``SETTINGS`` (``kn`` 1e5 N/m, ``ks`` 7e4 N/m, friction 0.3, local damping 0.3, density, ``dt``: the paper's
   section 6.1 / ``example4.py`` values) are what BOTH codes run: SudoDEM reads them from the exported file.
3. **Load check.** The exported script runs unmodified in SudoDEM (``--check-steps`` steps); SudoDEM's body count,
   masses (from its own volume formula) and final positions are compared with ours.
4. **Benchmark.** From the same settled poses (zero velocities, fresh contacts) in each code:
   ``rest``: the packing under gravity; ``shear``: the two x walls driven inwards at constant speed (a wall-driven
   biaxial compression: the bed is squeezed sideways and rises, every grain moves). Same law (linear spring,
   Coulomb friction, no viscous dashpot, Cundall local damping), same walls (``kn`` of the grains, frictionless),
   same ``dt`` and number of steps; ``warmup`` untimed steps first, then ``steps`` timed ones.
   Reported: particle-steps/s, contacts per grain (grain-grain contacts with a positive force, 2 C / N), wall
   contacts, mean height and x-wall force at the end (a physics cross-check, not an identity: the two codes solve
   the same problem with different contact geometry).

SudoDEM specifics honoured here: its first six bodies must be the walls (``Ip2_PolySuperellipsoidMat...`` gives a
contact with ``id1 <= 5`` the wall material's ``Kn`` directly, grain pairs the harmonic mean ``2 k1 k2 / (k1 + k2)``,
as ``dem`` does); ``InsertionSortCollider.verletDist`` enlarges every bound, so it is set to half our Verlet skin;
``NewtonIntegrator(isSuperquadrics=2)`` for poly-superellipsoids; one OpenMP thread (sudodem3d sets
OMP_NUM_THREADS=1 without ``-j``; its ``-jN`` parsing is broken: an unterminated string, rejected by libgomp).
Not part of CI (needs a SudoDEM build); writes ``benchmarks/sudodem.md`` and ``benchmarks/sudodem.json``.
"""
import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import dem                                   # noqa: E402
from dem.demo import paper_shapes            # noqa: E402
from morpho.library import GrainLibrary      # noqa: E402

KN, KS, FRICTION, DAMPING, DENSITY = 1e5, 7e4, 0.3, 0.3, 2650.0
G = 9.81
RESULT_TAG = "SBS_RESULT "

# ---------------------------------------------------------------------------------------------- SudoDEM driver
# Runs inside sudodem3d (Python 3 embedded, its names imported by `from sudodem._superquadrics_utils import *`).
# Reads the grains and the law from the file written by `morpho export --format sudodem`, and the phase from the
# JSON named by SBS_CONFIG.
SUDODEM_DRIVER = r'''
import json, math, os, re, sys, time
from sudodem._superquadrics_utils import *

cfg = json.load(open(os.environ["SBS_CONFIG"]))
text = open(cfg["export"]).read()
GRAINS = json.loads(re.search(r'GRAINS = json\.loads\(r"""(.*?)"""\)', text, re.S).group(1))
SETTINGS = json.loads(re.search(r'SETTINGS = json\.loads\(r"""(.*?)"""\)', text, re.S).group(1))
lo, hi = cfg["box"]
p_mat = PolySuperellipsoidMat(label="grains", Kn=SETTINGS["kn"], Ks=SETTINGS["ks"],
                              frictionAngle=math.atan(SETTINGS["friction"]), density=SETTINGS["density"],
                              betan=0, betas=0)
w_mat = PolySuperellipsoidMat(label="walls", Kn=SETTINGS["kn"], Ks=SETTINGS["ks"], frictionAngle=0.0,
                              betan=0, betas=0)
O.materials.append(p_mat)
O.materials.append(w_mat)
# the first six bodies are the walls (SudoDEM's Ip2 and CompressionEngine rely on it)
O.bodies.append(utils.wall(lo[0], axis=0, sense=1, material=w_mat))
O.bodies.append(utils.wall(hi[0], axis=0, sense=-1, material=w_mat))
O.bodies.append(utils.wall(lo[1], axis=1, sense=1, material=w_mat))
O.bodies.append(utils.wall(hi[1], axis=1, sense=-1, material=w_mat))
O.bodies.append(utils.wall(lo[2], axis=2, sense=1, material=w_mat))
O.bodies.append(utils.wall(hi[2], axis=2, sense=-1, material=w_mat))
for g in GRAINS:
    # NewPolySuperellipsoid_rot sets the shape's rotation matrices too (the contact geometry reads those; setting
    # state.ori alone leaves them at identity until NewtonIntegrator's first update, see the load check)
    b = NewPolySuperellipsoid_rot([g["eps1"], g["eps2"]], g["radii"], p_mat, *g["quaternion"], False)
    b.state.pos = g["mass_centre"]
    O.bodies.append(b)
newton = NewtonIntegrator(damping=SETTINGS["damping"], gravity=(0.0, 0.0, -cfg["g"]), label="newton",
                          isSuperquadrics=2)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_PolySuperellipsoid_Aabb(), Bo1_Wall_Aabb()], verletDist=cfg["verlet_dist"]),
    InteractionLoop([Ig2_Wall_PolySuperellipsoid_PolySuperellipsoidGeom(),
                     Ig2_PolySuperellipsoid_PolySuperellipsoid_PolySuperellipsoidGeom()],
                    [Ip2_PolySuperellipsoidMat_PolySuperellipsoidMat_PolySuperellipsoidPhys()],
                    [PolySuperellipsoidLaw()]),
    newton,
]
O.dt = SETTINGS["dt"]
v = cfg["wall_speed"]
O.bodies[0].state.vel = Vector3(v, 0, 0)
O.bodies[1].state.vel = Vector3(-v, 0, 0)
n = len(GRAINS)
O.run(cfg["warmup"], True)
t0 = time.perf_counter()
c0 = time.process_time()
O.run(cfg["steps"], True)
wall_s = time.perf_counter() - t0
cpu_s = time.process_time() - c0
pair = wall = 0
for I in O.interactions:
    if not I.isReal or I.phys.normalForce.norm() <= 0:
        continue
    if min(I.id1, I.id2) > 5:
        pair += 1
    else:
        wall += 1
zs = [b.state.pos[2] for b in O.bodies if b.id > 5]
fx = [O.forces.f(0)[0], O.forces.f(1)[0]]
res = {"seconds": wall_s, "particle_steps_per_s": n * cfg["steps"] / wall_s, "cpu_seconds": cpu_s,
       "particle_steps_per_cpu_s": n * cfg["steps"] / cpu_s, "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
       "contacts_per_grain": 2.0 * pair / n,
       "wall_contacts_per_grain": wall / n, "mean_height": sum(zs) / n, "x_wall_force": fx, "iterations": O.iter,
       "n_bodies": len(O.bodies), "x_walls": [O.bodies[0].state.pos[0], O.bodies[1].state.pos[0]]}
print("SBS_RESULT " + json.dumps(res))
sys.stdout.flush()
sys.exit(0)
'''

# Runs the exported script (its text up to its final O.run line, then that O.run), looking at the built scene
# before the run; then a control run of the same grains built with NewPolySuperellipsoid_rot.
SUDODEM_CHECK = r'''
import json, math, os, sys
text = open(os.environ["SBS_EXPORT"]).read()
head, tail = text.rsplit("O.run(", 1)
assert tail.strip() == 'SETTINGS["steps"], True)', tail
exec(head)


def grains_of():
    return [b for b in O.bodies if isinstance(b.shape, PolySuperellipsoid)]


def angle(qa, qb):
    return abs((qa.conjugate() * qb).toAxisAngle()[1])


def stats():
    gs = grains_of()
    sp = [b.state.vel.norm() for b in gs]
    return {"max_speed": max(sp), "mean_speed": sum(sp) / len(sp),
            "max_displacement": max((b.state.pos - Vector3(*g["mass_centre"])).norm() for b, g in zip(gs, GRAINS))}


gs = grains_of()
res = {"n_bodies": len(O.bodies), "n_grains": len(gs), "masses": [b.state.mass for b in gs],
       "state_ori_err_max": max(angle(b.state.ori, Quaternion(*g["quaternion"])) for b, g in zip(gs, GRAINS)),
       "shape_ori_vs_state_ori_max": max(angle(b.shape.getOri(), b.state.ori) for b in gs)}
O.run(SETTINGS["steps"], True)
res["iterations"] = O.iter
res["positions"] = [list(b.state.pos) for b in grains_of()]
res["export_run"] = stats()
# control: the same scene with the orientation given at construction
O.reset()
O.materials.append(p_mat)
O.materials.append(w_mat)
O.bodies.append(utils.wall(SETTINGS["floor_z"], axis=2, sense=1, material=w_mat))
for g in GRAINS:
    b = NewPolySuperellipsoid_rot([g["eps1"], g["eps2"]], g["radii"], p_mat, *g["quaternion"], False)
    b.state.pos = g["mass_centre"]
    O.bodies.append(b)
res["control_shape_ori_vs_state_ori_max"] = max(angle(b.shape.getOri(), b.state.ori) for b in grains_of())
newton = NewtonIntegrator(damping=SETTINGS["damping"], gravity=(0.0, 0.0, -9.81), label="newton", isSuperquadrics=2)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_PolySuperellipsoid_Aabb(), Bo1_Wall_Aabb()]),
    InteractionLoop([Ig2_Wall_PolySuperellipsoid_PolySuperellipsoidGeom(),
                     Ig2_PolySuperellipsoid_PolySuperellipsoid_PolySuperellipsoidGeom()],
                    [Ip2_PolySuperellipsoidMat_PolySuperellipsoidMat_PolySuperellipsoidPhys()],
                    [PolySuperellipsoidLaw()]),
    newton,
]
O.dt = SETTINGS["dt"]
O.run(SETTINGS["steps"], True)
res["control_run"] = stats()
print("SBS_RESULT " + json.dumps(res))
sys.stdout.flush()
sys.exit(0)
'''


def build_state(log_path):
    """What a (failed or unfinished) ``build_sudodem.sh`` log says: last step, last progress line, errors."""
    try:
        text = Path(log_path).read_text(errors="replace")
    except OSError as exc:
        return {"log": str(log_path), "readable": False, "reason": str(exc)}
    lines = text.splitlines()
    steps = [ln for ln in lines if "== step:" in ln]
    progress = [ln for ln in lines if re.match(r"^\[\s*\d+%\]", ln)]
    failed = [ln for ln in lines if "FAILED at step" in ln]
    errors = [ln for ln in lines if " error: " in ln or ln.startswith("CMake Error")]
    return {"log": str(log_path), "readable": True, "last_step": steps[-1] if steps else None,
            "last_progress": progress[-1] if progress else None, "failed": failed[-1] if failed else None,
            "errors": errors[:12], "n_errors": len(errors)}


def machine():
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "load_average_at_start": list(os.getloadavg())}


# ----------------------------------------------------------------------------------------------------- specimen
def materials():
    grain = dem.Material(density=DENSITY, kn=KN, kt=KS, friction=FRICTION, restitution=1.0, name="grains")
    wall = dem.Material(density=DENSITY, kn=KN, kt=KS, friction=0.0, restitution=1.0, name="walls")
    return grain, wall


def pack(n, seed, max_steps, log, layers=25, vcap=2.0, rest_speed=0.01):
    """Settle ``n`` paper shapes in a six-wall box under gravity in ``dem``; returns the specimen dict.

    Every 250 steps speeds above ``vcap`` (m/s) are scaled down to it (impact overlaps stay small with the soft
    1e5 N/m springs); stops at rest (largest speed below ``rest_speed``) or after ``max_steps``."""
    shapes = paper_shapes(n, seed=seed)
    lib0 = GrainLibrary(shapes, density=DENSITY)
    mp = lib0.mass_properties()
    dt = 0.07 * math.sqrt(float(mp["mass"].min()) / KN)      # what the export writes (export_sudodem default)
    sim0 = dem.Simulation(dt=dt, gravity=(0, 0, 0))
    sim0.add_particles(shapes, np.zeros((n, 3)))
    rad = sim0.bounding_radii
    cell = 2.0 * float(rad.max()) * 1.02
    nxy = max(3, int(round((n / float(layers)) ** 0.5)))      # about `layers` drop layers
    nz = int(math.ceil(n / nxy ** 2))
    rng = np.random.default_rng(seed)
    ij = np.array([(i, j, k) for k in range(nz) for j in range(nxy) for i in range(nxy)][:n], float)
    x = (ij + 0.5) * cell
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    lo = np.zeros(3)
    hi = np.array([nxy * cell, nxy * cell, (nz + 1) * cell])
    grain, wall = materials()
    sim = dem.Simulation(dt=dt, gravity=(0, 0, -G), contact_model="linear", damping=DAMPING, threads=1)
    sim.add_particles(shapes, x, quaternions=q, material=grain)
    sim.add_box(lo, hi, material=wall)
    t0 = time.perf_counter()
    done = 0
    chunk = 250
    while done < max_steps:
        sim.run(chunk, progress=False)
        done += chunk
        v = sim.velocities
        speed = np.linalg.norm(v, axis=1)
        vmax = float(speed.max())
        if vmax > vcap:     # the drop is tall (a loose grid of elongated grains): cap the impact speed
            sim.set_velocities(v * np.minimum(1.0, vcap / np.maximum(speed, 1e-300))[:, None])
        if done % 2000 == 0:
            log(f"pack: {done} steps, max speed {vmax:.3g} m/s")
        if done >= 10000 and vmax < rest_speed:
            break
    top = float((sim.positions[:, 2] + sim.bounding_radii).max())
    return {"shapes": shapes, "positions": sim.positions, "quaternions": sim.quaternions, "dt": dt,
            "box": [lo.tolist(), [float(hi[0]), float(hi[1]), top + 2.0 * float(rad.max())]],
            "pack_steps": done, "pack_seconds": time.perf_counter() - t0, "max_speed_end": vmax,
            "skin": 0.3 * float(np.median(rad)), "masses": mp["mass"].tolist()}


def export(spec, workdir, check_steps):
    lib = GrainLibrary(spec["shapes"], density=DENSITY, positions=spec["positions"], quaternions=spec["quaternions"])
    src = workdir / "specimen.json"
    lib.save(src)
    out = workdir / "sudodem_export.py"
    cmd = [sys.executable, "-m", "morpho", "export", str(src), "--format", "sudodem", "-o", str(out),
           "--steps", str(check_steps), "--force"]
    subprocess.run(cmd, check=True, cwd=ROOT)
    text = out.read_text()
    grains = json.loads(re.search(r'GRAINS = json\.loads\(r"""(.*?)"""\)', text, re.S).group(1))
    settings = json.loads(re.search(r'SETTINGS = json\.loads\(r"""(.*?)"""\)', text, re.S).group(1))
    return out, grains, settings, " ".join(cmd[1:])


# --------------------------------------------------------------------------------------------------------- dem
def run_dem(grains, settings, spec, phase_cfg):
    grain = dem.Material(density=settings["density"], kn=settings["kn"], kt=settings["ks"],
                         friction=settings["friction"], restitution=1.0, name="grains")
    wall = dem.Material(density=settings["density"], kn=settings["kn"], kt=settings["ks"], friction=0.0,
                        restitution=1.0, name="walls")
    sim = dem.Simulation(dt=settings["dt"], gravity=(0, 0, -G), contact_model="linear", damping=settings["damping"],
                         threads=1, skin=spec["skin"])
    rows = np.array([g["radii"] + [g["eps1"], g["eps2"]] for g in grains])
    sim.add_particles(rows, np.array([g["mass_centre"] for g in grains]),
                      quaternions=np.array([g["quaternion"] for g in grains]), material=grain)
    lo, hi = spec["box"]
    v = phase_cfg["wall_speed"]
    sim.add_wall((lo[0], 0, 0), (1, 0, 0), material=wall, velocity=(v, 0, 0))
    sim.add_wall((hi[0], 0, 0), (-1, 0, 0), material=wall, velocity=(-v, 0, 0))
    sim.add_wall((0, lo[1], 0), (0, 1, 0), material=wall)
    sim.add_wall((0, hi[1], 0), (0, -1, 0), material=wall)
    sim.add_wall((0, 0, lo[2]), (0, 0, 1), material=wall)
    sim.add_wall((0, 0, hi[2]), (0, 0, -1), material=wall)
    n = len(grains)
    sim.run(phase_cfg["warmup"], progress=False)
    sim.reset_timings()
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.run(phase_cfg["steps"], progress=False)
    wall_s = time.perf_counter() - t0
    cpu_s = time.process_time() - c0
    tm = sim.timings()
    c = sim.contacts()
    pos = c["normal_force"] > 0
    pair = (c["kind"] == 0) & pos
    wl = (c["kind"] == 1) & pos
    wf = sim.wall_forces
    return {"seconds": wall_s, "particle_steps_per_s": n * phase_cfg["steps"] / wall_s, "cpu_seconds": cpu_s,
            "particle_steps_per_cpu_s": n * phase_cfg["steps"] / cpu_s,
            "contacts_per_grain": 2.0 * int(np.count_nonzero(pair)) / n,
            "wall_contacts_per_grain": int(np.count_nonzero(wl)) / n,
            "mean_height": float(sim.positions[:, 2].mean()), "x_wall_force": [float(wf[0, 0]), float(wf[1, 0])],
            "split_s": {"broad": tm["t_broad"], "contact": tm["t_contact"], "integration": tm["t_integrate"]},
            "list_builds": int(tm["nbuild"]), "x_walls": [float(p[0]) for p in sim.wall_points[:2]]}


# ------------------------------------------------------------------------------------------------------ SudoDEM
def run_sudodem_script(exe, script_text, env_extra, workdir, name, timeout):
    script = workdir / f"{name}.py"
    script.write_text(script_text)
    # sudodem3d finds its libraries from its own location only when started by name through PATH
    env = dict(os.environ, OMP_NUM_THREADS="1", PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}",
               **env_extra)
    t0 = time.perf_counter()
    # no -j1: sudodem3d copies the digits of -jN into an unterminated buffer for OMP_NUM_THREADS (libgomp rejects
    # the value and uses every core); without -j it sets OMP_NUM_THREADS=1 itself
    proc = subprocess.run([exe.name, "-n", str(script)], cwd=workdir, env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=timeout)
    (workdir / f"{name}.log").write_text(proc.stdout + "\n--- stderr ---\n" + proc.stderr)
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_TAG):
            out = json.loads(line[len(RESULT_TAG):])
            out["process_seconds"] = time.perf_counter() - t0
            return out
    tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
    raise RuntimeError(f"SudoDEM run '{name}' gave no result (exit {proc.returncode}); last lines:\n{tail}")


def run_sudodem(exe, export_path, spec, phase_cfg, workdir, name, timeout):
    cfg = dict(phase_cfg, export=str(export_path), box=spec["box"], g=G, verlet_dist=0.5 * spec["skin"])
    cfg_path = workdir / f"{name}.json"
    cfg_path.write_text(json.dumps(cfg))
    return run_sudodem_script(exe, SUDODEM_DRIVER, {"SBS_CONFIG": str(cfg_path)}, workdir, name, timeout)


def sudodem_version(exe):
    try:
        env = dict(os.environ, PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}")
        p = subprocess.run([exe.name, "-v"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
                           env=env)
        return " ".join((p.stdout + p.stderr).split())[:200]
    except (OSError, subprocess.SubprocessError) as exc:
        return f"unknown ({exc})"


def load_check(exe, export_path, grains, spec, workdir, timeout):
    res = run_sudodem_script(exe, SUDODEM_CHECK, {"SBS_EXPORT": str(export_path)}, workdir, "load_check", timeout)
    ours = np.array(spec["masses"])
    theirs = np.array(res["masses"])
    out = {k: res[k] for k in ("n_bodies", "n_grains", "iterations", "state_ori_err_max",
                               "shape_ori_vs_state_ori_max", "control_shape_ori_vs_state_ori_max", "export_run",
                               "control_run")}
    out["expected_grains"] = len(grains)
    if len(theirs) == len(ours):
        rel = np.abs(theirs / ours - 1.0)
        out["mass_rel_err_max"] = float(rel.max())
        out["mass_rel_err_mean"] = float(rel.mean())
        p = np.array(res["positions"])
        out["positions_finite"] = bool(np.isfinite(p).all())
        out["max_displacement_over_run"] = float(np.linalg.norm(p - np.array([g["mass_centre"] for g in grains]),
                                                                axis=1).max())
    out["ok"] = bool(res["n_grains"] == len(grains) and res["iterations"] > 0 and out.get("positions_finite", False)
                     and out.get("mass_rel_err_max", 1.0) < 1e-3)
    return out


# ------------------------------------------------------------------------------------------------------ report
def markdown(r):
    m = r["machine"]
    lines = ["# SudoDEM side by side (same specimen, same law, same steps, one thread each)", "",
             f"Generated by `scripts/peers/sudodem_side_by_side.py` on {r['date']} UTC. Machine: {m['cpu']}, "
             f"{m['cores']} cores (shared; load average at start {m['load_average_at_start'][0]:.2f}), "
             f"Python {m['python']}. SudoDEM: {r.get('sudodem_version', 'not run')}; built by "
             "`scripts/peers/build_sudodem.sh` (Debian 12 gcc 12, Boost 1.74, Python 3.11, Eigen 3.4, GUI off; "
             "FAST_BUILD: the per-step sources, i.e. core, collider, dispatchers, interaction loop, walls, "
             "PolySuperellipsoid*.cpp and NewtonIntegrator.cpp, at upstream's Release flags `-O3`, everything else "
             "`-O0`). `dem`: this repository, 1 thread.", "",
             f"Specimen: {r['n_grains']} grains of the paper's section 6.1 shapes (`dem.demo.paper_shapes`, seed "
             f"{r['seed']}), settled under gravity in `dem` ({r['pack']['pack_steps']} steps; largest grain speed "
             f"at the end {r['pack']['max_speed_end']:.2g} m/s"
             f"{'' if r['pack']['max_speed_end'] < 0.01 else ': NOT at rest, the --pack-steps cap ended the settling'}"
             f"), exported with "
             f"`{r['export_command']}`. Law from the export's SETTINGS: kn {r['settings']['kn']:g} N/m, "
             f"ks {r['settings']['ks']:g} N/m, friction {r['settings']['friction']:g}, local damping "
             f"{r['settings']['damping']:g}, no dashpot, density {r['settings']['density']:g} kg/m^3, "
             f"dt {r['settings']['dt']:.4g} s; walls kn {r['settings']['kn']:g} N/m, frictionless. "
             f"{r['warmup']} untimed + {r['steps']} timed steps per phase. Shear: both x walls driven inwards at "
             f"{r['wall_speed']:.4g} m/s each ({100 * r['shear_strain']:.1f}% lateral strain over the phase).", "",
             "| phase | code | particle-steps/s (wall) | particle-steps per CPU s | seconds | contacts/grain |"
             " wall contacts/grain | mean z (m) | x-wall force (N) |", "|---|---|---|---|---|---|---|---|---|"]
    for ph in ("rest", "shear"):
        for code in ("dem", "sudodem"):
            x = r["phases"].get(ph, {}).get(code)
            if not x:
                continue
            lines.append(f"| {ph} | {code} | {x['particle_steps_per_s']:.3g} | "
                         f"{x.get('particle_steps_per_cpu_s', float('nan')):.3g} | {x['seconds']:.1f} | "
                         f"{x['contacts_per_grain']:.2f} | {x['wall_contacts_per_grain']:.2f} | "
                         f"{x['mean_height']:.4f} | {abs(x['x_wall_force'][0]):.3g}, {abs(x['x_wall_force'][1]):.3g} |")
    lines.append("")
    for ph in ("rest", "shear"):
        d = r["phases"].get(ph, {})
        if "dem" in d and "sudodem" in d:
            cpu = ""
            if "particle_steps_per_cpu_s" in d["dem"] and "particle_steps_per_cpu_s" in d["sudodem"]:
                ratio = d["dem"]["particle_steps_per_cpu_s"] / d["sudodem"]["particle_steps_per_cpu_s"]
                cpu = f"; per CPU second **{ratio:.2f}x**"
            lines.append(f"- {ph}: dem / SudoDEM particle-steps/s (wall) = "
                         f"**{d['dem']['particle_steps_per_s'] / d['sudodem']['particle_steps_per_s']:.2f}x**{cpu}")
    lc = r.get("load_check")
    lines += ["", "## Does our SudoDEM export load and run in SudoDEM?", ""]
    if lc:
        lines.append(f"The exported script ran in SudoDEM (`sudodem3d -n`, one OpenMP thread; its text up to its final `O.run` "
                     f"line, the scene inspected, then that `O.run`): {lc['n_grains']} PolySuperellipsoid bodies of "
                     f"{lc['expected_grains']} ({lc['n_bodies']} bodies with the floor), {lc['iterations']} steps; "
                     f"SudoDEM's masses (its own volume formula) against ours: largest relative difference "
                     f"{lc.get('mass_rel_err_max', float('nan')):.2e}; `state.ori` against our quaternions: largest "
                     f"angle {lc['state_ori_err_max']:.2e} rad; positions finite {lc.get('positions_finite')}. "
                     f"Verdict: **{'loads and runs' if lc['ok'] else 'FAILED'}**.")
        stale = lc["shape_ori_vs_state_ori_max"] > 1e-6
        er, cr = lc["export_run"], lc["control_run"]
        lines += ["", f"- Orientation of the shapes at the first step: the export sets `state.ori` only; SudoDEM's "
                  f"contact geometry reads the shape's own rotation matrices, which `NewPolySuperellipsoid` leaves "
                  f"at identity (`shape.getOri()` against `state.ori`: largest angle "
                  f"{lc['shape_ori_vs_state_ori_max']:.3g} rad; `NewPolySuperellipsoid_rot`, the control: "
                  f"{lc['control_shape_ori_vs_state_ori_max']:.3g} rad) until NewtonIntegrator refreshes them after "
                  f"the first contact step. "
                  + ("**Export fault**: the first step sees every grain unrotated." if stale else "No fault."),
                  f"- Effect over the {lc['iterations']} steps (exported script vs control built with "
                  f"`NewPolySuperellipsoid_rot`): largest grain speed {er['max_speed']:.3g} vs "
                  f"{cr['max_speed']:.3g} m/s, mean {er['mean_speed']:.3g} vs {cr['mean_speed']:.3g} m/s, largest "
                  f"displacement {er['max_displacement']:.3g} vs {cr['max_displacement']:.3g} m.",
                  "- The benchmark below builds the exported grains with `NewPolySuperellipsoid_rot` (same radii, "
                  "eps, mass centres and quaternions)."]
    else:
        lines.append("Not run (no SudoDEM binary).")
    if r.get("errors"):
        lines += ["", "## What failed", ""] + [f"- {e}" for e in r["errors"]]
    b = r.get("build")
    if b and b.get("readable"):
        lines += ["", f"Build log `{b['log']}`: last step `{b['last_step']}`; last progress line "
                  f"`{b['last_progress']}`; {b['failed'] or 'no step reported FAILED (still running or stopped)'}; "
                  f"{b['n_errors']} compiler error line(s)" + (":" if b["errors"] else ".")]
        lines += [f"    {e}" for e in b["errors"]]
    elif b:
        lines += ["", f"Build log `{b['log']}` unreadable: {b['reason']}"]
    lines += ["", "## Notes", "",
              "- Same start in both codes: the settled poses, zero velocities, no contact history; the same six "
              "walls (SudoDEM needs its walls to be bodies 0-5); Verlet skin of dem "
              f"{r['pack']['skin']:.4g} m, SudoDEM `verletDist` half of it (it enlarges each bound).",
              "- SudoDEM keeps a diagonal shape-frame inertia (products of inertia of an asymmetric PSE dropped); "
              "dem integrates the exact principal inertia; contact geometry differs (SudoDEM: its own Newton "
              "search of the PSE support; dem: certified narrow phase), so heights and wall forces agree only "
              "approximately.",
              "- Timings are of the timed steps only (setup, warmup and process start excluded), on a shared 2-core "
              "machine that other jobs loaded: wall clock and process CPU time (`time.process_time`, in both codes) "
              "are given; the CPU-time ratio is the fairer one; compare ratios of one run, not absolute numbers "
              "across runs."]
    if r.get("notes"):
        lines += ["", "## Profile and extra notes", "", r["notes"].rstrip()]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sudodem", help="path of sudodem3d (from build_sudodem.sh); without it only dem runs")
    ap.add_argument("-n", "--n-grains", type=int, default=500)
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per phase")
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--pack-steps", type=int, default=80000,
                    help="most steps of the dem settling (it stops earlier at rest: largest speed below 0.01 m/s)")
    ap.add_argument("--layers", type=int, default=20,
                    help="drop layers of the settling grid (20: 500 grains settle in about 52000 steps)")
    ap.add_argument("--shear-strain", type=float, default=0.05, help="lateral strain over warmup + steps")
    ap.add_argument("--check-steps", type=int, default=200, help="steps of the exported script in the load check")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--sudodem-version", help="how to name the SudoDEM build in the report (default: its -v output)")
    ap.add_argument("--notes-file", help="text appended to the report (e.g. a perf profile of the SudoDEM run)")
    ap.add_argument("--from-json", help="only re-render the report from a JSON this script wrote (no runs)")
    ap.add_argument("--build-log", help="build_sudodem.sh log, quoted in the report when the binary is missing")
    ap.add_argument("--reuse-specimen", action="store_true",
                    help="reuse the settled specimen already in --workdir (same -n and --seed)")
    ap.add_argument("--timeout", type=float, default=3600)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "sudodem"), help="output stem (.md and .json)")
    a = ap.parse_args(argv)
    if a.from_json:
        r = json.loads(Path(a.from_json).read_text())
        if a.sudodem_version:
            r["sudodem_version"] = a.sudodem_version
        if a.notes_file:
            r["notes"] = Path(a.notes_file).read_text()
        out = Path(a.out)
        out.with_suffix(".json").write_text(json.dumps(r, indent=1, default=float))
        out.with_suffix(".md").write_text(markdown(r))
        return 0
    workdir = Path(a.workdir or tempfile.mkdtemp(prefix="sudodem_sbs_"))
    workdir.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    r = {"date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "machine": machine(), "n_grains": a.n_grains,
         "seed": a.seed, "steps": a.steps, "warmup": a.warmup, "shear_strain": a.shear_strain, "phases": {},
         "errors": [], "workdir": str(workdir)}
    meta_path = workdir / "specimen_meta.json"
    if a.reuse_specimen and meta_path.exists():
        spec = json.loads(meta_path.read_text())
        lib = GrainLibrary.load(workdir / "specimen.json")
        spec.update(shapes=np.asarray(lib.params), positions=np.asarray(lib.positions),
                    quaternions=np.asarray(lib.quaternions))
        if len(lib) != a.n_grains or spec.get("seed") != a.seed:
            raise SystemExit(f"{workdir} holds a specimen of {len(lib)} grains, seed {spec.get('seed')}: "
                             f"not the one asked for")
        log(f"reusing the settled specimen of {workdir}")
    else:
        spec = pack(a.n_grains, a.seed, a.pack_steps, log, layers=a.layers)
        spec["seed"] = a.seed
        GrainLibrary(spec["shapes"], density=DENSITY, positions=spec["positions"],
                     quaternions=spec["quaternions"]).save(workdir / "specimen.json")
        meta_path.write_text(json.dumps({k: v for k, v in spec.items()
                                         if k not in ("shapes", "positions", "quaternions")}))
    r["pack"] = {k: spec[k] for k in ("pack_steps", "pack_seconds", "max_speed_end", "skin", "box", "dt")}
    export_path, grains, settings, r["export_command"] = export(spec, workdir, a.check_steps)
    r["settings"] = settings
    lx = spec["box"][1][0] - spec["box"][0][0]
    total_t = (a.warmup + a.steps) * settings["dt"]
    r["wall_speed"] = 0.5 * a.shear_strain * lx / total_t
    exe = Path(a.sudodem) if a.sudodem else None
    if exe is not None and not exe.is_file():
        r["errors"].append(f"no SudoDEM binary at {exe}: SudoDEM was not run")
        if a.build_log:
            r["build"] = build_state(a.build_log)
        exe = None
    if a.notes_file:
        r["notes"] = Path(a.notes_file).read_text()
    if exe is not None:
        r["sudodem_version"] = a.sudodem_version or sudodem_version(exe)
        try:
            r["load_check"] = load_check(exe, export_path, grains, spec, workdir, a.timeout)
            log(f"load check: {r['load_check']}")
        except (RuntimeError, subprocess.SubprocessError, OSError) as exc:
            r["errors"].append(f"load check: {exc}")
    for phase, speed in (("rest", 0.0), ("shear", r["wall_speed"])):
        cfg = {"steps": a.steps, "warmup": a.warmup, "wall_speed": speed}
        r["phases"][phase] = {"dem": run_dem(grains, settings, spec, cfg)}
        log(f"{phase} dem: {r['phases'][phase]['dem']}")
        if exe is not None:
            try:
                r["phases"][phase]["sudodem"] = run_sudodem(exe, export_path, spec, cfg, workdir, f"sudodem_{phase}",
                                                            a.timeout)
                log(f"{phase} sudodem: {r['phases'][phase]['sudodem']}")
            except (RuntimeError, subprocess.SubprocessError, OSError) as exc:
                r["errors"].append(f"{phase} in SudoDEM: {exc}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(r, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(r))
    log(f"wrote {out.with_suffix('.md')} and .json")
    return 1 if r["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
