"""Side by side with the peer DEM codes, one thread, the same scenes, one run: ``benchmarks/peers.md`` + ``.json``.

Sections
--------
1. **Shaped grains, the trade a user faces.** The same library of poly-superellipsoids (``--grains`` grains of
   about 1 cm built from ``--unique`` distinct shapes, density 2650, on a dense jittered grid with random
   orientations, each starting at 0.5 m/s downwards plus a random 0.5 m/s, onto a floor inside four side
   walls; YADE's exporter has the floor only) runs as exact PSEs in ``dem`` and as 10- and 20-sphere
   inscribed clumps (:func:`morpho.clump.clump_shapes`, the exporters' default) in YADE 2023.02a and in LAMMPS
   22Jul2025 (``fix rigid/small``, via :func:`morpho.export.export_yade` / :func:`morpho.export.export_lammps`
   with the same precomputed clumps). Every code gets the same time step (0.2 x the Rayleigh time of the smallest
   sphere of the 20-sphere clumps), the same number of steps, Young's modulus, Poisson ratio, friction and
   restitution. Contact laws: dem and LAMMPS Hertz-Mindlin with restitution damping; YADE's exporter uses its
   linear ``FrictPhys`` law (``kn = 2 E r1 r2 / (r1 + r2)``) with its global damping 0.3 (stated, not matched).
   Reported: seconds per 1000 steps (the solver loop only: dem ``Simulation.run``, YADE ``O.run``, LAMMPS "Loop
   time"), grain-grain contacts per grain at the end (dem: PSE pairs; clumps: distinct grain pairs with at least
   one sphere pair touching) and the shape error of each representation (mean clump IoU against its PSE,
   :func:`morpho.clump.clump_quality`; a PSE is exact).
2. **MPI**: the LAMMPS 10-sphere export on 1 and 2 ranks (``mpirun -np N``), seconds per 1000 steps and speedup.
3. **Spheres**: dem vs LAMMPS vs YADE on the same 4000-sphere drop, from ``scripts/peers_spheres.py``
   (``run_sphere_peers``; skipped with a note when that module is absent).

The machine's calibration figure (:func:`scripts._common.machine_calibration`) is recorded in the same run. The
machine is shared and noisy: the numbers are one run each, as the issue asks; ratios within a section are
side by side in time.

    python scripts/bench_peers.py [--quick] [--grains 400] [--unique 8] [--steps 3000]
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "scripts"))

from _common import BENCH, machine, machine_calibration, write_json  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402
from morpho.clump import clump_quality, clump_shapes  # noqa: E402
from morpho.export import export_lammps, export_yade, lammps_command, lammps_styles  # noqa: E402
from morpho.library import GrainLibrary  # noqa: E402

SIZE = 1e-2
MATERIAL = dict(young=1e6, poisson=0.3, friction=0.5, restitution=0.5)
SPEED = 0.5  # m/s: each grain starts at 0.5 m/s downwards plus a random 0.5 m/s (a dense granular gas that collides
#              from the first steps and piles up on the floor within the short run)


def scene(n_grains, n_unique, seed=0):
    """``n_grains`` grains drawn (with repetition) from ``n_unique`` shapes of about SIZE, on a jittered grid."""
    base = GrainLibrary.from_distribution(n_unique, seed=seed, size=(0.8 * SIZE, 1.2 * SIZE))
    idx = np.random.default_rng(seed + 1).integers(0, n_unique, n_grains)
    lib = GrainLibrary(base.params[idx], density=base.density)
    d = np.random.default_rng(seed + 3).normal(size=(n_grains, 3))
    v = SPEED * d / np.linalg.norm(d, axis=1, keepdims=True) + np.array([0.0, 0.0, -SPEED])
    return lib.with_grid_poses(spacing=1.05, seed=seed + 2), idx, base, v


def rayleigh_dt(rmin, young, poisson, density, factor=0.2):
    G = young / (2 * (1 + poisson))
    return factor * np.pi * rmin * np.sqrt(density / G) / (0.1631 * poisson + 0.8766)


def walls_of(lib):
    """The LAMMPS exporter's walls (floor + 4 sides), reproduced for dem."""
    rb = lib.bounding_radii()
    pad = float(rb.max())
    fz = float(np.min(lib.positions[:, 2] - rb))
    lo = np.array([(lib.positions[:, 0] - rb).min() - pad, (lib.positions[:, 1] - rb).min() - pad, fz])
    hi = np.array([(lib.positions[:, 0] + rb).max() + pad, (lib.positions[:, 1] + rb).max() + pad,
                   (lib.positions[:, 2] + rb).max() + 10 * pad])
    return lo, hi


