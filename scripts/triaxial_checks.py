"""Quasi-static and energy checks of the triaxial shear (issue: geomechanics element tests, item 6).

For each shape (spheres and PSEs by default) one specimen is prepared and consolidated once
(:func:`dem.triaxial.expansion_packing` + :func:`dem.triaxial.consolidate`), then sheared twice from that same
state: at the strain rate and at half of it (:func:`dem.triaxial.shear`). Reported:

* **quasi-static**: the largest inertial number ``I = rate d_mean sqrt(rho / p)`` during the shear, and the change
  of the peak q/p when the rate is halved (goal: I < 1e-3, change < 2%);
* **time step**: for the shapes in ``--paper-dt-shapes`` (spheres by default) a third shear from the same state at
  the paper's dt (1e-5 s) instead of ``--dt`` (default ``auto``, a fifth of the critical step): the change of the
  peak q/p measures what the larger step costs in accuracy;
* **energy**: over the shear, the work done on the grains by the walls against the dissipated energy (friction,
  local damping) plus the change of the elastic (normal and tangential springs) and kinetic energy (goal: within 1%
  of the work), from :meth:`dem.Simulation.energies` at the start and the end of the stage.

Writes ``benchmarks/triaxial_checks.json`` and ``.md``::

    python scripts/triaxial_checks.py                   # 300 grains, to 10 % axial strain, dt auto
"""
import argparse
import json
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

from triaxial_paper import LABELS, PREP_FRICTION, library  # noqa: E402


def energy_terms(e0, e1):
    """Work of the walls and where it went, between two :meth:`Simulation.energies` dicts (J)."""
    work = e1["wall_work"] - e0["wall_work"]
    dk = (e1["kinetic_translational"] + e1["kinetic_rotational"]) - (e0["kinetic_translational"]
                                                                    + e0["kinetic_rotational"])
    de = e1["elastic"] - e0["elastic"]
    dd = e1["dissipated"] - e0["dissipated"]
    dp = e1["potential"] - e0["potential"]
    return {"wall_work": work, "dissipated": dd, "delta_elastic": de, "delta_kinetic": dk, "delta_potential": dp,
            "residual": work - (dd + de + dk + dp),
            "relative_residual": (work - (dd + de + dk + dp)) / work if work != 0 else float("nan")}


def with_dt(sim, dt):
    """A copy of ``sim`` continuing from its exact state with the time step ``dt``."""
    from dem.state import restore

    d = sim.state.snapshot()
    meta = json.loads(str(d["meta"]))
    meta["dt"] = float(dt)
    meta["scalars"]["forces_valid"] = 0
    d["meta"] = np.array(json.dumps(meta))
    out = restore(d, source="time step change")
    out.triaxial_info = sim.triaxial_info
    return out


def check_shape(shape, args):
    from dem.geomech.config import TriaxialConfig
    from dem.geomech.stages import consolidate, expansion_packing, shear

    cfg = TriaxialConfig(n=args.n, confining=args.confining, strain=args.strain, strain_rate=args.strain_rate,
                         dt=args.dt, friction_consolidation=PREP_FRICTION[shape], friction_shear=0.3,
                         seed=args.seed, threads=args.threads, log_every=args.log_every)
    lib = library(shape, args.n, args.seed)
    t0 = time.time()
    sim = expansion_packing(lib, args.n, cfg)
    sim, cres = consolidate(sim, cfg)
    t_prep = time.time() - t0
    out = {"consolidation": {"converged": cres["converged"], "steps": cres["steps"],
                             "void_ratio": cres["row"]["void_ratio"], "coordination": cres["row"]["coordination"]},
           "prep_s": t_prep, "runs": {}}
    runs = [("rate", args.strain_rate, None), ("half_rate", 0.5 * args.strain_rate, None)]
    if shape in args.paper_dt_shapes:
        runs.append(("paper_dt", args.strain_rate, args.paper_dt))
    for label, rate, dt in runs:
        c = TriaxialConfig(**{**cfg.to_dict(), "strain_rate": rate, "dt": sim.dt if dt is None else dt})
        start = sim if dt is None else with_dt(sim, dt)
        rows = []

        def progress(ev):
            if ev.get("row") is not None:
                rows.append(ev["row"])

        e0 = start.energies()
        t0 = time.time()
        s2, res = shear(start, c, progress=progress)
        wall = time.time() - t0
        e1 = s2.energies()
        qp = np.array([r["q"] / r["p"] for r in rows])
        inert = np.array([r["inertial_number"] for r in rows], dtype=float)
        k = int(np.argmax(qp))
        out["runs"][label] = {"strain_rate": rate, "dt": s2.dt, "steps": res["steps"], "wall_s": wall,
                              "peak_q_over_p": float(qp[k]), "peak_eps_z": float(rows[k]["eps_z"]),
                              "final_q_over_p": float(qp[-1]), "final_eps_v": float(rows[-1]["eps_v"]),
                              "max_inertial_number": float(np.nanmax(inert)),
                              "energy": energy_terms(e0, e1)}
    a, b = out["runs"]["rate"], out["runs"]["half_rate"]
    out["peak_change_half_rate"] = (b["peak_q_over_p"] - a["peak_q_over_p"]) / a["peak_q_over_p"]
    if "paper_dt" in out["runs"]:
        c = out["runs"]["paper_dt"]
        out["peak_change_paper_dt"] = (c["peak_q_over_p"] - a["peak_q_over_p"]) / a["peak_q_over_p"]
        out["final_eps_v_change_paper_dt"] = c["final_eps_v"] - a["final_eps_v"]
    return out


