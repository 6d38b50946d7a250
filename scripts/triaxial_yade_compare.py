"""Triaxial compression of one sphere specimen in ``dem`` and in YADE, side by side (issue 11, item 6).

Both codes start from the very same specimen file (the ``.npz`` of ``dem.triaxial.save_specimen``: positions,
radii, the consolidated box, the linear law's constants, damping, dt, confining stress, strain rate) and run the
same test:

1. ``hold``: the six walls servoed at the confining stress with the shear friction, from rest and fresh contacts,
   until the three boundary stresses are within 1% of it and the unbalanced force ratio is below 1e-3 (at most
   ``hold_max`` steps);
2. ``shear``: the z walls at the true strain rate (``dem.updaters.StrainRate``; YADE: the same law in a PyRunner),
   the four lateral walls servoed at the confining stress (``dem.updaters.WallServo``; YADE: the same law
   ``v = clip(gain (target - stress), +-vmax)`` in a PyRunner at the same period, same gain and vmax), to the
   maximum strain.

The contact law is the linear spring with an incremental Coulomb-capped tangential spring, constant ``kn, kt`` per
contact (YADE: ``Ip2_FrictMat_FrictMat_FrictPhys`` with ``MatchMaker`` stiffnesses, see
``scripts/triaxial_yade.py``), local (Cundall) damping, no gravity. Each code logs ``stage, step, time, eps_z,
eps_v, p, q, coordination, mean_normal_force, void_ratio`` (boundary-stress p and q, compression positive, Pa; eps
from the start of shear). Compared: peak q/p, q/p at the end (critical state: the mean over the last 25% of the
strain range), eps_v at the end and the largest eps_v difference over the strain range, against the issue's
targets (q/p within 5%, eps_v within 10% of the final value); the first-loading stiffness (slope of q against
eps_z to 0.1% strain, logged every ``log_every / 20`` steps there); wall time of each code (one thread each, the
same machine, run one after the other). Replicas (``--replicas``, default 3): the specimen and copies of it with
every position moved by a random 1e-9 d, each run in both codes. After the peak the test is chaotic (two runs of
one code 1e-9 d apart drift as far apart as the two codes), so the codes are compared on the replica means, with
standard errors.

When ``dem.triaxial`` (``save_specimen`` / ``load_specimen``) is available, the specimen goes through it;
otherwise a plain engine-API version of the same file format is used (:func:`save_specimen_plain`).

    python scripts/triaxial_yade_compare.py [--n 1000] [--strain 0.4] [--inertial 4e-4] [--replicas 3] [--quick]
        [--out benchmarks/triaxial_yade]

Writes ``benchmarks/triaxial_yade.json``, ``.md`` and ``.png`` (q/p and eps_v against eps_z for both codes).
"""
import argparse
import csv
import json
import logging
import math
import os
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

from _common import BENCH, machine, md_table, write_json  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402

logger = logging.getLogger("triaxial_yade_compare")

YADE_SCRIPT = os.path.join(HERE, "triaxial_yade.py")
COLUMNS = ["stage", "step", "time", "eps_z", "eps_v", "p", "q", "coordination", "mean_normal_force", "void_ratio",
           "sxx", "syy", "szz", "p_lw", "q_lw", "unbalanced", "n_contacts", "wall_s"]
SPEC_KEYS = ("positions", "quaternions", "shapes", "radii", "box_lo", "box_hi", "density", "kn", "kt", "kn_wall",
             "kt_wall", "friction", "friction_wall", "damping", "restitution", "dt", "confining", "strain_rate",
             "max_strain", "gravity")


def _triaxial_module():
    try:
        from dem import triaxial
    except ImportError:
        return None
    return triaxial if hasattr(triaxial, "save_specimen") and hasattr(triaxial, "load_specimen") else None


# ------------------------------------------------------------------------------------------------ measurements
def q_of(s):
    """sqrt(3/2 s:s) of a (3, 3) stress (symmetrised)."""
    s = 0.5 * (s + s.T)
    dev = s - np.trace(s) / 3.0 * np.eye(3)
    return math.sqrt(1.5 * float(np.sum(dev * dev)))


def box_state(sim, box):
    """Gaps (3,) of the box and its boundary stresses (3,) (mean of the two faces per axis, Pa)."""
    pts = sim.wall_points
    gaps = np.array([pts[box[2 * a + 1], a] - pts[box[2 * a], a] for a in range(3)])
    st = np.array([0.5 * (sim.walls.plane(box[2 * a]).stress + sim.walls.plane(box[2 * a + 1]).stress)
                   for a in range(3)])
    return gaps, st


def unbalanced_force(sim, c=None):
    """YADE's unbalanced force ratio: mean |sum of contact forces on a grain| / mean |contact force|."""
    c = sim.contacts() if c is None else c
    n = sim.n_particles
    if len(c["i"]) == 0:
        return math.inf
    net = np.zeros((n, 3))
    np.add.at(net, c["i"], -c["force"])
    pair = c["kind"] == 0
    np.add.at(net, c["j"][pair], c["force"][pair])
    return float(np.mean(np.linalg.norm(net, axis=1)) / np.mean(np.linalg.norm(c["force"], axis=1)))


def measure_row(sim, box, ref, solid_volume):
    """One log row of ``dem`` (the columns of :data:`COLUMNS` but stage/step/time/wall_s)."""
    gaps, st = box_state(sim, box)
    V = float(np.prod(gaps))
    c = sim.contacts()
    x = sim.positions
    pair = (c["kind"] == 0) & (c["overlap"] > 0)
    wall = (c["kind"] == 1) & (c["overlap"] > 0)
    lw = np.einsum("ma,mb->ab", c["force"][pair], x[c["j"][pair]] - x[c["i"][pair]])
    lw += np.einsum("ma,mb->ab", c["force"][wall], c["point"][wall] - x[c["i"][wall]])
    lw /= V
    nc = int(np.count_nonzero(pair))
    return {"eps_z": math.log(ref["H"] / gaps[2]), "eps_v": math.log(ref["V"] / V), "p": float(np.mean(st)),
            "q": q_of(np.diag(st)), "coordination": 2.0 * nc / sim.n_particles,
            "mean_normal_force": float(np.mean(np.abs(c["normal_force"][pair]))) if nc else 0.0,
            "void_ratio": V / solid_volume - 1.0, "sxx": st[0], "syy": st[1], "szz": st[2],
            "p_lw": float(np.trace(lw)) / 3.0, "q_lw": q_of(lw), "unbalanced": unbalanced_force(sim, c),
            "n_contacts": nc}


# ----------------------------------------------------------------------------------------- specimen (plain API)
def wall_material_for(kn, kt, kn_wall, kt_wall, friction_wall):
    """The wall Material whose harmonic combination with a grain of ``kn, kt`` gives ``kn_wall, kt_wall``."""
    import dem

    def k_of(k, kw):
        if kw > 2.0 * k * (1 + 1e-12):
            raise ValueError(f"a wall stiffness {kw} above twice the grain's {k} is out of the harmonic mean's reach")
        return math.inf if abs(kw - 2.0 * k) <= 1e-12 * k else kw * k / (2.0 * k - kw)

    return dem.Material(density=1.0, kn=k_of(kn, kn_wall), kt=k_of(kt, kt_wall), friction=friction_wall,
                        restitution=1.0, name="wall")


