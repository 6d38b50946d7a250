"""Triaxial compression of a sphere specimen in YADE (runs inside YADE: ``yade -n -x scripts/triaxial_yade.py``).

The YADE side of the side-by-side check of issue 11 (``scripts/triaxial_yade_compare.py`` runs both codes). It reads
the specimen file of ``dem.triaxial.save_specimen`` (``.npz``: ``positions``, ``radii``, ``box_lo``, ``box_hi``,
``density``, ``kn``, ``kt``, ``kn_wall``, ``kt_wall``, ``friction``, ``friction_wall``, ``damping``, ``dt``,
``confining``, ``strain_rate``, ``max_strain``, ...; spheres only) and rebuilds the very same test:

* **Walls**: six ``utils.wall`` planes at ``box_lo`` / ``box_hi`` (infinite planes, one-sided, as ``add_box``).
* **Contact law**: ``Law2_ScGeom_FrictPhys_CundallStrack`` (linear normal spring, incremental tangential spring
  capped by Coulomb). The stiffnesses are set per material pair with ``MatchMaker`` s on
  ``Ip2_FrictMat_FrictMat_FrictPhys`` (``kn``, ``ks``, ``frictAngle``): ``kn, kt, atan(friction)`` for
  sphere-sphere and ``kn_wall, kt_wall, atan(friction_wall)`` for sphere-wall contacts, constant per contact and
  exactly the specimen's values. (The per-body route ``young_i = kn / R_i``, ``poisson = kt / kn`` also gives a
  constant ``kn`` between two spheres through YADE's harmonic ``2 E1 R1 E2 R2 / (E1 R1 + E2 R2)``, but a
  ``Wall`` or ``Box`` contact uses the sphere's radius on both sides (``refR1 = refR2 = R``) and a ``Facet`` contact
  ``2R`` and ``R`` (checked in YADE 2023.02a), so with one wall material it gives the constant ``kn_wall = 2 kn``
  only in the rigid-wall limit; the match makers are exact for any wall stiffness.) No viscous damping (the
  specimen's ``restitution`` must be 1).
* **Damping**: ``NewtonIntegrator(damping=damping)`` (Cundall local damping, the same as ``dem``'s ``damping``),
  no gravity, the specimen's ``dt``.
* **Servo** (the law of ``dem.updaters.WallServo``, a ``PyRunner`` firing every ``servo_every`` steps): each servoed
  wall gets the velocity ``v = clip(gain (target - stress), -vmax, vmax)`` along its inward normal, with
  ``stress = -F.n / A`` (compression positive) and ``A`` the current face area from the four other walls.
* **Strain control** (the law of ``dem.updaters.StrainRate``, every ``strain_every`` steps): the two z walls get
  the opening speed ``H (exp(r p dt) - 1) / (p dt)`` shared equally, ``r = -strain_rate`` (compression).

Stages: ``hold`` -- the six walls servoed at the confining stress until the three boundary stresses are within
``tol`` of it and YADE's ``unbalancedForce()`` is below ``unbalanced`` (checked every ``check_every`` steps, at least
``hold_min`` and at most ``hold_max`` steps); ``shear`` -- z walls at the true strain rate, the four lateral walls
servoed at the confining stress, to ``max_strain`` (``eps_z = ln(H0 / H)``, H0 the height at the start of shear).

The log (CSV, one row every ``log_every`` steps -- every ``log_dense`` steps over the first ``log_every`` steps
of shear when given -- and at each stage end) has the columns ``stage, step, time, eps_z,
eps_v, p, q, coordination, mean_normal_force, void_ratio`` (compression positive, Pa; ``eps_z, eps_v`` relative to
the loaded specimen in ``hold`` rows, to the start of shear in ``shear`` rows; ``p, q`` from the boundary stresses)
and the extra columns ``sxx, syy, szz`` (boundary normal stresses), ``p_lw, q_lw`` (Love-Weber over the
interactions with the branch convention of ``dem.measure``: mass centre to mass centre, and for wall contacts
mass centre to contact point), ``p_getstress, q_getstress`` (YADE's own ``utils.getStress(V)``, sign flipped, whose
wall branch vectors go to the wall body's reference point), ``unbalanced``, ``n_contacts``, ``wall_s`` (wall-clock
seconds since the start).

    yade -n -x [-j THREADS] scripts/triaxial_yade.py SPECIMEN.npz OUT_DIR [--gain G] [--vmax V] [--servo-every K]
        [--log-every N] [--log-dense N] [--check-every N] [--hold-min N] [--hold-max N] [--tol 0.01] [--unbalanced 1e-3]
        [--strain EPS] [--strain-rate R] [--strain-every P]

Writes ``OUT_DIR/log.csv`` and ``OUT_DIR/result.json`` (parameters, stage lengths, convergence, wall and CPU
times, YADE version). Defaults of ``gain`` / ``vmax``: see :func:`default_servo` (the compare script passes the
same explicit values to both codes).
"""
import argparse
import csv
import json
import math
import os
import sys
import time

