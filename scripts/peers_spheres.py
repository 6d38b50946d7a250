"""The same sphere drop in ``dem``, LAMMPS and YADE: particle-steps per second (dilute and dense half) and contacts
per grain at the end, one thread, one run.

Scene (identical input in every code). ``n`` spheres (default 4000) of radius uniform in [1.35, 1.65] mm, density
2500 kg/m^3, on a jittered cubic lattice (spacing 1.2 x the largest diameter, 20 x 20 x 10 for 4000) with small
random velocities (0.05 m/s rms per component), in a box with a floor and four side walls (open top), gravity
9.81 m/s^2. The lattice's lowest layer starts at the height from which a free fall takes half the run, so the first
half is dilute (falling, few collisions) and the second half dense (impact and a bed forming); the run is 20000
steps of dt = 5e-6 s (0.1 s). Particle-steps/s are reported for each half separately.

Contact law (the same in each code): linear spring-dashpot, kn = kt = 1e3 N/m for sphere-sphere and sphere-wall
contacts, Coulomb friction 0.5 with an incremental tangential spring (history) and no tangential dashpot, normal
restitution e = 0.5 for the normal dashpot, no rolling resistance, no local/global damping, no clipping of
the attractive dashpot force. Mapping of the damping (``Fd = -c vn``):

* ``dem``: ``c = 2 xi sqrt(m_eff kn)`` per contact, ``xi = -ln e / sqrt(pi^2 + ln^2 e)`` (exact for every pair).
* LAMMPS ``gran/hooke/history`` (and ``fix wall/gran hooke/history``): ``c = m_eff gamma_n`` with one gamma_n per
  style, set to ``2 xi sqrt(kn / m_eff)`` at the mean pair (``m_eff = m/2`` of the mean-volume sphere) for the pair
  style and at ``m_eff = m`` for the wall: exact for a sphere of mean volume, within +-15% for the extreme radii
  (the radii span +-10%, masses +-27%). ``dampflag 0`` (no tangential dashpot).
* YADE ``ViscElMat`` / ``Law2_ScGeom_ViscElPhys_Basic`` with explicit ``kn, ks, cn, cs`` (pair values are the series
  combination ``a b / (a + b)``): sphere material kn = ks = 2e3, cn = 2 c_pair, cs = 0; the walls get their own
  material with kn = ks = 2e3 and cn chosen so that the series value is the wall ``c`` of the mean sphere (same
  mean-mass mapping as LAMMPS). YADE clips a negative (attractive) normal force to zero; the others do not.

Timing: ``dem`` times ``Simulation.run`` of each half (engine built before); LAMMPS from its own ``Loop time`` of two
``run`` commands (start-up and input excluded), also its Pair/Neigh/Comm/Modify breakdown; YADE ``O.run(n, True)``
timed inside the YADE script. Each is reported in wall time and in the process's CPU time (``time.process_time``;
LAMMPS: loop time x its reported "% CPU use"), the figure to compare on a shared machine. Each code gets the same skin (Verlet distance) of 0.3 x the median radius, dem's
default. ``threads`` > 1 runs dem with that many threads and LAMMPS with ``-sf omp -pk omp N`` (the single-thread
LAMMPS figure never uses the OMP styles; a ``lammps_omp1`` entry is the OMP styles on one thread).

    python scripts/peers_spheres.py [--n 4000] [--steps 20000] [--threads 1] [--codes dem lammps yade] [--quick]

Writes ``benchmarks/peers_spheres.json`` and ``benchmarks/peers_spheres.md`` (``--out`` changes the stem).
"""
import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
for _p in (REPO, HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from _common import BENCH, machine, machine_calibration, md_table, write_json  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402

DT = 5e-6
KN = 1e3
KT = 1e3
MU = 0.5
RESTITUTION = 0.5
DENSITY = 2500.0
R_MEAN = 1.5e-3
R_SPREAD = 0.1
G = 9.81


def damping_ratio(e):
    """xi of the linear spring-dashpot with restitution ``e``."""
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


def make_scene(n=4000, steps=20000, seed=12):
    """Positions, radii, velocities and the box of the drop (same arrays go to every code).

    Returns
    -------
    dict
        ``x`` (n, 3), ``r`` (n,), ``v`` (n, 3), ``box`` (lo (3,), hi (3,)), ``mass`` (n,), ``skin``, ``steps``.
    """
    rng = np.random.default_rng(seed)
    nz = max(1, int(round(0.63 * n ** (1.0 / 3.0))))
    nxy = int(math.ceil(math.sqrt(n / nz)))
    rmax = R_MEAN * (1 + R_SPREAD)
    s = 1.2 * 2.0 * rmax
    # the lowest layer falls onto the floor at mid-run (and starts clear of it whatever the jitter of 5% of s)
    z0 = rmax + max(0.5 * G * (0.5 * steps * DT) ** 2, 0.06 * s)
    idx = np.array([(ix, iy, iz) for iz in range(nz) for iy in range(nxy) for ix in range(nxy)][:n], dtype=float)
    x = np.empty((n, 3))
    x[:, 0] = (idx[:, 0] + 0.5) * s
    x[:, 1] = (idx[:, 1] + 0.5) * s
    x[:, 2] = z0 + idx[:, 2] * s
    x += rng.uniform(-0.05, 0.05, (n, 3)) * s
    r = R_MEAN * rng.uniform(1 - R_SPREAD, 1 + R_SPREAD, n)
    v = rng.normal(0.0, 0.05, (n, 3))
    lo = np.zeros(3)
    hi = np.array([nxy * s, nxy * s, z0 + nz * s + 2 * s])
    mass = DENSITY * 4.0 / 3.0 * np.pi * r ** 3
    return {"x": x, "r": r, "v": v, "box": (lo, hi), "mass": mass, "skin": 0.3 * float(np.median(r)),
            "steps": int(steps), "n": int(n)}


def damping_constants(scene):
    """Mean-sphere dashpot constants c (N s/m) of pair and wall contacts (LAMMPS and YADE mapping)."""
    xi = damping_ratio(RESTITUTION)
    m = DENSITY * 4.0 / 3.0 * np.pi * float(np.mean(scene["r"] ** 3))
    return {"xi": xi, "m_mean": m, "c_pair": 2 * xi * math.sqrt(KN * m / 2), "c_wall": 2 * xi * math.sqrt(KN * m),
            "gamma_n_pair": 2 * xi * math.sqrt(KN / (m / 2)), "gamma_n_wall": 2 * xi * math.sqrt(KN / m)}


# ------------------------------------------------------------------------------------------------------------ dem
def run_dem(scene, threads=1):
    import dem

    sim = dem.Simulation(dt=DT, gravity=(0, 0, -G), contact_model="linear", damping=0.0, threads=threads,
                         skin=scene["skin"])
    mat = dem.Material(density=DENSITY, kn=KN, kt=KT, friction=MU, restitution=RESTITUTION, name="sphere")
    wall = dem.Material(density=DENSITY, kn=KN, kt=KT, friction=MU, restitution=RESTITUTION, name="wall")
    sim.add_particles([float(r) for r in scene["r"]], scene["x"], material=mat, velocities=scene["v"])
    lo, hi = scene["box"]
    sim.add_box(lo, hi, material=wall, open_top=True)
    sim.run(0)
    n, steps = scene["n"], scene["steps"]
    half = steps // 2
    out = {}
    for phase, ns in (("dilute", half), ("dense", steps - half)):
        sim.reset_timings()
        t0 = time.perf_counter()
        c0 = time.process_time()
        sim.run(ns, progress=False)
        cpu_s = time.process_time() - c0
        wall_s = time.perf_counter() - t0
        tm = sim.timings()
        out[phase] = {"seconds": wall_s, "particle_steps_per_s": n * ns / wall_s, "cpu_seconds": cpu_s,
                      "particle_steps_per_cpu_s": n * ns / cpu_s,
                      "split_s": {"broad": tm["t_broad"], "contact": tm["t_contact"],
                                  "integration": tm["t_integrate"],
                                  "python_and_other": wall_s - tm["t_broad"] - tm["t_contact"] - tm["t_integrate"]},
                      "list_builds": tm["nbuild"]}
    c = sim.contacts()
    pair = c["kind"] == 0
    out["contacts_per_grain"] = 2.0 * int(np.count_nonzero(pair & (c["overlap"] > 0))) / n
    out["wall_contacts_per_grain"] = int(np.count_nonzero(~pair & (c["overlap"] > 0))) / n
    out["mean_height"] = float(sim.positions[:, 2].mean())
    out["code"] = "dem (this repository), %d thread(s)" % threads
    return out


# --------------------------------------------------------------------------------------------------------- LAMMPS
def lammps_env():
    """Environment for the PyPI ``lmp``: the mpich wheel's ``libmpi.so.12`` on LD_LIBRARY_PATH."""
    env = dict(os.environ)
    libdirs = []
    venv = os.path.dirname(os.path.dirname(sys.executable))
    for cand in (os.path.join(venv, "lib"), os.path.join(sys.prefix, "lib")):
        if os.path.exists(os.path.join(cand, "libmpi.so.12")) and cand not in libdirs:
            libdirs.append(cand)
    if libdirs:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(libdirs + [env.get("LD_LIBRARY_PATH", "")]).rstrip(os.pathsep)
    env["OMP_NUM_THREADS"] = env.get("OMP_NUM_THREADS", "1")
    return env


def lammps_exe():
    cand = os.path.join(os.path.dirname(sys.executable), "lmp")
    return cand if os.path.exists(cand) else shutil.which("lmp")


def write_lammps(scene, d):
    """LAMMPS data file and input deck of the scene in directory ``d``; returns the deck path."""
    lo, hi = scene["box"]
    n = scene["n"]
    dc = damping_constants(scene)
    lines = ["sphere drop (pse-toolkit scripts/peers_spheres.py)", "", f"{n} atoms", "1 atom types", "",
             f"{lo[0]:.17g} {hi[0]:.17g} xlo xhi", f"{lo[1]:.17g} {hi[1]:.17g} ylo yhi",
             f"{lo[2]:.17g} {hi[2]:.17g} zlo zhi", "", "Atoms # sphere", ""]
    for i in range(n):
        x = scene["x"][i]
        lines.append(f"{i + 1} 1 {2 * scene['r'][i]:.17g} {DENSITY:.17g} {x[0]:.17g} {x[1]:.17g} {x[2]:.17g}")
    lines += ["", "Velocities", ""]
    for i in range(n):
        v = scene["v"][i]
        lines.append(f"{i + 1} {v[0]:.17g} {v[1]:.17g} {v[2]:.17g} 0 0 0")
    atomic_write_text(os.path.join(d, "drop.data"), "\n".join(lines) + "\n")
    half = scene["steps"] // 2
    gp, gw = dc["gamma_n_pair"], dc["gamma_n_wall"]
    deck = f"""# sphere drop, linear spring-dashpot with history (pse-toolkit scripts/peers_spheres.py)
units si
atom_style sphere
atom_modify map array
boundary f f f
newton off
comm_modify vel yes
read_data drop.data
neighbor {scene['skin']:.17g} bin
neigh_modify delay 0 every 1 check yes
pair_style gran/hooke/history {KN:.17g} {KT:.17g} {gp:.17g} 0.0 {MU} 0
pair_coeff * *
fix grav all gravity {G} vector 0 0 -1
fix wxlo all wall/gran hooke/history {KN:.17g} {KT:.17g} {gw:.17g} 0.0 {MU} 0 xplane {lo[0]:.17g} {hi[0]:.17g}
fix wylo all wall/gran hooke/history {KN:.17g} {KT:.17g} {gw:.17g} 0.0 {MU} 0 yplane {lo[1]:.17g} {hi[1]:.17g}
fix wz all wall/gran hooke/history {KN:.17g} {KT:.17g} {gw:.17g} 0.0 {MU} 0 zplane {lo[2]:.17g} NULL
fix integ all nve/sphere
compute cn all contact/atom
compute csum all reduce sum c_cn
thermo_style custom step atoms ke c_csum
thermo {half}
timestep {DT:.17g}
run {half}
run {scene['steps'] - half}
"""
    path = os.path.join(d, "in.drop")
    atomic_write_text(path, deck)
    return path


def _parse_lammps(log):
    loops = [float(m.group(1)) for m in re.finditer(r"Loop time of ([0-9.eE+-]+) on", log)]
    cpu_pct = [float(m.group(1)) for m in re.finditer(r"([0-9.]+)% CPU use with", log)]
    breakdowns = []
    for block in re.split(r"Loop time of", log)[1:]:
        bd = {}
        for name in ("Pair", "Neigh", "Comm", "Modify", "Output", "Other"):
            # "Pair    | min | avg | max | %varavg | %total": the average over ranks
            m = re.search(r"^%s\s*\|\s*([0-9.eE+-]+)\s*\|\s*([0-9.eE+-]+)" % name, block, re.M)
            if m:
                bd[name] = float(m.group(2))
        m = re.search(r"Neighbor list builds = (\d+)", block)
        if m:
            bd["list_builds"] = int(m.group(1))
        breakdowns.append(bd)
    # thermo rows: step atoms ke c_csum
    rows = re.findall(r"^\s*(\d+)\s+(\d+)\s+([0-9.eE+-]+)\s+([0-9.eE+-]+)\s*$", log, re.M)
    return loops, breakdowns, rows, cpu_pct


def run_lammps(scene, threads=1, omp=False):
    exe = lammps_exe()
    if exe is None:
        raise RuntimeError("lmp not found (pip install lammps mpich)")
    with tempfile.TemporaryDirectory(prefix="peers_lmp_") as d:
        deck = write_lammps(scene, d)
        cmd = [exe, "-in", os.path.basename(deck), "-log", "log.lammps", "-screen", "none"]
        if omp:
            cmd += ["-sf", "omp", "-pk", "omp", str(threads)]
        env = lammps_env()
        env["OMP_NUM_THREADS"] = str(threads)
        res = subprocess.run(cmd, cwd=d, env=env, capture_output=True, text=True, timeout=3600)
        log = open(os.path.join(d, "log.lammps")).read() if os.path.exists(os.path.join(d, "log.lammps")) else ""
        if res.returncode != 0:
            raise RuntimeError(f"lmp failed ({res.returncode}): {res.stderr[-2000:]} {log[-2000:]}")
    loops, bds, rows, cpu_pct = _parse_lammps(log)
    if len(cpu_pct) != len(loops):
        cpu_pct = [100.0] * len(loops)
    if len(loops) != 2 or not rows:
        raise RuntimeError("could not parse the LAMMPS log:\n" + log[-3000:])
    version = re.search(r"LAMMPS \(([^)]*)\)", log)
    n, steps = scene["n"], scene["steps"]
    half = steps // 2
    out = {}
    for phase, ns, t, bd, pc in (("dilute", half, loops[0], bds[0], cpu_pct[0]),
                                 ("dense", steps - half, loops[1], bds[1], cpu_pct[1])):
        # LAMMPS reports the CPU use of its loop (percent of the loop time): CPU seconds = loop time x that
        cpu = t * pc / 100.0
        out[phase] = {"seconds": t, "particle_steps_per_s": n * ns / t, "cpu_seconds": cpu,
                      "particle_steps_per_cpu_s": n * ns / cpu, "cpu_use_percent": pc, "split_s": bd,
                      "list_builds": bd.get("list_builds")}
    out["contacts_per_grain"] = float(rows[-1][3]) / n
    out["code"] = "LAMMPS %s, 1 rank%s" % (version.group(1) if version else "?",
                                           (", -sf omp -pk omp %d" % threads) if omp else "")
    out["command"] = " ".join(cmd)
    return out


# ----------------------------------------------------------------------------------------------------------- YADE
YADE_SCRIPT = r"""
import json, math, time
d = json.load(open("scene.json"))
O.dt = d["dt"]
spm = O.materials.append(ViscElMat(density=d["density"], kn=2 * d["kn"], ks=2 * d["kt"], cn=2 * d["c_pair"], cs=0.0,
                                   frictionAngle=math.atan(d["mu"]), label="sphere"))
cw = 1.0 / (1.0 / d["c_wall"] - 1.0 / (2 * d["c_pair"]))
wm = O.materials.append(ViscElMat(density=d["density"], kn=2 * d["kn"], ks=2 * d["kt"], cn=cw, cs=0.0,
                                  frictionAngle=math.atan(d["mu"]), label="wall"))
lo, hi = d["lo"], d["hi"]
walls = [utils.wall(lo[0], axis=0, sense=1, material=wm), utils.wall(hi[0], axis=0, sense=-1, material=wm),
         utils.wall(lo[1], axis=1, sense=1, material=wm), utils.wall(hi[1], axis=1, sense=-1, material=wm),
         utils.wall(lo[2], axis=2, sense=1, material=wm)]
wid = set(O.bodies.append(walls))
ids = []
for (x, y, z), r, (vx, vy, vz) in zip(d["x"], d["r"], d["v"]):
    b = utils.sphere((x, y, z), r, material=spm)
    b.state.vel = Vector3(vx, vy, vz)
    ids.append(O.bodies.append(b))
O.engines = [ForceResetter(),
             InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()], verletDist=d["skin"]),
             InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()],
                             [Ip2_ViscElMat_ViscElMat_ViscElPhys()], [Law2_ScGeom_ViscElPhys_Basic()]),
             NewtonIntegrator(damping=0.0, gravity=(0, 0, -d["g"]))]
O.step()  # build the collider once (not timed); the timed halves then run steps - 1 in total
c0 = time.process_time(); t0 = time.time(); O.run(d["half"] - 1, True)
c1 = time.process_time(); t1 = time.time(); O.run(d["steps"] - d["half"], True)
c2 = time.process_time(); t2 = time.time()
npair = 0
for i in O.interactions:
    if i.isReal and i.id1 not in wid and i.id2 not in wid and i.geom.penetrationDepth > 0:
        npair += 1
json.dump({"dilute_s": t1 - t0, "dense_s": t2 - t1, "dilute_cpu": c1 - c0, "dense_cpu": c2 - c1, "npair": npair, "version": version,
           "threads": O.numThreads}, open("result.json", "w"))
"""


def run_yade(scene, threads=1):
    exe = shutil.which("yade")
    if exe is None:
        raise RuntimeError("yade not found (Debian package yade)")
    dc = damping_constants(scene)
    lo, hi = scene["box"]
    d = {"dt": DT, "density": DENSITY, "kn": KN, "kt": KT, "mu": MU, "c_pair": dc["c_pair"], "c_wall": dc["c_wall"],
         "lo": list(map(float, lo)), "hi": list(map(float, hi)), "x": scene["x"].tolist(), "r": scene["r"].tolist(),
         "v": scene["v"].tolist(), "skin": scene["skin"], "g": G, "half": scene["steps"] // 2,
         "steps": scene["steps"]}
    with tempfile.TemporaryDirectory(prefix="peers_yade_") as tmp:
        with open(os.path.join(tmp, "scene.json"), "w") as fh:
            json.dump(d, fh)
        with open(os.path.join(tmp, "drop.py"), "w") as fh:
            fh.write(YADE_SCRIPT)
        env = dict(os.environ)
        env["OMP_NUM_THREADS"] = str(threads)
        cmd = [exe, "-n", "-x", "-j", str(threads), "drop.py"]
        res = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=7200)
        if res.returncode != 0 or not os.path.exists(os.path.join(tmp, "result.json")):
            raise RuntimeError(f"yade failed ({res.returncode}): {res.stdout[-2000:]} {res.stderr[-2000:]}")
        r = json.load(open(os.path.join(tmp, "result.json")))
    n, steps = scene["n"], scene["steps"]
    half = steps // 2
    return {"dilute": {"seconds": r["dilute_s"], "particle_steps_per_s": n * (half - 1) / r["dilute_s"],
                       "cpu_seconds": r["dilute_cpu"], "particle_steps_per_cpu_s": n * (half - 1) / r["dilute_cpu"]},
            "dense": {"seconds": r["dense_s"], "particle_steps_per_s": n * (steps - half) / r["dense_s"],
                      "cpu_seconds": r["dense_cpu"], "particle_steps_per_cpu_s": n * (steps - half) / r["dense_cpu"]},
            "contacts_per_grain": 2.0 * r["npair"] / n, "code": "YADE %s, %d thread(s)" % (r["version"], r["threads"]),
            "command": " ".join(cmd)}