def build_sim(spec, threads=1):
    """A ``dem.Simulation`` of a specimen dict (spheres in the box), plain engine API; returns (sim, box)."""
    import dem

    g = np.asarray(spec["gravity"], float)
    sim = dem.Simulation(dt=float(spec["dt"]), gravity=tuple(g), contact_model="linear",
                         damping=float(spec["damping"]), threads=threads)
    mat = dem.Material(density=float(spec["density"]), kn=float(spec["kn"]), kt=float(spec["kt"]),
                       friction=float(spec["friction"]), restitution=float(spec["restitution"]), name="grain")
    wm = wall_material_for(float(spec["kn"]), float(spec["kt"]), float(spec["kn_wall"]), float(spec["kt_wall"]),
                           float(spec["friction_wall"]))
    sim.add_particles([float(r) for r in spec["radii"]], np.asarray(spec["positions"], float), material=mat)
    box = sim.add_box(np.asarray(spec["box_lo"], float), np.asarray(spec["box_hi"], float), material=wm)
    return sim, box


def save_specimen_plain(path, sim, box, params):
    """Write the specimen ``.npz`` of the spec (spheres) from a plain simulation and its parameters, atomically."""
    pts = sim.wall_points
    lo = np.array([pts[box[2 * a], a] for a in range(3)])
    hi = np.array([pts[box[2 * a + 1], a] for a in range(3)])
    n = sim.n_particles
    r = np.asarray(params["radii"], float)
    shapes = np.column_stack([np.ones(n), np.ones(n)] + [r] * 6)
    out = {"positions": sim.positions, "quaternions": sim.quaternions, "shapes": shapes, "radii": r,
           "box_lo": lo, "box_hi": hi, "gravity": np.zeros(3)}
    for k in ("density", "kn", "kt", "kn_wall", "kt_wall", "friction", "friction_wall", "damping", "restitution",
              "dt", "confining", "strain_rate", "max_strain"):
        out[k] = np.float64(params[k])
    tmp = str(path) + ".part.npz"
    np.savez(tmp, **out)
    os.replace(tmp, path)


def load_spec(path):
    z = np.load(path)
    return {k: z[k] for k in z.files}


def make_sphere_specimen(path, n=1000, seed=1, r_mean=0.36e-3, spread=0.2, confining=100e3, kn_over_r=100e6,
                         kt_over_r=100e6, density=2650e6, friction=0.3, friction_consolidation=0.0, damping=0.2,
                         dt_fraction=0.35, inertial=4e-4, max_strain=0.15, threads=1, max_steps=400000):
    """Build, consolidate and save a sphere specimen (plain engine API, the spec's ``.npz`` format).

    Spheres of radius uniform in ``r_mean [1 - spread, 1 + spread]`` on a jittered cubic lattice (spacing 1.05 x
    the largest diameter) in a cubic box of rigid frictionless walls, no gravity, friction
    ``friction_consolidation``; the six walls are servoed (``dem.updaters.WallServo``) to ``confining``: first
    with a fast gain (the specimen closes up), then -- a new simulation from the same positions and velocities, the
    frictionless contacts have no history -- with the test's gain until the boundary stresses are within 1% and the
    unbalanced force ratio below 1e-3. kn = kn_over_r r_mean, kt = kt_over_r r_mean; walls rigid (kn_wall = 2 kn);
    dt = ``dt_fraction`` x the engine's critical step with the shear friction; strain rate from the target
    inertial number ``I = rate d sqrt(rho / p)``.

    Returns
    -------
    dict
        The specimen parameters and the consolidation record (steps, void ratio, coordination, seconds).
    """
    import dem

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    r = r_mean * rng.uniform(1 - spread, 1 + spread, n)
    kn, kt = kn_over_r * r_mean, kt_over_r * r_mean
    side = int(math.ceil(n ** (1.0 / 3.0)))
    s = 1.05 * 2.0 * r.max()
    idx = np.array([(i, j, k) for k in range(side) for j in range(side) for i in range(side)][:n], float)
    x = (idx + 0.5) * s + rng.uniform(-0.02, 0.02, (n, 3)) * s
    lo, hi = np.zeros(3), np.full(3, side * s)
    d = 2.0 * r_mean
    params = {"radii": r, "density": density, "kn": kn, "kt": kt, "kn_wall": 2 * kn, "kt_wall": 2 * kt,
              "friction": friction, "friction_wall": 0.0, "damping": damping, "restitution": 1.0,
              "confining": confining, "max_strain": max_strain,
              "strain_rate": inertial / (d * math.sqrt(density / confining))}
    spec = dict(params, positions=x, box_lo=lo, box_hi=hi, gravity=np.zeros(3), dt=1e-12)
    # the critical step of the shear (frictional: the tangential springs and the rotations count)
    sim, box = build_sim(spec, threads)
    dtc = sim.critical_time_step()["dt_critical"]
    dt = float("%.2g" % (dt_fraction * dtc))
    spec["friction"] = friction_consolidation
    params["dt"] = spec["dt"] = dt
    sim, box = build_sim(spec, threads)
    gain, vmax = servo_defaults(spec)
    # phase A: close the loose lattice fast (the wall speed at zero stress is 2e-3 d per step)
    fast_v = 2e-3 * d / dt
    sim.add_updater(dem.WallServo(box, confining, gain=fast_v / confining, max_velocity=fast_v))
    steps_a = 0
    while steps_a < max_steps:
        sim.run(500, progress=False)
        steps_a += 500
        _, st = box_state(sim, box)
        if np.min(st) >= 0.9 * confining:
            break
    # phase B: a new simulation from this state (frictionless contacts carry no history) with the test's servo
    pts = sim.wall_points
    spec["box_lo"] = np.array([pts[box[2 * a], a] for a in range(3)])
    spec["box_hi"] = np.array([pts[box[2 * a + 1], a] for a in range(3)])
    spec["positions"] = sim.positions
    v, w = sim.velocities, sim.angular_velocities
    sim, box = build_sim(spec, threads)
    sim.set_velocities(v, w)
    sim.add_updater(dem.WallServo(box, confining, gain=gain, max_velocity=vmax))
    steps_b, converged = 0, False
    while steps_b < max_steps:
        sim.run(200, progress=False)
        steps_b += 200
        _, st = box_state(sim, box)
        if np.all(np.abs(st - confining) <= 0.01 * confining) and unbalanced_force(sim) < 1e-3:
            converged = True
            break
    if not converged:
        raise RuntimeError(f"the specimen did not converge in {max_steps} steps (stresses {st}, unbalanced "
                           f"{unbalanced_force(sim):.3g})")
    vs = float(np.sum(4.0 / 3.0 * np.pi * r ** 3))
    row = measure_row(sim, box, {"H": 1.0, "V": 1.0}, vs)
    tri = _triaxial_module()
    if tri is not None:
        tri.save_specimen(sim, path, confining, params["strain_rate"], max_strain, friction=friction)
        writer = "dem.triaxial.save_specimen"
    else:
        save_specimen_plain(path, sim, box, params)
        writer = "save_specimen_plain"

    rec = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items() if k != "radii"}
    rec.update({"n": n, "seed": seed, "r_mean": r_mean, "spread": spread, "kn_over_r": kn_over_r,
                "kt_over_r": kt_over_r, "friction_consolidation": friction_consolidation, "dt_critical": dtc,
                "inertial_target": inertial, "consolidation_steps": steps_a + steps_b,
                "void_ratio": row["void_ratio"], "coordination": row["coordination"],
                "boundary_stress": [row["sxx"], row["syy"], row["szz"]],
                "seconds": time.perf_counter() - t0, "writer": writer})
    return rec