import numpy as np

COLUMNS = ["stage", "step", "time", "eps_z", "eps_v", "p", "q", "coordination", "mean_normal_force", "void_ratio",
           "sxx", "syy", "szz", "p_lw", "q_lw", "p_getstress", "q_getstress", "unbalanced", "n_contacts", "wall_s"]


def default_servo(spec, servo_every=1):
    """(gain m/(s Pa), vmax m/s) of the servo for a specimen dict: ``gain = d^2 / (kn_wall dt every)``
    (a face with about one wall contact per d^2 relaxes its stress error by a fraction ~0.5-1 per firing, the
    stiffness-based step of YADE's TriaxialStressController with stressDamping 0.25) and ``vmax = max(20 rate L,
    1e-5 d / dt)`` (L the largest box side)."""
    d = 2.0 * float(np.mean(spec["radii"]))
    gain = d * d / (float(spec["kn_wall"]) * float(spec["dt"]) * servo_every)
    length = float(np.max(np.asarray(spec["box_hi"]) - np.asarray(spec["box_lo"])))
    vmax = max(20.0 * abs(float(spec["strain_rate"])) * length, 1e-5 * d / float(spec["dt"]))
    return gain, vmax


def q_of(s):
    """Deviatoric invariant sqrt(3/2 s:s) of a (3, 3) stress (symmetrised)."""
    s = 0.5 * (s + s.T)
    dev = s - np.trace(s) / 3.0 * np.eye(3)
    return math.sqrt(1.5 * float(np.sum(dev * dev)))