# ------------------------------------------------------------------------------------------------------------ API
def run_sphere_peers(n=4000, steps=20000, threads=1, codes=("dem", "lammps", "yade"), quick=False):
    """Run the same sphere drop in each of ``codes`` and return the measured rates.

    Parameters
    ----------
    n : int
        Number of spheres (``quick``: 500).
    steps : int
        Steps of dt = 5e-6 s; the first half is the dilute phase, the second the dense one (``quick``: 2000).
    threads : int
        Threads of each code (1: the single-thread comparison; LAMMPS then never uses its OMP styles).
    codes : sequence of {"dem", "lammps", "lammps_omp1", "yade"}
        ``lammps_omp1``: LAMMPS with ``-sf omp -pk omp 1`` (the OMP styles on one thread).
    quick : bool
        Small run (500 spheres, 2000 steps) for tests and a smoke check.

    Returns
    -------
    dict
        ``scene`` (n, steps, dt, skin, damping constants), ``results`` {code: {"dilute": {...}, "dense": {...},
        "contacts_per_grain", "code", ...}} with ``particle_steps_per_s`` and ``seconds`` per phase, ``errors``
        {code: message} for codes that could not run, ``ratios`` (dem rate / peer rate per phase),
        ``calibration`` (:func:`scripts._common.machine_calibration`) and ``machine``.
    """
    if quick:
        n, steps = min(n, 500), min(steps, 2000)
    if int(n) < 1 or int(steps) < 2:
        raise ValueError("n must be >= 1 and steps >= 2")
    known = {"dem", "lammps", "lammps_omp1", "yade"}
    bad = set(codes) - known
    if bad:
        raise ValueError(f"unknown codes {sorted(bad)}; choose from {sorted(known)}")
    scene = make_scene(int(n), int(steps))
    out = {"scene": {"n": scene["n"], "steps": scene["steps"], "dt": DT, "kn": KN, "kt": KT, "friction": MU,
                     "restitution": RESTITUTION, "density": DENSITY, "radius_range": [R_MEAN * (1 - R_SPREAD),
                                                                                      R_MEAN * (1 + R_SPREAD)],
                     "skin": scene["skin"], "box_hi": [float(a) for a in scene["box"][1]],
                     "damping": damping_constants(scene)},
           "threads": int(threads), "results": {}, "errors": {}}
    out["calibration"] = machine_calibration()
    out["machine"] = machine()
    for code in codes:
        try:
            if code == "dem":
                r = run_dem(scene, threads)
            elif code == "lammps":
                r = run_lammps(scene, threads, omp=threads > 1)
            elif code == "lammps_omp1":
                r = run_lammps(scene, 1, omp=True)
            else:
                r = run_yade(scene, threads)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
            out["errors"][code] = str(exc)[-1500:]
            continue
        out["results"][code] = r
    if "dem" in out["results"]:
        d = out["results"]["dem"]
        out["ratios"] = {code: {ph: d[ph]["particle_steps_per_s"] / r[ph]["particle_steps_per_s"]
                                for ph in ("dilute", "dense")}
                         for code, r in out["results"].items() if code != "dem"}
        out["ratios_cpu"] = {code: {ph: d[ph]["particle_steps_per_cpu_s"] / r[ph]["particle_steps_per_cpu_s"]
                                    for ph in ("dilute", "dense")}
                             for code, r in out["results"].items() if code != "dem"}
    return out