def servo_defaults(spec, every=1):
    """(gain, vmax) of the servo, the formula of ``default_servo`` in ``scripts/triaxial_yade.py`` (both codes are
    given these values): ``gain = d^2 / (kn_wall dt every)``, ``vmax = max(20 rate L, 1e-5 d / dt)``."""
    d = 2.0 * float(np.mean(spec["radii"]))
    gain = d * d / (float(spec["kn_wall"]) * float(spec["dt"]) * every)
    length = float(np.max(np.asarray(spec["box_hi"]) - np.asarray(spec["box_lo"])))
    vmax = max(20.0 * abs(float(spec["strain_rate"])) * length, 1e-5 * d / float(spec["dt"]))
    return gain, vmax


# --------------------------------------------------------------------------------------------------- dem side
def _end_updater(sim, upd, step):
    """Stop a registered compiled updater at ``step`` and free its walls for the next one (the trigger row is
    in the simulation's compiled table, which the engine reads in place)."""
    a, b = upd._rows
    sim._upd["trig"][a:b, 3] = int(step)
    for w in upd._driven_walls():
        sim._driven_by.pop(w, None)


def run_dem(spec_path, out_dir, gain, vmax, servo_every=1, log_every=500, log_dense=0, check_every=200, hold_min=0,
            hold_max=50000, tol=0.01, unbalanced=1e-3, strain=None, strain_rate=None, threads=1):
    """The test in ``dem`` on the specimen file with the plain engine API (the same stages as
    :func:`run_dem_triaxial` and as the YADE script, step for step: the hold checked every ``check_every`` steps):
    log rows (list of dict) and timings (dict)."""
    import dem

    t_start = time.perf_counter()
    spec = load_spec(spec_path)
    sim, box = build_sim(spec, threads)
    loader = "plain engine API (build_sim, WallServo, StrainRate)"
    confining = float(spec["confining"])
    rate = float(spec["strain_rate"]) if strain_rate is None else float(strain_rate)
    max_strain = float(spec["max_strain"]) if strain is None else float(strain)
    dt = float(spec["dt"])
    vs = float(np.sum(4.0 / 3.0 * np.pi * np.asarray(spec["radii"], float) ** 3))
    lateral = sim.add_updater(dem.WallServo(box[:4], confining, gain=gain, max_velocity=vmax, every=servo_every))
    axial = sim.add_updater(dem.WallServo(box[4:6], confining, gain=gain, max_velocity=vmax, every=servo_every))
    gaps, _ = box_state(sim, box)
    ref = {"H": gaps[2], "V": float(np.prod(gaps))}
    rows = []
    eng = {"t": 0.0}

    def run(nsteps):
        t = time.perf_counter()
        sim.run(int(nsteps), progress=False)
        eng["t"] += time.perf_counter() - t

    def log(stage):
        m = measure_row(sim, box, ref, vs)
        m.update({"stage": stage, "step": int(sim.step), "time": float(sim.time),
                  "wall_s": time.perf_counter() - t_start})
        rows.append(m)
        return m

    # hold
    t0, c0 = time.perf_counter(), time.process_time()
    run(1)
    log("hold")
    converged = False
    while sim.step < hold_max:
        nsteps = min(check_every - sim.step % check_every, hold_max - sim.step)
        run(nsteps)
        if sim.step % log_every < nsteps:
            log("hold")
        _, st = box_state(sim, box)
        if sim.step >= hold_min and np.all(np.abs(st - confining) <= tol * confining) and \
                unbalanced_force(sim) < unbalanced:
            converged = True
            break
    if rows[-1]["step"] != sim.step:
        log("hold")
    hold = {"steps": int(sim.step), "converged": converged, "seconds": time.perf_counter() - t0,
            "cpu_seconds": time.process_time() - c0, "engine_seconds": eng["t"], "final": rows[-1]}
    # shear: the z servo ends now, the z walls follow the strain rate from this step on
    step0 = int(sim.step)
    _end_updater(sim, axial, step0)
    sim.add_updater(dem.StrainRate(box, -abs(rate), axis=2, every=1, start=step0))
    gaps, _ = box_state(sim, box)
    ref["H"], ref["V"] = gaps[2], float(np.prod(gaps))
    t0, c0 = time.perf_counter(), time.process_time()
    eng["t"] = 0.0
    log("shear")
    total = int(math.ceil(max_strain / (abs(rate) * dt)))
    done = 0
    while done < total:
        every = log_dense if 0 < log_dense < log_every and done < log_every else log_every
        nsteps = min(every - (int(sim.step) - step0) % every, total - done)
        run(nsteps)
        done += nsteps
        log("shear")
    shear = {"steps": done, "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
             "engine_seconds": eng["t"], "final": rows[-1]}
    os.makedirs(out_dir, exist_ok=True)
    _write_csv(os.path.join(out_dir, "log.csv"), rows)
    del lateral
    return rows, {"code": f"dem (this repository), {threads} thread(s)", "loader": loader, "threads": threads,
                  "hold": hold, "shear": shear, "wall_seconds": time.perf_counter() - t_start, "gain": gain,
                  "vmax": vmax, "servo_every": servo_every, "strain_rate": rate, "max_strain": max_strain}