def markdown(meta, results):
    L = ["# Triaxial shear: quasi-static and energy checks (`scripts/triaxial_checks.py`)", "",
         f"{meta['n']} grains per specimen (Ottawa 20-30), confining {meta['confining']:.4g} Pa, sheared to "
         f"eps_z = {meta['strain']:g} from one consolidated state at the strain rate {meta['strain_rate']:g}/s and at "
         f"half of it; dt {meta['dt']}; kn/r = kt/r = 100 MPa, density x 1e6, friction 0.3, local damping 0.3. "
         "Goals: inertial number < 1e-3, peak q/p changed by < 2% at half the rate, wall work = dissipated + "
         "change of elastic + kinetic energy within 1%.", "",
         "| shape | rate (1/s) | dt (s) | max inertial number | peak q/p (eps_z) | final q/p | final eps_v | peak q/p vs "
         "the first row | wall work (J) | dissipated (J) | d elastic (J) | d kinetic (J) | residual / work | shear wall s |",
         "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s, r in results.items():
        for label, run in r["runs"].items():
            e = run["energy"]
            ch = {"half_rate": r.get("peak_change_half_rate"), "paper_dt": r.get("peak_change_paper_dt")}.get(label)
            ch = "" if ch is None else f"{100 * ch:+.2f}%"
            L.append(f"| {LABELS[s]} | {run['strain_rate']:g} | {run['dt']:.3g} | {run['max_inertial_number']:.2e} | "
                     f"{run['peak_q_over_p']:.4f} ({run['peak_eps_z']:.3f}) | {run['final_q_over_p']:.4f} | "
                     f"{run['final_eps_v']:.4f} | {ch} | {e['wall_work']:.4e} | {e['dissipated']:.4e} | "
                     f"{e['delta_elastic']:.3e} | {e['delta_kinetic']:.2e} | {100 * e['relative_residual']:+.3f}% | "
                     f"{run['wall_s']:.0f} |")
    L.append("")
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--strain", type=float, default=0.1)
    ap.add_argument("--strain-rate", type=float, default=0.01)
    ap.add_argument("--confining", type=float, default=100e3)
    ap.add_argument("--dt", type=lambda s: s if s == "auto" else float(s), default="auto")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=200)
    ap.add_argument("--shapes", nargs="+", default=["sphere", "pse"], choices=list(LABELS))
    ap.add_argument("--paper-dt", type=float, default=1e-5)
    ap.add_argument("--paper-dt-shapes", nargs="*", default=["sphere"], choices=list(LABELS))
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    args = ap.parse_args(argv)
    results = {s: check_shape(s, args) for s in args.shapes}
    meta = {k: getattr(args, k) for k in ("n", "strain", "strain_rate", "confining", "dt", "threads", "seed")}
    from morpho.atomic import atomic_open

    os.makedirs(args.out, exist_ok=True)
    with atomic_open(os.path.join(args.out, "triaxial_checks.json"), "w") as fh:
        json.dump({"meta": meta, "results": results}, fh, indent=1, default=float)
    md = markdown(meta, results)
    with atomic_open(os.path.join(args.out, "triaxial_checks.md"), "w") as fh:
        fh.write(md)
    print(md)


if __name__ == "__main__":
    main()