def markdown(res):
    sc = res["scene"]
    cal = res["calibration"]["calibration_s"]
    lines = ["# Spheres side by side: dem, LAMMPS, YADE", "",
             f"`scripts/peers_spheres.py`, {sc['n']} spheres (radius {sc['radius_range'][0] * 1e3:.2f}-"
             f"{sc['radius_range'][1] * 1e3:.2f} mm), {sc['steps']} steps of dt = {sc['dt']:g} s, kn = kt = "
             f"{sc['kn']:g} N/m, friction {sc['friction']}, restitution {sc['restitution']}, {res['threads']} "
             f"thread(s), one run on a shared 2-core machine. Dilute = the first half (falling), dense = the second "
             f"(impact and bed). Machine calibration {cal:.3f} s (scripts/_common.machine_calibration).", ""]
    rows = []
    for code, r in res["results"].items():
        rows.append([r["code"], "%.3g" % r["dilute"]["particle_steps_per_cpu_s"],
                     "%.3g" % r["dense"]["particle_steps_per_cpu_s"], "%.3g" % r["dilute"]["particle_steps_per_s"],
                     "%.3g" % r["dense"]["particle_steps_per_s"], "%.2f" % r["contacts_per_grain"],
                     "%.1f" % (r["dilute"]["seconds"] + r["dense"]["seconds"])])
    lines.append(md_table(["code", "particle-steps per CPU s, dilute", "per CPU s, dense",
                           "per wall s, dilute", "per wall s, dense", "contacts / grain at end", "loop wall s"],
                          rows))
    lines.append("CPU time (the process's own, robust to the other jobs on a shared machine) is the figure to "
                 "compare at one thread; wall time is also given.\n")
    if res.get("ratios"):
        lines.append(md_table(["dem / peer", "dilute (CPU)", "dense (CPU)", "dilute (wall)", "dense (wall)"],
                              [[c, "%.2fx" % res["ratios_cpu"][c]["dilute"], "%.2fx" % res["ratios_cpu"][c]["dense"],
                                "%.2fx" % v["dilute"], "%.2fx" % v["dense"]] for c, v in res["ratios"].items()]))
    split = []
    for code, r in res["results"].items():
        for ph in ("dilute", "dense"):
            s = r[ph].get("split_s")
            if s:
                split.append([code, ph, ", ".join("%s %.2f" % (k, v) for k, v in s.items() if k != "list_builds"),
                              r[ph].get("list_builds", "")])
    if split:
        lines.append("Where the time goes (seconds; dem: engine timers, LAMMPS: its own breakdown):\n")
        lines.append(md_table(["code", "phase", "split (s)", "list builds"], split))
    if res["errors"]:
        lines.append("Not run: " + "; ".join(f"{k}: {v[:200]}" for k, v in res["errors"].items()) + "\n")
    dc = sc["damping"]
    lines.append(f"Damping mapping: xi = {dc['xi']:.4f}; dem c = 2 xi sqrt(m_eff kn) per contact; LAMMPS gamma_n = "
                 f"{dc['gamma_n_pair']:.4g} 1/s (pairs), {dc['gamma_n_wall']:.4g} 1/s (walls), exact for the "
                 f"mean sphere; YADE cn (series value) {dc['c_pair']:.4g} N s/m (pairs), {dc['c_wall']:.4g} N s/m "
                 f"(walls). See the module docstring.\n")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--codes", nargs="+", default=["dem", "lammps", "yade"])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(BENCH, "peers_spheres"))
    a = ap.parse_args(argv)
    res = run_sphere_peers(a.n, a.steps, a.threads, tuple(a.codes), a.quick)
    write_json(a.out + ".json", res)
    atomic_write_text(a.out + ".md", markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