def run_dem_triaxial(spec_path, out_dir, gain, vmax, log_every=100, strain=None, strain_rate=None, threads=1,
                     tol=0.01, unbalanced=1e-3, hold_max=50000):
    """The test in ``dem`` through ``dem.triaxial``: ``load_specimen``, ``consolidate`` (the hold: the six walls
    servoed at the confining stress with the specimen's friction) and ``shear``, with the servo gain ``gain`` and
    the wall speed caps set to ``vmax`` (``consolidation_max_strain_rate`` / ``lateral_max_strain_rate`` are the
    pair strain rates ``2 vmax / L``). Rows are collected from the stages' progress callbacks (every
    ``log_every`` steps; the hold's stop criterion is checked there too) and converted to :data:`COLUMNS`
    (``p``, ``q`` from the wall stresses, ``p_lw``, ``q_lw`` the Love-Weber values of ``dem.measure``)."""
    import dem.triaxial as tri

    t_start = time.perf_counter()
    spec = load_spec(spec_path)
    sim = tri.load_specimen(spec_path, threads=threads)
    box = list(sim.walls.boxes[0]["walls"])
    gaps, _ = box_state(sim, box)
    r = np.asarray(spec["radii"], float)
    rate = float(spec["strain_rate"]) if strain_rate is None else float(strain_rate)
    max_strain = float(spec["max_strain"]) if strain is None else float(strain)
    cfg = tri.TriaxialConfig(
        n=len(r), confining=float(spec["confining"]), strain=max_strain, strain_rate=rate, dt=float(spec["dt"]),
        friction_consolidation=float(spec["friction"]), friction_shear=float(spec["friction"]),
        friction_wall=float(spec["friction_wall"]), damping=float(spec["damping"]), log_every=int(log_every),
        checkpoint_every=10 ** 9, threads=threads, stress_tolerance=tol, unbalanced_tolerance=unbalanced,
        consolidation_max_steps=hold_max, consolidation_max_strain_rate=2.0 * vmax / float(np.mean(gaps)),
        lateral_max_strain_rate=2.0 * vmax / float(np.mean(gaps[:2])), servo_gain=float(gain))
    vs = float(np.sum(4.0 / 3.0 * np.pi * r ** 3))
    info = {"solid_volume": vs, "d_mean": 2.0 * float(np.mean(r)), "d_min": 2.0 * float(np.min(r)),
            "density": float(spec["density"]), "kn_wall": float(spec["kn_wall"]), "kn": float(spec["kn"])}
    rows = []

    def convert(row, stage):
        wall = np.array([row["wall_xx"], row["wall_yy"], row["wall_zz"]])
        return {"stage": stage, "step": int(row["step"]), "time": float(row["time"]), "eps_z": row["eps_z"],
                "eps_v": row["eps_v"], "p": float(np.mean(wall)), "q": q_of(np.diag(wall)),
                "coordination": row["coordination"], "mean_normal_force": row["mean_normal_force"],
                "void_ratio": row["void_ratio"], "sxx": wall[0], "syy": wall[1], "szz": wall[2], "p_lw": row["p"],
                "q_lw": row["q"], "unbalanced": row["unbalanced_force"], "n_contacts": int(row["n_contacts"]),
                "wall_s": time.perf_counter() - t_start}

    def collector(stage):
        def cb(ev):
            if ev.get("row") is not None:
                rows.append(convert(ev["row"], stage))
        return cb

    t0, c0 = time.perf_counter(), time.process_time()
    sim, hres = tri.consolidate(sim, cfg, info, progress=collector("hold"))
    hold = {"steps": int(hres["steps"]), "converged": bool(hres["converged"]), "seconds": time.perf_counter() - t0,
            "cpu_seconds": time.process_time() - c0, "final": rows[-1] if rows else None}
    t0, c0 = time.perf_counter(), time.process_time()
    n_before = len(rows)
    sim, sres = tri.shear(sim, cfg, info, progress=collector("shear"))
    shear_s, shear_cpu = time.perf_counter() - t0, time.process_time() - c0
    # the eps = 0 row of the shear (the stage logs from its first log step on): the hold stops at a logged step
    # and the shear starts from that very state, so it is the hold's last row
    if hold["final"] is not None:
        z = dict(hold["final"], stage="shear", eps_z=0.0, eps_v=0.0)
        rows.insert(n_before, z)
    # the cost of the logging inside the stage: one dem.measure.measure call timed on the final state
    from dem.measure import measure
    tm = time.perf_counter()
    for _ in range(5):
        measure(sim, strain_rate=rate, mean_diameter=info["d_mean"])
    per_row = (time.perf_counter() - tm) / 5
    n_shear_rows = len(rows) - n_before - 1
    shear = {"steps": int(sres["steps"]), "seconds": shear_s, "cpu_seconds": shear_cpu,
             "engine_seconds": shear_s - n_shear_rows * per_row, "engine_seconds_note":
             "stage wall time minus the logged rows x one dem.measure.measure call timed after the run",
             "final": rows[-1]}
    os.makedirs(out_dir, exist_ok=True)
    _write_csv(os.path.join(out_dir, "log.csv"), rows)
    return rows, {"code": f"dem (this repository), {threads} thread(s)", "loader": "dem.triaxial (load_specimen, "
                  "consolidate, shear)", "threads": threads, "hold": hold, "shear": shear,
                  "wall_seconds": time.perf_counter() - t_start, "gain": gain, "vmax": vmax, "servo_every": 1,
                  "strain_rate": rate, "max_strain": max_strain, "log_every": log_every}


def _write_csv(path, rows):
    lines = [",".join(COLUMNS)]
    for r in rows:
        lines.append(",".join(str(r[c]) for c in COLUMNS))
    atomic_write_text(path, "\n".join(lines) + "\n")


# -------------------------------------------------------------------------------------------------- YADE side
def yade_exe():
    return shutil.which("yade")


def run_yade(spec_path, out_dir, gain, vmax, servo_every=1, log_every=500, log_dense=0, check_every=200,
             hold_min=0, hold_max=50000, tol=0.01, unbalanced=1e-3, strain=None, strain_rate=None, threads=1,
             timeout=7200):
    """The test in YADE (``scripts/triaxial_yade.py`` in a subprocess): log rows and its result dict."""
    exe = yade_exe()
    if exe is None:
        raise RuntimeError("yade not found (Debian package yade)")
    os.makedirs(out_dir, exist_ok=True)
    cmd = [exe, "-n", "-x", "-j", str(threads), YADE_SCRIPT, os.path.abspath(spec_path), os.path.abspath(out_dir),
           "--gain", repr(float(gain)), "--vmax", repr(float(vmax)), "--servo-every", str(servo_every),
           "--log-every", str(log_every), "--log-dense", str(log_dense), "--check-every", str(check_every),
           "--hold-min", str(hold_min), "--hold-max", str(hold_max), "--tol", repr(tol),
           "--unbalanced", repr(unbalanced)]
    if strain is not None:
        cmd += ["--strain", repr(float(strain))]
    if strain_rate is not None:
        cmd += ["--strain-rate", repr(float(strain_rate))]
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = str(threads)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=out_dir, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    rpath = os.path.join(out_dir, "result.json")
    if res.returncode != 0 or not os.path.exists(rpath):
        raise RuntimeError(f"yade failed ({res.returncode}): {res.stdout[-2000:]} {res.stderr[-3000:]}")
    with open(rpath) as fh:
        out = json.load(fh)
    rows = []
    with open(os.path.join(out_dir, "log.csv"), newline="") as fh:
        for r in csv.DictReader(fh):
            rows.append({k: (v if k == "stage" else float(v)) for k, v in r.items()})
    out["process_seconds"] = wall
    out["command"] = " ".join(cmd)
    out["code"] = f"YADE {out.get('version', '?')}, {out.get('threads', threads)} thread(s)"
    return rows, out