def load_spec(path):
    z = np.load(path)
    spec = {k: z[k] for k in z.files}
    radii = np.asarray(spec["radii"], float)
    if radii.ndim != 1 or not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        raise ValueError(f"{path}: the YADE side runs spheres only (radii must be finite and > 0)")
    if float(spec.get("restitution", 1.0)) != 1.0:
        raise ValueError(f"{path}: restitution {float(spec['restitution'])} < 1 (viscous damping) is not mapped")
    g = np.asarray(spec.get("gravity", np.zeros(3)), float)
    if np.any(g != 0.0):
        raise ValueError(f"{path}: gravity must be zero for the triaxial test, got {g}")
    return spec


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("specimen")
    ap.add_argument("out")
    ap.add_argument("--gain", type=float)
    ap.add_argument("--vmax", type=float)
    ap.add_argument("--servo-every", type=int, default=1)
    ap.add_argument("--strain-every", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=500)
    ap.add_argument("--log-dense", type=int, default=0,
                    help="log every N steps during the first log-every steps of shear (first-loading stiffness)")
    ap.add_argument("--check-every", type=int, default=200)
    ap.add_argument("--hold-min", type=int, default=0)
    ap.add_argument("--hold-max", type=int, default=50000)
    ap.add_argument("--tol", type=float, default=0.01)
    ap.add_argument("--unbalanced", type=float, default=1e-3)
    ap.add_argument("--strain", type=float)
    ap.add_argument("--strain-rate", type=float)
    a = ap.parse_args(argv)
    spec = load_spec(a.specimen)
    os.makedirs(a.out, exist_ok=True)
    gain0, vmax0 = default_servo(spec, a.servo_every)
    gain = gain0 if a.gain is None else a.gain
    vmax = vmax0 if a.vmax is None else a.vmax
    rate = float(spec["strain_rate"]) if a.strain_rate is None else a.strain_rate
    max_strain = float(spec["max_strain"]) if a.strain is None else a.strain
    confining = float(spec["confining"])
    dt = float(spec["dt"])
    t_start = time.time()
    c_start = time.process_time()

    O.reset()  # noqa: F821 (YADE globals)
    # young / poisson / frictionAngle of the materials are not used: the match makers below set every pair
    sm = O.materials.append(FrictMat(young=1e9, poisson=0.3, frictionAngle=0.0,  # noqa: F821
                                     density=float(spec["density"]), label="spheres"))
    wm = O.materials.append(FrictMat(young=1e9, poisson=0.3, frictionAngle=0.0,  # noqa: F821
                                     density=float(spec["density"]), label="walls"))
    lo = [float(v) for v in spec["box_lo"]]
    hi = [float(v) for v in spec["box_hi"]]
    wall_ids = []   # lo_x, hi_x, lo_y, hi_y, lo_z, hi_z (the order of add_box)
    for ax in range(3):
        wall_ids.append(O.bodies.append(utils.wall(lo[ax], axis=ax, sense=1, material=wm)))  # noqa: F821
        wall_ids.append(O.bodies.append(utils.wall(hi[ax], axis=ax, sense=-1, material=wm)))  # noqa: F821
    radii = np.asarray(spec["radii"], float)
    pos = np.asarray(spec["positions"], float)
    sph_ids = [O.bodies.append(utils.sphere(tuple(map(float, x)), float(r), material=sm))  # noqa: F821
               for x, r in zip(pos, radii)]
    wall_set = set(wall_ids)
    ip2 = Ip2_FrictMat_FrictMat_FrictPhys(  # noqa: F821
        kn=MatchMaker(matches=((sm, sm, float(spec["kn"])), (sm, wm, float(spec["kn_wall"])))),  # noqa: F821
        ks=MatchMaker(matches=((sm, sm, float(spec["kt"])), (sm, wm, float(spec["kt_wall"])))),  # noqa: F821
        frictAngle=MatchMaker(matches=((sm, sm, math.atan(float(spec["friction"]))),  # noqa: F821
                                       (sm, wm, math.atan(float(spec["friction_wall"]))))))
    normals = [(ax, 1.0 if k == 0 else -1.0) for ax in range(3) for k in range(2)]   # (axis, sign of inward n)

    def wpos(k):
        return O.bodies[wall_ids[k]].state.pos[normals[k][0]]  # noqa: F821

    def gap(ax):
        return wpos(2 * ax + 1) - wpos(2 * ax)

    def face_area(k):
        ax = normals[k][0]
        o = [b for b in range(3) if b != ax]
        return gap(o[0]) * gap(o[1])

    def wall_stress(k):
        ax, sgn = normals[k]
        f = O.forces.f(wall_ids[k])  # noqa: F821
        return -(f[ax] * sgn) / face_area(k)

    state = {"servoed": list(range(6)), "rate": 0.0}

    def servo():
        for k in state["servoed"]:
            v = gain * (confining - wall_stress(k))
            v = min(max(v, -vmax), vmax)
            ax, sgn = normals[k]
            vel = Vector3(0, 0, 0)  # noqa: F821
            vel[ax] = v * sgn
            O.bodies[wall_ids[k]].state.vel = vel  # noqa: F821

    def strain():
        if state["rate"] == 0.0:
            return
        h = a.strain_every * dt
        u = 0.5 * gap(2) * math.expm1(state["rate"] * h) / h
        O.bodies[wall_ids[4]].state.vel = Vector3(0, 0, -u)  # noqa: F821
        O.bodies[wall_ids[5]].state.vel = Vector3(0, 0, u)  # noqa: F821

    builtins = __import__("builtins")
    builtins._tx_servo = servo
    builtins._tx_strain = strain
    O.engines = [ForceResetter(),  # noqa: F821
                 InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()]),  # noqa: F821
                 InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()], [ip2],  # noqa: F821
                                 [Law2_ScGeom_FrictPhys_CundallStrack()]),  # noqa: F821
                 PyRunner(command="_tx_servo()", iterPeriod=a.servo_every, initRun=True, label="servo_runner"),  # noqa
                 PyRunner(command="_tx_strain()", iterPeriod=a.strain_every, initRun=True,  # noqa: F821
                          label="strain_runner"),
                 NewtonIntegrator(damping=float(spec["damping"]), gravity=(0, 0, 0))]  # noqa: F821
    O.dt = dt  # noqa: F821

    vs = float(np.sum(4.0 / 3.0 * math.pi * radii ** 3))
    ref = {"H": gap(2), "V": gap(0) * gap(1) * gap(2)}
    rows = []
    fh = open(os.path.join(a.out, "log.csv.part"), "w", newline="")
    wr = csv.writer(fh)
    wr.writerow(COLUMNS)

    def measure():
        sig = np.array([0.5 * (wall_stress(2 * ax) + wall_stress(2 * ax + 1)) for ax in range(3)])
        V = gap(0) * gap(1) * gap(2)
        lw = np.zeros((3, 3))
        nc = 0
        fsum = 0.0
        for i in O.interactions:  # noqa: F821
            if not i.isReal:
                continue
            f = np.array(i.phys.normalForce + i.phys.shearForce)   # force of id1 on id2
            if i.id1 in wall_set or i.id2 in wall_set:
                # particle-side term: force of the sphere on the wall (x) (contact point - sphere centre)
                sid, fw = (i.id2, -f) if i.id1 in wall_set else (i.id1, f)
                lw += np.outer(fw, np.array(i.geom.contactPoint - O.bodies[sid].state.pos))  # noqa: F821
                continue
            l = np.array(O.bodies[i.id2].state.pos - O.bodies[i.id1].state.pos)  # noqa: F821
            lw += np.outer(f, l)
            nc += 1
            fsum += float(i.phys.normalForce.norm())
        lw /= V
        gs = -np.array(utils.getStress(V))  # noqa: F821
        return {"eps_z": math.log(ref["H"] / gap(2)), "eps_v": math.log(ref["V"] / V),
                "p": float(np.mean(sig)), "q": q_of(np.diag(sig)), "coordination": 2.0 * nc / len(sph_ids),
                "mean_normal_force": fsum / nc if nc else 0.0, "void_ratio": V / vs - 1.0,
                "sxx": sig[0], "syy": sig[1], "szz": sig[2], "p_lw": float(np.trace(lw)) / 3.0, "q_lw": q_of(lw),
                "p_getstress": float(np.trace(gs)) / 3.0, "q_getstress": q_of(gs),
                "unbalanced": float(utils.unbalancedForce()), "n_contacts": nc}  # noqa: F821

    def log(stage):
        m = measure()
        m.update({"stage": stage, "step": int(O.iter), "time": float(O.time), "wall_s": time.time() - t_start})  # noqa
        rows.append(m)
        wr.writerow([m[c] for c in COLUMNS])
        fh.flush()
        return m

    engine_s = {"t": 0.0}

    def run(n):
        t = time.time()
        O.run(n, True)  # noqa: F821
        engine_s["t"] += time.time() - t

    # ----------------------------------------------------------------------------------------------- hold
    t0 = time.time()
    c0 = time.process_time()
    O.step()  # noqa: F821  (first evaluation: contacts and wall forces exist)
    log("hold")
    converged = False
    while O.iter < a.hold_max:  # noqa: F821
        # checked at the multiples of check_every (as dem.triaxial checks at its logged steps)
        n = min(a.check_every - O.iter % a.check_every, a.hold_max - O.iter)  # noqa: F821
        run(n)
        if O.iter % a.log_every < n:  # noqa: F821
            log("hold")
        sig = [0.5 * (wall_stress(2 * ax) + wall_stress(2 * ax + 1)) for ax in range(3)]
        ok = all(abs(s - confining) <= a.tol * confining for s in sig)
        if O.iter >= a.hold_min and ok and utils.unbalancedForce() < a.unbalanced:  # noqa: F821
            converged = True
            break
    if rows[-1]["step"] != O.iter:  # noqa: F821
        log("hold")
    hold = {"steps": int(O.iter), "converged": converged, "seconds": time.time() - t0,  # noqa: F821
            "engine_seconds": engine_s["t"],
            "cpu_seconds": time.process_time() - c0, "final": rows[-1]}

    # ---------------------------------------------------------------------------------------------- shear
    ref["H"] = gap(2)
    ref["V"] = gap(0) * gap(1) * gap(2)
    state["servoed"] = [0, 1, 2, 3]
    state["rate"] = -abs(rate)
    for k in (4, 5):
        O.bodies[wall_ids[k]].state.vel = Vector3(0, 0, 0)  # noqa: F821
    # the strain runner fires at the first shear step (same as a StrainRate starting there)
    strain()
    t0 = time.time()
    c0 = time.process_time()
    engine_s["t"] = 0.0
    step0 = int(O.iter)  # noqa: F821
    log("shear")
    steps_total = int(math.ceil(max_strain / (abs(rate) * dt)))
    done = 0
    while done < steps_total:
        every = a.log_dense if 0 < a.log_dense < a.log_every and done < a.log_every else a.log_every
        n = min(every - (int(O.iter) - step0) % every, steps_total - done)  # noqa: F821
        run(n)
        done += n
        log("shear")
    shear = {"steps": done, "seconds": time.time() - t0, "cpu_seconds": time.process_time() - c0,
             "engine_seconds": engine_s["t"],
             "final": rows[-1]}
    fh.close()
    os.replace(os.path.join(a.out, "log.csv.part"), os.path.join(a.out, "log.csv"))
    try:
        version = yade.config.version  # noqa: F821
    except Exception:  # noqa: BLE001
        version = "?"
    res = {"code": "YADE", "version": version, "threads": int(O.numThreads), "n": len(sph_ids),  # noqa: F821
           "gain": gain, "vmax": vmax, "servo_every": a.servo_every, "strain_every": a.strain_every,
           "strain_rate": rate, "max_strain": max_strain, "confining": confining, "dt": dt,
           "hold": hold, "shear": shear, "wall_seconds": time.time() - t_start,
           "cpu_seconds": time.process_time() - c_start,
           "law": "Ip2_FrictMat_FrictMat_FrictPhys (MatchMaker kn, ks, frictAngle) + "
                  "Law2_ScGeom_FrictPhys_CundallStrack"}
    tmp = os.path.join(a.out, "result.json.part")
    with open(tmp, "w") as f:
        json.dump(res, f, indent=1, default=float)
    os.replace(tmp, os.path.join(a.out, "result.json"))


main(sys.argv[1:])