def run_dem(lib, v0, dt, steps):
    import dem

    lo, hi = walls_of(lib)
    sim = dem.Simulation(dt=dt, gravity=(0, 0, -9.81), contact_model="hertz_mindlin", threads=1)
    mat = dem.Material(density=lib.density, youngs_modulus=MATERIAL["young"], poisson_ratio=MATERIAL["poisson"],
                       friction=MATERIAL["friction"], restitution=MATERIAL["restitution"], name="grains")
    sim.add_particles(lib.params, lib.positions, lib.quaternions, material=mat,
                      velocities=v0)
    sim.add_box(lo, hi, material=mat, open_top=True)
    sim.run(1, progress=False)  # build outside the timed loop
    t0 = time.perf_counter()
    sim.run(steps, progress=False)
    wall = time.perf_counter() - t0
    c = sim.contacts()
    sel = c["kind"] == 0
    return {"code": "dem", "grains": "PSE (exact)", "spheres_per_grain": None, "steps": steps, "wall_s": wall,
            "s_per_1000_steps": 1000 * wall / steps, "contacts_per_grain": float(sel.sum()) / len(lib),
            "wall_contacts_per_grain": float((~sel).sum()) / len(lib), "mean_iou": 1.0}


def _lammps_contacts(folder, n):
    """Grain-grain contacts per grain from the pair/local + atom dumps written by the bench's pre_run commands."""
    atoms = {}
    with open(os.path.join(folder, "atoms_end.dump")) as fh:
        lines = fh.read().splitlines()
    start = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")) + 1  # the last snapshot
    for ln in lines[start:]:
        a, mol, r = ln.split()
        atoms[int(a)] = (int(mol), float(r))
    with open(os.path.join(folder, "pairs_end.dump")) as fh:
        lines = fh.read().splitlines()
    start = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ENTRIES")) + 1
    pairs = set()
    for ln in lines[start:]:
        i, j, dist = ln.split()
        mi, ri = atoms[int(float(i))]
        mj, rj = atoms[int(float(j))]
        if mi != mj and float(dist) < ri + rj:
            pairs.add((min(mi, mj), max(mi, mj)))
    return 2.0 * len(pairs) / n


def run_lammps(lib, v0, clumps, dt, steps, folder, n_procs=1):
    info = export_lammps(lib, folder, clumps=clumps, steps=steps, dt=dt, dump_every=steps, thermo_every=steps,
                         initial_velocity=v0,
                         pre_run=["compute         pp all property/local patom1 patom2",
                                  "compute         pd all pair/local dist",
                                  f"dump            pairs all local {steps} pairs_end.dump c_pp[1] c_pp[2] c_pd",
                                  f"dump            atoms all custom {steps} atoms_end.dump id mol radius"],
                         **MATERIAL)
    argv, env = lammps_command(n_procs)
    res = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(f"lmp failed:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}")
    log = open(os.path.join(folder, "log.lammps")).read()
    m = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", log)[-1]
    wall, procs, nsteps = float(m[0]), int(m[1]), int(m[2])
    assert procs == n_procs and nsteps == steps
    return {"code": "LAMMPS", "ranks": n_procs, "steps": steps, "wall_s": wall, "s_per_1000_steps": 1000 * wall / steps,
            "contacts_per_grain": _lammps_contacts(folder, len(lib)), "spheres_total": info["n_spheres_total"]}