# ---------------------------------------------------------------------------------------------- comparison
def curves(rows):
    """eps_z, q/p, eps_v, p, q arrays of the shear rows."""
    sh = [r for r in rows if r["stage"] == "shear"]
    ez = np.array([r["eps_z"] for r in sh])
    p = np.array([r["p"] for r in sh])
    q = np.array([r["q"] for r in sh])
    ev = np.array([r["eps_v"] for r in sh])
    return {"eps_z": ez, "qp": q / p, "eps_v": ev, "p": p, "q": q,
            "coordination": np.array([r["coordination"] for r in sh]),
            "mean_normal_force": np.array([r["mean_normal_force"] for r in sh])}


def stiffness(c, eps_max=1e-3):
    """Slope of q against eps_z (Pa) over 0 <= eps_z <= eps_max (least squares; NaN with < 3 points)."""
    sel = (c["eps_z"] >= 0) & (c["eps_z"] <= eps_max * (1 + 1e-9))
    if np.count_nonzero(sel) < 3:
        return math.nan
    return float(np.polyfit(c["eps_z"][sel], c["q"][sel], 1)[0])


def summary(rows, end_window=0.25, eps_stiff=1e-3):
    """Peak q/p, end (critical-state) q/p, final eps_v and the first-loading stiffness of one code's log."""
    c = curves(rows)
    emax = float(c["eps_z"].max())
    end = c["eps_z"] >= (1 - end_window) * emax
    ipk = int(np.argmax(c["qp"]))
    return {"peak_qp": float(c["qp"][ipk]), "eps_z_at_peak": float(c["eps_z"][ipk]),
            "end_qp": float(np.mean(c["qp"][end])), "eps_v_end": float(c["eps_v"][-1]),
            "eps_v_min": float(c["eps_v"].min()), "eps_z_end": emax, "stiffness_q": stiffness(c, eps_stiff),
            "coordination_end": float(np.mean(c["coordination"][end])),
            "mean_normal_force_end": float(np.mean(c["mean_normal_force"][end])), "end_window": end_window}


def compare(rows_dem, rows_yade, end_window=0.25, eps_stiff=1e-3):
    """Summaries of both codes, their relative differences and the issue's pass/fail per quantity."""
    a, b = summary(rows_dem, end_window, eps_stiff), summary(rows_yade, end_window, eps_stiff)
    ca, cb = curves(rows_dem), curves(rows_yade)
    grid = np.linspace(0.0, min(ca["eps_z"].max(), cb["eps_z"].max()), 200)
    eva = np.interp(grid, ca["eps_z"], ca["eps_v"])
    evb = np.interp(grid, cb["eps_z"], cb["eps_v"])
    qpa = np.interp(grid, ca["eps_z"], ca["qp"])
    qpb = np.interp(grid, cb["eps_z"], cb["qp"])
    ref_ev = abs(b["eps_v_end"]) if b["eps_v_end"] != 0 else math.nan
    d = {"peak_qp": (a["peak_qp"] - b["peak_qp"]) / b["peak_qp"],
         "end_qp": (a["end_qp"] - b["end_qp"]) / b["end_qp"],
         "eps_v_end": (a["eps_v_end"] - b["eps_v_end"]) / ref_ev,
         "eps_v_curve_max": float(np.max(np.abs(eva - evb))) / ref_ev,
         "qp_curve_rms": float(np.sqrt(np.mean((qpa - qpb) ** 2))) / b["end_qp"],
         "stiffness_q": (a["stiffness_q"] - b["stiffness_q"]) / b["stiffness_q"]}
    passed = {"peak_qp": abs(d["peak_qp"]) <= 0.05, "end_qp": abs(d["end_qp"]) <= 0.05,
              "eps_v": abs(d["eps_v_curve_max"]) <= 0.10}
    return {"dem": a, "yade": b, "relative_difference": d, "targets": {"peak_qp": 0.05, "end_qp": 0.05,
                                                                       "eps_v_curve_of_final": 0.10},
            "within_target": passed}


_KEYS = ("peak_qp", "end_qp", "eps_v_end", "stiffness_q", "coordination_end", "mean_normal_force_end")


def ensemble(runs_dem, runs_yade, end_window=0.25, eps_stiff=1e-3):
    """Replica statistics of both codes: per quantity the values, mean, SD and standard error of each code, the
    relative difference of the means with its standard error, and the largest difference of the mean eps_v
    curves over the mean final eps_v of YADE; ``within_target`` on the means (issue 11: q/p 5%, eps_v 10%)."""
    sd = [summary(r, end_window, eps_stiff) for r in runs_dem]
    sy = [summary(r, end_window, eps_stiff) for r in runs_yade]
    out = {"n_replicas": len(sd), "quantities": {}}
    for k in _KEYS:
        a = np.array([x[k] for x in sd])
        b = np.array([x[k] for x in sy])
        ma, mb = float(np.mean(a)), float(np.mean(b))
        sa = float(np.std(a, ddof=1)) if len(a) > 1 else math.nan
        sb = float(np.std(b, ddof=1)) if len(b) > 1 else math.nan
        ea, eb = sa / math.sqrt(len(a)), sb / math.sqrt(len(b))
        out["quantities"][k] = {"dem": a.tolist(), "yade": b.tolist(), "dem_mean": ma, "yade_mean": mb,
                                "dem_sd": sa, "yade_sd": sb, "dem_se": ea, "yade_se": eb,
                                "relative_difference": (ma - mb) / abs(mb),
                                "relative_difference_se": math.hypot(ea, eb) / abs(mb)}
    emax = min(min(curves(r)["eps_z"].max() for r in runs_dem), min(curves(r)["eps_z"].max() for r in runs_yade))
    grid = np.linspace(0.0, emax, 200)

    def mean_curve(runs, key):
        return np.mean([np.interp(grid, curves(r)["eps_z"], curves(r)[key]) for r in runs], axis=0)

    eva, evb = mean_curve(runs_dem, "eps_v"), mean_curve(runs_yade, "eps_v")
    out["eps_v_curve_max"] = float(np.max(np.abs(eva - evb)) / abs(evb[-1]))
    q = out["quantities"]
    out["within_target"] = {"peak_qp": abs(q["peak_qp"]["relative_difference"]) <= 0.05,
                            "end_qp": abs(q["end_qp"]["relative_difference"]) <= 0.05,
                            "eps_v": out["eps_v_curve_max"] <= 0.10}
    return out


def plot(rows_dem, rows_yade, path, title="", rows_perturbed=None, replicas=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(curves(rows_dem), "dem", "-"), (curves(rows_yade), "YADE", "--")]
    if rows_perturbed:
        runs.append((curves(rows_perturbed), "dem, positions moved by 1e-9 d", ":"))
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    if replicas:
        # every replica thin, the replica means thick
        for code, col, st in (("dem", "C0", "-"), ("yade", "C1", "--")):
            cs = [curves(r) for r in replicas[code]]
            for c in cs:
                ax[0].plot(c["eps_z"], c["qp"], st, color=col, lw=0.6, alpha=0.45)
                ax[1].plot(c["eps_z"], c["eps_v"], st, color=col, lw=0.6, alpha=0.45)
            grid = np.linspace(0.0, min(c["eps_z"].max() for c in cs), 300)
            for j, key in enumerate(("qp", "eps_v")):
                m = np.mean([np.interp(grid, c["eps_z"], c[key]) for c in cs], axis=0)
                ax[j].plot(grid, m, st, color=col, lw=2.0,
                           label=f"{'dem' if code == 'dem' else 'YADE'}, mean of {len(cs)} replicas")
        runs = []
    for c, lab, st in runs:
        ax[0].plot(c["eps_z"], c["qp"], st, label=lab)
        ax[1].plot(c["eps_z"], c["eps_v"], st, label=lab)
    ax[0].set_xlabel("eps_z = ln(H0/H)")
    ax[0].set_ylabel("q / p")
    ax[1].set_xlabel("eps_z = ln(H0/H)")
    ax[1].set_ylabel("eps_v = ln(V0/V) (contraction > 0)")
    for a_ in ax:
        a_.grid(alpha=0.3)
        a_.legend()
    fig.suptitle(title)
    fig.tight_layout()
    tmp = str(path) + ".part.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def inertial_numbers(res):
    """Largest inertial number ``I = rate d_mean sqrt(rho / p)`` over the shear rows of each code's log."""
    sp = res["specimen"]
    d = 2.0 * sp["r_mean"]
    out = {}
    for k, rows in res["logs"].items():
        pmin = min(r["p"] for r in rows if r["stage"] == "shear")
        out[k] = sp["strain_rate"] * d * math.sqrt(sp["density"] / pmin)
    return out


def markdown(res):
    sp = res["specimen"]
    inum = inertial_numbers(res)
    prep = "" if sp.get("friction_consolidation") is None else (
        f" uniform, lattice closed by servo walls with friction {sp['friction_consolidation']:g}")
    cmp_ = res["comparison"]
    a, b, d = cmp_["dem"], cmp_["yade"], cmp_["relative_difference"]
    ok = cmp_["within_target"]
    lines = ["# Triaxial compression side by side: dem and YADE", "",
             f"`scripts/triaxial_yade_compare.py`: one specimen of {sp['n']} spheres (radius "
             f"{sp['r_mean'] * 1e3:.3g} mm +-{sp['spread'] * 100:.0f}%{prep}, consolidated to "
             f"{sp['confining'] / 1e3:g} kPa: e = {sp['void_ratio']:.3f}, Z = {sp['coordination']:.2f}; written by "
             f"{sp['writer']}), read by both codes. Linear law kn = "
             f"{sp['kn']:.4g} N/m (kn/r = {sp['kn_over_r'] / 1e6:g} MPa), kt = {sp['kt']:.4g} N/m, walls "
             f"{sp['kn_wall']:.4g} / {sp['kt_wall']:.4g} N/m, friction {sp['friction']} (walls "
             f"{sp['friction_wall']}), local damping {sp['damping']}, density {sp['density']:.4g} kg/m^3, dt "
             f"{sp['dt']:.3g} s ({sp['dt'] / sp['dt_critical']:.2f} x dem's critical step with friction), no "
             f"gravity. Hold at "
             f"the confining stress (1% and unbalanced < 1e-3), then shear at {sp['strain_rate']:.3g} 1/s (inertial "
             f"number {sp['inertial_target']:.1e}) to eps_z = {res['max_strain']:g} with the lateral walls "
             f"servoed (the same servo law, gain {res['gain']:.3g} m/(s Pa), vmax {res['vmax']:.3g} m/s, every "
             f"{res['servo_every']} step(s), in both codes); largest inertial number in shear "
             f"{max(inum.values()):.1e}. Boundary-stress p and q. One thread each, each run once "
             f"on a shared 2-core machine.", ""]
    fmt = lambda v: "%.4g" % v  # noqa: E731
    ens = res.get("ensemble")
    if ens:
        nrep = ens["n_replicas"]
        lines.append(f"**Replica means** ({nrep} replicas per code: the specimen and {nrep - 1} "
                     f"cop{'y' if nrep == 2 else 'ies'} of it with every grain moved by a random "
                     f"{res['replicas'][1]['displacement_over_d']:g} d, the same files in both codes; mean +- "
                     f"standard error, spread = SD / mean over the replicas of one code). After the peak the "
                     f"test is chaotic (stick-slip events and strain localisation in a small specimen): runs "
                     f"of one code on specimens 1e-9 d apart differ as much as the two codes do, so the codes "
                     f"are compared on the replica means.\n")
        names = {"peak_qp": "peak q/p", "end_qp": "q/p at the end (critical state, mean over the last 25% of "
                 "strain)", "eps_v_end": "eps_v at the end", "stiffness_q": "first-loading stiffness dq/deps_z "
                 "to 0.1% (MPa)", "coordination_end": "coordination at the end",
                 "mean_normal_force_end": "mean normal force at the end (N)"}
        target = {"peak_qp": ("5%", ens["within_target"]["peak_qp"]), "end_qp": ("5%", ens["within_target"]["end_qp"])}
        erows = []
        for k, q in ens["quantities"].items():
            sc = 1e-6 if k == "stiffness_q" else 1.0
            t_, w_ = target.get(k, ("", None))
            erows.append([names[k], "%.4g +- %.2g" % (q["dem_mean"] * sc, q["dem_se"] * sc),
                          "%.4g +- %.2g" % (q["yade_mean"] * sc, q["yade_se"] * sc),
                          "%+.2f%% +- %.2f%%" % (100 * q["relative_difference"], 100 * q["relative_difference_se"]),
                          "%.1f%% / %.1f%%" % (100 * q["dem_sd"] / abs(q["dem_mean"]),
                                               100 * q["yade_sd"] / abs(q["yade_mean"])),
                          t_, "" if w_ is None else ("yes" if w_ else "no")])
        erows.append(["eps_v curves (means), largest difference", "", "",
                      "%.2f%% of final" % (100 * ens["eps_v_curve_max"]), "", "10%",
                      "yes" if ens["within_target"]["eps_v"] else "no"])
        lines.append(md_table(["quantity", "dem", "YADE", "dem vs YADE", "spread dem / YADE", "target", "within"],
                              erows))
        lines.append(md_table(["replica", "peak q/p dem / YADE", "end q/p dem / YADE", "eps_v end dem / YADE",
                               "dem shear s", "YADE shear s"],
                              [[str(i), "%.4f / %.4f" % (r["comparison"]["dem"]["peak_qp"],
                                                         r["comparison"]["yade"]["peak_qp"]),
                                "%.4f / %.4f" % (r["comparison"]["dem"]["end_qp"], r["comparison"]["yade"]["end_qp"]),
                                "%.4f / %.4f" % (r["comparison"]["dem"]["eps_v_end"],
                                                 r["comparison"]["yade"]["eps_v_end"]),
                                "%.1f" % r["dem_seconds"], "%.1f" % r["yade_seconds"]]
                               for i, r in enumerate(res["replicas"])]))
        md_ = float(np.median([r["dem_seconds"] for r in res["replicas"]]))
        my_ = float(np.median([r["yade_seconds"] for r in res["replicas"]]))
        steps = res["timing"]["dem"]["shear"]["steps"]
        lines.append(f"Shear wall time, median over the replicas (logging included, one thread each, the codes run "
                     f"one after the other): dem {md_:.1f} s ({sp['n'] * steps / md_:.3g} particle-steps/s), YADE "
                     f"{my_:.1f} s ({sp['n'] * steps / my_:.3g} particle-steps/s): YADE / dem = {my_ / md_:.2f}.\n")
        lines.append("**Replica 0 alone** (the specimen as written):\n")
    rows = [["peak q/p", fmt(a["peak_qp"]), fmt(b["peak_qp"]), "%+.2f%%" % (100 * d["peak_qp"]), "5%",
             "yes" if ok["peak_qp"] else "no"],
            [f"q/p at the end (mean over the last {100 * a['end_window']:.0f}% of strain)", fmt(a["end_qp"]),
             fmt(b["end_qp"]), "%+.2f%%" % (100 * d["end_qp"]), "5%", "yes" if ok["end_qp"] else "no"],
            ["eps_v at the end", fmt(a["eps_v_end"]), fmt(b["eps_v_end"]),
             "%+.2f%% of final" % (100 * d["eps_v_end"]), "", ""],
            ["eps_v curve, largest difference", "", "", "%.2f%% of final" % (100 * d["eps_v_curve_max"]), "10%",
             "yes" if ok["eps_v"] else "no"],
            ["eps_z at peak", fmt(a["eps_z_at_peak"]), fmt(b["eps_z_at_peak"]), "", "", ""],
            ["first-loading stiffness dq/deps_z to 0.1% (MPa)", fmt(a["stiffness_q"] / 1e6),
             fmt(b["stiffness_q"] / 1e6), "%+.2f%%" % (100 * d["stiffness_q"]), "", ""],
            ["coordination at the end", fmt(a["coordination_end"]), fmt(b["coordination_end"]), "", "", ""],
            ["mean normal force at the end (N)", fmt(a["mean_normal_force_end"]),
             fmt(b["mean_normal_force_end"]), "", "", ""]]
    pert = res.get("perturbed")
    header = ["quantity", "dem", "YADE", "dem vs YADE", "target", "within"]
    if pert:
        pd_, pa = pert["comparison"]["relative_difference"], pert["comparison"]["dem"]
        header += ["dem, moved 1e-9 d", "moved vs dem"]
        extra = [[fmt(pa["peak_qp"]), "%+.2f%%" % (100 * pd_["peak_qp"])],
                 [fmt(pa["end_qp"]), "%+.2f%%" % (100 * pd_["end_qp"])],
                 [fmt(pa["eps_v_end"]), "%+.2f%% of final" % (100 * pd_["eps_v_end"])],
                 ["", "%.2f%% of final" % (100 * pd_["eps_v_curve_max"])],
                 [fmt(pa["eps_z_at_peak"]), ""],
                 [fmt(pa["stiffness_q"] / 1e6), "%+.2f%%" % (100 * pd_["stiffness_q"])],
                 [fmt(pa["coordination_end"]), ""], [fmt(pa["mean_normal_force_end"]), ""]]
        rows = [r + e for r, e in zip(rows, extra)]
    lines.append(md_table(header, rows))
    t = res["timing"]
    lines.append(md_table(["code", "hold steps", "hold converged", "hold wall s", "shear steps", "shear wall s",
                           "shear engine s", "particle-steps / s (shear engine)"],
                          [[t[k]["code"], t[k]["hold"]["steps"], t[k]["hold"]["converged"],
                            "%.1f" % t[k]["hold"]["seconds"], t[k]["shear"]["steps"],
                            "%.1f" % t[k]["shear"]["seconds"], "%.1f" % t[k]["shear"]["engine_seconds"],
                            "%.3g" % (sp["n"] * t[k]["shear"]["steps"] / t[k]["shear"]["engine_seconds"])]
                           for k in ("dem", "yade")]))
    if pert:
        lines.append("The control run (dem, every grain moved by a random 1e-9 d before the test) shows how far two "
                     "runs of one code drift apart: up to the peak the curves coincide, after it the test is "
                     "chaotic (stick-slip events and strain localisation in a small specimen), so the post-peak "
                     "dem-YADE differences are to be read against the control's.\n")
    pipe = res.get("pipeline", "plain engine API")
    if pipe == "dem.triaxial":
        note = (f"dem side: `dem.triaxial` (`load_specimen`, `consolidate` as the hold, `shear`; rows of "
                f"`dem.measure` every {res['timing']['dem'].get('log_every', '?')} steps, its engine seconds = "
                f"stage time minus the rows x one timed `measure` call). YADE's engine seconds exclude its logging "
                f"(a Python pass over the interactions every {res['log_every']} steps).")
    else:
        note = ("dem side: the plain engine API (`WallServo`, `StrainRate`). Engine seconds exclude the logging (a "
                f"Python pass over the contacts every {res['log_every']} steps in both codes).")
    lines.append(note + " Curves: `triaxial_yade.png`.\n")
    return "\n".join(lines)