def run_yade(lib, v0, clumps, dt, steps, folder):
    info = export_yade(lib, folder, clumps=clumps, steps=steps, dt=dt, young=MATERIAL["young"], initial_velocity=v0,
                       poisson=MATERIAL["poisson"], friction=MATERIAL["friction"])
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(["yade", "-n", "-j", "1", "-x", os.path.basename(info["script"])], cwd=folder, env=env,
                         capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(f"yade failed:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}")
    r = json.load(open(info["result"]))
    assert r["iterations"] == steps and r["n_clumps"] == len(lib)
    return {"code": "YADE", "steps": steps, "wall_s": r["run_wall_s"],
            "s_per_1000_steps": 1000 * r["run_wall_s"] / steps,
            "contacts_per_grain": 2.0 * r["grain_contacts"] / len(lib), "spheres_total": info["n_spheres_total"],
            "dt_used": r["dt"]}


def sphere_section(quick):
    try:
        from peers_spheres import run_sphere_peers  # scripts/peers_spheres.py (helper H12c)
    except ImportError as exc:
        return {"skipped": f"scripts/peers_spheres.py is not available here ({exc}); the sphere drop is run by that "
                           "module (dem vs LAMMPS vs YADE on the same 4000-sphere drop) once it is merged"}
    return {"rows": run_sphere_peers(quick=quick)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1-2 minute version (100 grains, 3 shapes, 1000 steps)")
    ap.add_argument("--grains", type=int, default=400)
    ap.add_argument("--unique", type=int, default=8, help="distinct shapes (clumps are computed once per shape)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--workers", type=int, default=2, help="processes for the clump computation (not timed)")
    ap.add_argument("--no-spheres", action="store_true", help="skip the sphere section")
    ap.add_argument("--out", default=str(BENCH / "peers"))
    args = ap.parse_args(argv)
    if args.quick:
        args.grains, args.unique, args.steps = 100, 3, 1000
    os.environ["OMP_NUM_THREADS"] = "1"
    t_start = time.time()
    doc = {"machine": machine(), "load_average_start": list(os.getloadavg()), "calibration": machine_calibration(),
           "settings": {"grains": args.grains, "unique_shapes": args.unique, "steps": args.steps,
                        "size_m": SIZE, "material": MATERIAL, "quick": args.quick}}
    have_yade = shutil.which("yade") is not None
    try:
        doc["lammps"] = {k: v for k, v in lammps_styles().items() if k != "styles"}
        have_lammps = True
    except (FileNotFoundError, RuntimeError) as exc:
        doc["lammps"] = {"missing": str(exc)}
        have_lammps = False

    lib, idx, base, v0 = scene(args.grains, args.unique)
    clumps, iou = {}, {}
    for k in (10, 20):
        t0 = time.time()
        cu = clump_shapes(base.shapes, n_spheres=k, seed=0, workers=args.workers)
        clumps[k] = [cu[j] for j in idx]
        q = [clump_quality(s, c, n_points=2 ** 16, seed=7)["iou"] for s, c in zip(base.shapes, cu)]
        iou[k] = {"mean": float(np.mean(q)), "min": float(np.min(q)), "clump_s": time.time() - t0}
        print(f"clumps {k}: mean IoU {iou[k]['mean']:.3f} ({time.time() - t0:.0f} s)", flush=True)
    rmin = min(float(c.radii.min()) for c in clumps[20])
    dt = float(rayleigh_dt(rmin, MATERIAL["young"], MATERIAL["poisson"], lib.density))
    doc["settings"]["dt"] = dt
    rows = []
    work = tempfile.mkdtemp(prefix="bench_peers_")
    try:
        r = run_dem(lib, v0, dt, args.steps)
        rows.append(r)
        print(f"dem PSE: {r['s_per_1000_steps']:.3f} s/1000 steps, Z {r['contacts_per_grain']:.2f}", flush=True)
        for k in (10, 20):
            if have_yade:
                r = run_yade(lib, v0, clumps[k], dt, args.steps, os.path.join(work, f"yade{k}"))
                r.update(grains=f"{k}-sphere clumps", spheres_per_grain=k, mean_iou=iou[k]["mean"])
                rows.append(r)
                print(f"YADE {k}: {r['s_per_1000_steps']:.3f} s/1000 steps, Z {r['contacts_per_grain']:.2f}",
                      flush=True)
            if have_lammps:
                r = run_lammps(lib, v0, clumps[k], dt, args.steps, os.path.join(work, f"lmp{k}"), 1)
                r.update(grains=f"{k}-sphere clumps", spheres_per_grain=k, mean_iou=iou[k]["mean"])
                rows.append(r)
                print(f"LAMMPS {k}: {r['s_per_1000_steps']:.3f} s/1000 steps, Z {r['contacts_per_grain']:.2f}",
                      flush=True)
        doc["shaped"] = rows
        doc["clump_iou"] = iou
        mpi = []
        if have_lammps:
            for n_procs in (1, 2):
                r = run_lammps(lib, v0, clumps[10], dt, args.steps, os.path.join(work, f"mpi{n_procs}"), n_procs)
                mpi.append(r)
                print(f"LAMMPS 10-sphere on {n_procs} rank(s): {r['s_per_1000_steps']:.3f} s/1000 steps", flush=True)
            mpi[1]["speedup"] = mpi[0]["wall_s"] / mpi[1]["wall_s"]
        doc["mpi"] = mpi
    finally:
        shutil.rmtree(work, ignore_errors=True)
    doc["spheres"] = {"skipped": "--no-spheres"} if args.no_spheres else sphere_section(args.quick)
    doc["total_wall_s"] = time.time() - t_start
    doc["load_average_end"] = list(os.getloadavg())
    write_json(args.out + ".json", doc)
    atomic_write_text(args.out + ".md", markdown(doc))
    print(f"wrote {args.out}.json and {args.out}.md ({doc['total_wall_s']:.0f} s)")
    return 0


def markdown(doc):
    s = doc["settings"]
    cal = doc["calibration"]["calibration_s"]
    out = ["# Side by side with the peer DEM codes (`scripts/bench_peers.py`)", "",
           f"One thread, one run each, {s['grains']} grains of about {1e3 * s['size_m']:g} mm ({s['unique_shapes']} "
           f"distinct PSE shapes) on a dense grid, each starting at 0.5 m/s down plus a random 0.5 m/s, "
           f"onto a floor inside four walls (YADE: floor only); the same dt "
           f"({s['dt']:.3g} s), {s['steps']} steps, E {s['material']['young']:g} Pa, nu {s['material']['poisson']}, "
           f"friction {s['material']['friction']}, restitution {s['material']['restitution']} in every code. "
           f"Machine calibration {cal:.3f} s (`machine_calibration()`, same run); LAMMPS "
           f"{doc['lammps'].get('version', doc['lammps'].get('missing'))}. Shared 2-core machine: timings are noisy"
           + (f" (1-minute load average {doc['load_average_start'][0]:.1f} at the start, "
              f"{doc['load_average_end'][0]:.1f} at the end)." if "load_average_end" in doc else "."),
           "", "## Shaped grains: exact PSEs in dem vs sphere clumps in YADE and LAMMPS", "",
           "| code | grains | s / 1000 steps | vs dem PSE | grain contacts / grain | shape IoU vs PSE |",
           "|---|---|---:|---:|---:|---:|"]
    ref = next(r for r in doc["shaped"] if r["code"] == "dem")["s_per_1000_steps"]
    for r in doc["shaped"]:
        out.append(f"| {r['code']} | {r['grains']} | {r['s_per_1000_steps']:.3f} | "
                   f"{r['s_per_1000_steps'] / ref:.2f}x | {r['contacts_per_grain']:.2f} | {r['mean_iou']:.3f} |")
    out += ["", "Contact laws: dem and LAMMPS Hertz-Mindlin with restitution damping; YADE's exporter uses its linear "
            "FrictPhys law with global damping 0.3 (same E, nu, friction; not the same law). IoU: mean over the "
            "distinct shapes of the inscribed clump against its PSE (2^16 QMC points; "
            + ", ".join(f"{k} spheres min {v['min']:.3f}" for k, v in doc["clump_iou"].items()) + ")."]
    if doc["mpi"]:
        out += ["", "## MPI: the LAMMPS export (10-sphere clumps) on 1 and 2 ranks", "",
                "| ranks | s / 1000 steps | speedup |", "|---:|---:|---:|"]
        for r in doc["mpi"]:
            out.append(f"| {r['ranks']} | {r['s_per_1000_steps']:.3f} | {r.get('speedup', 1.0):.2f}x |")
        out += ["", "Domain decomposition (`mpirun -np N lmp -in in.lammps`). Two things work against 2 ranks here: "
                "the machine is shared (the second rank competes with other jobs, and MPICH ranks busy-wait), and "
                "`fix rigid/small` needs every sphere of a body on its owner's rank, so the ghost cutoff is one body "
                "diameter plus the contact cutoff, a large share of a box only a few grains wide. This table is a "
                "lower bound of the speedup on a free machine and a larger box; MPI is how a run goes past one "
                "machine, not a way to speed up a small scene."]
    out += ["", "## Spheres: dem vs LAMMPS vs YADE (4000-sphere drop)", ""]
    sp = doc["spheres"]
    if "skipped" in sp:
        out.append(f"Not run: {sp['skipped']}.")
    else:
        from peers_spheres import markdown as sphere_markdown
        # the sphere module's own table (its title dropped: this section has one)
        out.append(sphere_markdown(sp["rows"]).split("\n", 2)[2])
    out += ["", f"Total wall time {doc['total_wall_s']:.0f} s.", ""]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