def describe_specimen(path, writer):
    """The record of a specimen file made elsewhere (sizes, constants, void ratio and coordination as read)."""
    sp = load_spec(path)
    r = np.asarray(sp["radii"], float)
    rec = {k: float(sp[k]) for k in sp if sp[k].ndim == 0}
    rm = float(np.mean(r))
    sim, box = build_sim(sp)
    dtc = sim.critical_time_step()["dt_critical"]
    sim.run(1, progress=False)    # one force evaluation: the wall stresses
    row = measure_row(sim, box, {"H": 1.0, "V": 1.0}, float(np.sum(4.0 / 3.0 * np.pi * r ** 3)))
    rec.update({"n": len(r), "writer": writer, "r_mean": rm, "spread": float((r.max() - r.min()) / (2 * rm)),
                "kn_over_r": rec["kn"] / rm, "kt_over_r": rec["kt"] / rm, "friction_consolidation": None,
                "dt_critical": dtc,
                "inertial_target": rec["strain_rate"] * 2 * rm * math.sqrt(rec["density"] / rec["confining"]),
                "void_ratio": row["void_ratio"], "coordination": row["coordination"],
                "boundary_stress": [row["sxx"], row["syy"], row["szz"]]})
    return rec


def perturb_specimen(src, dst, amount, seed=0):
    """Copy the specimen ``src`` to ``dst`` with every position moved by a random vector of length ``amount`` x
    the mean diameter (the sensitivity control run)."""
    sp = load_spec(src)
    rng = np.random.default_rng(seed)
    u = rng.normal(size=sp["positions"].shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sp["positions"] = sp["positions"] + amount * 2.0 * float(np.mean(sp["radii"])) * u
    tmp = str(dst) + ".part.npz"
    np.savez(tmp, **sp)
    os.replace(tmp, dst)


def run_compare(n=1000, strain=0.4, inertial=4e-4, seed=1, log_every=500, threads=1, work=None, keep=None,
                specimen=None, perturb=1e-9, replicas=3, pipeline="auto", dem_log_every=100, **spec_kw):
    """Make (or read) the specimen, run both codes, compare. Returns the result dict (JSON-ready)."""
    tmp = tempfile.mkdtemp(prefix="triax_yade_") if work is None else work
    os.makedirs(tmp, exist_ok=True)
    try:
        spath = os.path.join(tmp, "specimen.npz")
        if specimen is None:
            rec = make_sphere_specimen(spath, n=n, seed=seed, inertial=inertial, max_strain=strain, threads=threads,
                                       **spec_kw)
        else:
            shutil.copy(specimen, spath)
            rec = describe_specimen(spath, writer=os.path.abspath(specimen))
        spec = load_spec(spath)
        gain, vmax = servo_defaults(spec)
        kw = dict(gain=gain, vmax=vmax, log_every=log_every, log_dense=max(1, log_every // 20), strain=strain,
                  threads=threads)
        use_tri = pipeline == "triaxial" or (pipeline == "auto" and _triaxial_module() is not None)
        if use_tri:
            # dem.triaxial logs (and checks the hold's criterion) every dem_log_every steps: YADE checks there too
            def run_ours(path, out):
                return run_dem_triaxial(path, out, gain, vmax, log_every=dem_log_every, strain=strain,
                                        threads=threads)
            ykw = dict(kw, check_every=dem_log_every, log_dense=dem_log_every)
        else:
            def run_ours(path, out):
                return run_dem(path, out, **kw)
            ykw = kw
        rows_d, t_d = run_ours(spath, os.path.join(tmp, "dem"))
        rows_y, t_y = run_yade(spath, os.path.join(tmp, "yade"), **ykw)
        out = {"specimen": rec, "max_strain": strain, "gain": gain, "vmax": vmax, "servo_every": 1,
               "pipeline": "dem.triaxial" if use_tri else "plain engine API",
               "log_every": log_every, "timing": {"dem": t_d, "yade": t_y},
               "comparison": compare(rows_d, rows_y), "machine": machine(),
               "logs": {"dem": rows_d, "yade": rows_y}}
        # replicas: the same specimen with every position moved by a random perturb x d (other seeds), in both
        # codes: the test is chaotic after the peak, so the codes are compared on replica means
        all_d, all_y = [rows_d], [rows_y]
        reps = [{"specimen": "specimen.npz", "displacement_over_d": 0.0, "seed": None,
                 "comparison": out["comparison"], "dem_seconds": t_d["shear"]["seconds"],
                 "yade_seconds": t_y["shear"]["seconds"]}]
        for k in range(1, int(replicas) if perturb else 1):
            ppath = os.path.join(tmp, f"specimen_r{k}.npz")
            perturb_specimen(spath, ppath, perturb, seed=seed + 1000 + k)
            rd, td = run_ours(ppath, os.path.join(tmp, f"dem_r{k}"))
            ry, ty = run_yade(ppath, os.path.join(tmp, f"yade_r{k}"), **ykw)
            all_d.append(rd)
            all_y.append(ry)
            reps.append({"specimen": os.path.basename(ppath), "displacement_over_d": perturb, "seed": seed + 1000 + k,
                         "comparison": compare(rd, ry), "dem_seconds": td["shear"]["seconds"],
                         "yade_seconds": ty["shear"]["seconds"]})
            out["logs"][f"dem_r{k}"] = rd
            out["logs"][f"yade_r{k}"] = ry
        out["replicas"] = reps
        if len(all_d) > 1:
            out["ensemble"] = ensemble(all_d, all_y)
        if keep:
            os.makedirs(keep, exist_ok=True)
            shutil.copy(spath, os.path.join(keep, "specimen.npz"))
        return out
    finally:
        if work is None:
            shutil.rmtree(tmp, ignore_errors=True)


def replica_logs(res):
    """{"dem": [rows of each replica], "yade": [...]} of a result with replicas, else None."""
    n = len(res.get("replicas", []))
    if n < 2:
        return None
    return {c: [res["logs"][c]] + [res["logs"][f"{c}_r{k}"] for k in range(1, n)] for c in ("dem", "yade")}


JSON_LOG_EVERY = 2000
JSON_COLUMNS = ("stage", "step", "eps_z", "eps_v", "p", "q", "coordination", "mean_normal_force", "void_ratio",
                "sxx", "syy", "szz")


def compact_log(rows, every):
    """The rows at multiples of ``every`` steps (every row to eps_z = 0.002 and each stage's last), the columns
    :data:`JSON_COLUMNS` rounded to 7 significant digits (for the JSON)."""
    out = []
    for k, r in enumerate(rows):
        last = k == len(rows) - 1 or rows[k + 1]["stage"] != r["stage"]
        if int(r["step"]) % every == 0 or r["eps_z"] <= 0.002 or last or k == 0:
            out.append({c: (r[c] if c == "stage" else float("%.7g" % r[c])) for c in JSON_COLUMNS if c in r})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--strain", type=float, default=0.4)
    ap.add_argument("--inertial", type=float, default=4e-4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=500)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--perturb", type=float, default=1e-9,
                    help="replicas move every position by this fraction of d (0: no replicas)")
    ap.add_argument("--replicas", type=int, default=3, help="runs per code (replica 0: the specimen as written)")
    ap.add_argument("--pipeline", choices=("auto", "triaxial", "plain"), default="auto",
                    help="dem side through dem.triaxial (auto: when it exists) or the plain engine API")
    ap.add_argument("--specimen", help="use this specimen .npz instead of building one")
    ap.add_argument("--work", help="keep the work directory (specimen, both logs) here")
    ap.add_argument("--quick", action="store_true", help="200 spheres to 2%% strain")
    ap.add_argument("--out", default=os.path.join(BENCH, "triaxial_yade"))
    ap.add_argument("--render", metavar="JSON", help="only rewrite the .md and .png of a result JSON")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    if a.render:
        with open(a.render) as fh:
            res = json.load(fh)
        plot(res["logs"]["dem"], res["logs"]["yade"], a.out + ".png", f"{res['specimen']['n']} spheres, dem vs YADE",
             res["logs"].get("dem_perturbed"), replica_logs(res))
        atomic_write_text(a.out + ".md", markdown(res))
        print(markdown(res))
        return 0
    n, strain = (200, 0.02) if a.quick else (a.n, a.strain)
    res = run_compare(n=n, strain=strain, inertial=a.inertial, seed=a.seed, log_every=a.log_every,
                      threads=a.threads, work=a.work, specimen=a.specimen, perturb=a.perturb,
                      replicas=a.replicas, pipeline=a.pipeline)
    plot(res["logs"]["dem"], res["logs"]["yade"], a.out + ".png", f"{res['specimen']['n']} spheres, dem vs YADE",
         res["logs"].get("dem_perturbed"), replica_logs(res))
    res["logs"] = {k: compact_log(v, JSON_LOG_EVERY) for k, v in res["logs"].items()}
    res["logs_note"] = (f"rows thinned to every {JSON_LOG_EVERY} steps (and every row to eps_z = 0.002), 7 "
                        f"significant digits, columns {list(JSON_COLUMNS)}; the comparison used every row")
    write_json(a.out + ".json", res)
    atomic_write_text(a.out + ".md", markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
