"""DEM step-cost benchmark on dense packings at rest: particle-steps per second for spheres and PSEs at 500 and 5000
grains, the PSE/sphere cost ratio, and the time split broad phase / contacts / integration (paper Fig. 22B).

Packings. Each kind is gravity-settled with the engine in a box with the paper's section 6.1 parameters (PSEs of
Eq. 37 with eps in [0.4, 1.6], lx = 0.1 m, ly, lz in [0.02, 0.1] m, e in [0.2, 0.8]; density 2650, kn = 1e5 N/m,
kt = 7e4 N/m, friction 0.1; frictionless walls 10x stiffer; local damping 0.3; dt = 5e-5 s). The spheres are the
volume-equivalent spheres of the same PSE rows. Grains are dropped from a jittered grid of cells one largest bounding
diameter wide (uniform random orientations) into a box whose floor is sized for a bed about ``--depth`` mean grain
sizes deep, and stepped until every grain is at rest (max speed below 1% of sqrt(g d), d the mean size) or a step cap
is reached. The settled state is saved as a checkpoint under ``build/bench_dem/`` (not committed; reused by later
runs unless ``--resettle``), and the timed runs restart from it: ``--steps`` steps per run, ``--repeats`` runs
interleaved over the configurations, the median reported. Reported per packing: contacts per grain, overlap relative
to the smaller half-axis of the pair (median, 90th percentile), narrow-phase support calls per call, us per
particle-step, the time split and the PSE/sphere ratio. Writes ``benchmarks/dem.json`` and ``benchmarks/dem.md``.

    python scripts/bench_dem.py [--sizes 500 5000] [--steps 200] [--repeats 3] [--threads 1] [--resettle]
"""
import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import dem  # noqa: E402
from dem.demo import paper_shapes  # noqa: E402
from morpho._atomic import atomic_write_text  # noqa: E402
from morpho.mass import mass_properties_batch  # noqa: E402
from morpho.transforms import random_quaternions  # noqa: E402

BUILD = os.path.join(REPO, "build", "bench_dem")
DT = 5e-5
GRAIN = dict(density=2650.0, kn=1e5, kt=7e4, friction=0.1)
WALL = dict(density=2650.0, kn=1e6, kt=7e5, friction=0.0)


def packing_rows(kind, n, seed=0):
    """(n, 8) rows: the paper's PSEs, or their volume-equivalent spheres."""
    P = paper_shapes(n, seed=seed)
    if kind == "pse":
        return P
    r = (3.0 * mass_properties_batch(P, 1.0)["volume"] / (4.0 * np.pi)) ** (1.0 / 3.0)
    return np.column_stack([np.repeat(r[:, None], 6, axis=1), np.ones((n, 2))])


TILE_BASE = 500
TILE_LAYOUT = (2, 5)


def checkpoint_path(kind, n, seed=0):
    """Settled checkpoint of ``n`` grains: direct gravity settle, or (``n`` = 10 x 500) the tiled 500 packing."""
    if n == TILE_BASE * TILE_LAYOUT[0] * TILE_LAYOUT[1]:
        return os.path.join(BUILD, f"{kind}_{n}_s{seed}_tile{TILE_LAYOUT[0]}x{TILE_LAYOUT[1]}.npz")
    return os.path.join(BUILD, f"{kind}_{n}_s{seed}.npz")


def _run_to_rest(sim, rest, max_steps, chunk, min_steps, label, log, vmax=np.inf):
    """Step ``sim`` in chunks until its max speed is below ``rest`` (after at least ``min_steps``) or ``max_steps``
    are done; ``vmax`` is the max speed at entry (inf: run at least one chunk). Returns (steps, max speed, wall s)."""
    t0 = time.perf_counter()
    done = 0
    while done < max_steps and not (vmax < rest and done >= min_steps):
        sim.run(chunk, progress=False)
        done += chunk
        vmax = float(np.linalg.norm(sim.velocities, axis=1).max())
        log(f"{label}: step {done}, max speed {vmax:.3g} (rest < {rest:.3g}), {time.perf_counter() - t0:.0f} s")
    return done, vmax, time.perf_counter() - t0


def tile(kind, seed=0, base=TILE_BASE, layout=TILE_LAYOUT, relax_chunk=500, relax_min=1000, relax_max=8000,
         log=print):
    """The settled ``base`` packing copied ``layout`` (nx, ny) times side by side in a box nx x ny times wider
    (interior walls removed, particle contacts and their history copied, wall contacts kept for the outer walls),
    then relaxed until at rest (at least ``relax_min`` steps, at most ``relax_max``); saves the checkpoint."""
    src = checkpoint_path(kind, base, seed)
    if not os.path.exists(src):
        settle(kind, base, seed=seed, log=log)
    with open(src[:-4] + ".json") as fh:
        info = json.load(fh)
    with np.load(src, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    nx, ny = layout
    hi = np.array(info["box_hi"], dtype=float)
    W = hi[:2]
    m = len(d["p_x"])
    ntile = nx * ny
    shifts = np.array([[ix * W[0], iy * W[1], 0.0] for iy in range(ny) for ix in range(nx)])
    out = {}
    for k, v in d.items():
        if k.startswith("p_"):
            out[k] = np.concatenate([v] * ntile)
    out["p_x"] = np.concatenate([d["p_x"] + s for s in shifts])
    out["c_xref"] = np.concatenate([d["c_xref"] + s for s in shifts])
    hi_new = np.array([nx * W[0], ny * W[1], hi[2]])
    pl_p = d["pl_p"].copy()
    for w in range(len(pl_p)):
        if np.any(pl_p[w] != 0.0):
            pl_p[w] = hi_new
    out.update({k: d[k] for k in ("pl_p", "pl_n", "pl_v", "pl_mat", "pl_F", "tri", "tri_v", "tri_mat", "tri_F",
                                 "c_pl_disp", "c_tri_disp", "meta")})
    out["pl_p"] = pl_p
    # contacts: particle pairs in every tile; a wall contact only where that wall is still a boundary of the tile
    # (walls 0/1: x lo/hi, 2/3: y lo/hi, 4/5: floor/top, the order of Simulation.add_box)
    ck = d["c_kind"]
    keys = [k for k in d if k.startswith("c_") and k not in ("c_xref", "c_pl_disp", "c_tri_disp", "c_motion")]
    if "c_motion" in d:
        # per-particle motion bounds (the proofs they carry are dropped by the rebuild below)
        out["c_motion"] = np.zeros(m * ntile)
    parts = {k: [] for k in keys}
    for t, (iy, ix) in enumerate([(iy, ix) for iy in range(ny) for ix in range(nx)]):
        outer = {0: ix == 0, 1: ix == nx - 1, 2: iy == 0, 3: iy == ny - 1, 4: True, 5: True}
        keep = (ck == 0) | np.array([ck[c] != 0 and outer.get(int(d["c_j"][c]), True) for c in range(len(ck))])
        for k in keys:
            v = d[k][keep]
            if k == "c_i":
                v = v + t * m
            elif k == "c_j":
                v = np.where(ck[keep] == 0, v + t * m, v)
            elif k == "c_point":
                v = v + shifts[t]
            parts[k].append(v)
    for k in keys:
        out[k] = np.concatenate(parts[k])
    os.makedirs(BUILD, exist_ok=True)
    path = checkpoint_path(kind, m * ntile, seed)
    tmp = path[:-4] + "_unrelaxed.npz"
    np.savez(tmp, **out)
    sim = dem.Simulation.load_checkpoint(tmp)
    os.remove(tmp)
    sim._engine.request_rebuild()   # pairs across the former interior walls enter the candidate list
    rest = info["rest_speed"]
    done, vmax, wall = _run_to_rest(sim, rest, relax_max, relax_chunk, relax_min, f"relax tiled {kind} {m * ntile}",
                                    log)
    sim.save_checkpoint(path)
    lo = np.zeros(3)
    summary = {"kind": kind, "n": m * ntile, "seed": seed, "steps": done, "wall_s": wall, "max_speed": vmax,
               "rest_speed": rest, "at_rest": bool(vmax < rest), "box_hi": hi_new.tolist(),
               "grid": [nx * info["grid"][0], ny * info["grid"][1], info["grid"][2]], "mean_size": info["mean_size"],
               "method": f"settled {base} packing tiled {nx} x {ny}, relaxed {done} steps",
               "outside": int(np.sum(np.any((sim.positions < lo) | (sim.positions > hi_new), axis=1)))}
    with open(path[:-4] + ".json", "w") as fh:
        json.dump(summary, fh, indent=1)
    return summary


def relax_more(kind, n, max_steps, seed=0, chunk=2000, log=print):
    """Continue the relaxation of a saved packing until it is at rest (max speed below its rest speed) or
    ``max_steps`` more steps; the checkpoint and its summary are updated (``steps`` and ``wall_s`` accumulate)."""
    path = checkpoint_path(kind, n, seed)
    with open(path[:-4] + ".json") as fh:
        info = json.load(fh)
    sim = dem.Simulation.load_checkpoint(path)
    rest = info["rest_speed"]
    done, vmax, wall = _run_to_rest(sim, rest, max_steps, chunk, 0, f"relax {kind} {n} (more)", log,
                                    vmax=float(np.linalg.norm(sim.velocities, axis=1).max()))
    sim.save_checkpoint(path)
    hi = np.array(info["box_hi"])
    info.update({"steps": info["steps"] + done, "wall_s": info["wall_s"] + wall,
                 "max_speed": vmax, "at_rest": bool(vmax < rest),
                 "outside": int(np.sum(np.any((sim.positions < 0.0) | (sim.positions > hi), axis=1)))})
    if done:
        info["method"] = info.get("method", "") + f", then {done} more steps"
    atomic_write_text(path[:-4] + ".json", json.dumps(info, indent=1))
    return info


def drop_scene(kind, n, seed=0, depth=5.0, threads=1, accuracy="balanced"):
    """The drop of the settling runs (module docstring) before its first step: ``(sim, lo, hi, grid, size)``, the
    box corners, the drop grid (k, k, nz) and the mean volume-equivalent size."""
    rows = packing_rows(kind, n, seed)
    sim = dem.Simulation(dt=DT, gravity=(0, 0, -9.81), damping=0.3, threads=threads, accuracy=accuracy)
    mat = dem.Material(name="grains", **GRAIN)
    vol = mass_properties_batch(rows, 1.0)["volume"]
    size = float(np.mean((6.0 * vol / np.pi) ** (1.0 / 3.0)))
    # bounding radii about the mass centres (the engine's), for the drop grid
    probe = dem.Simulation(dt=DT)
    probe.add_particles(rows, np.zeros((n, 3)), material=mat)
    rb = probe.bounding_radii
    cell = 2.0 * float(rb.max()) * 1.02
    side = math.sqrt(float(vol.sum()) / (0.6 * depth * size))
    k = max(2, int(math.ceil(side / cell)))
    nz = int(math.ceil(n / (k * k)))
    lo = np.zeros(3)
    hi = np.array([k * cell, k * cell, (nz + 1) * cell])
    rng = np.random.default_rng(seed + 17)
    ii, jj, kk = np.meshgrid(np.arange(k), np.arange(k), np.arange(nz), indexing="ij")
    idx = np.column_stack([ii.ravel(), jj.ravel(), kk.ravel()])
    idx = idx[np.lexsort((idx[:, 0], idx[:, 1], idx[:, 2]))][:n]
    pos = (idx + 0.5) * cell + rng.uniform(-0.005, 0.005, (n, 3)) * cell
    sim.add_particles(rows, pos, random_quaternions(n, seed=seed + 1), material=mat)
    sim.add_box(lo, hi, material=dem.Material(name="walls", **WALL))
    return sim, lo, hi, (k, k, nz), size


def settle(kind, n, seed=0, depth=5.0, threads=1, chunk=2000, max_steps=80000, accuracy="balanced", log=print):
    """Gravity-settle ``n`` grains of ``kind`` and save the checkpoint; returns the settling summary."""
    sim, lo, hi, (k, _, nz), size = drop_scene(kind, n, seed, depth, threads, accuracy)
    rest = 0.01 * math.sqrt(9.81 * size)
    done, vmax, wall = _run_to_rest(sim, rest, max_steps, chunk, 4 * chunk, f"settle {kind} {n}", log)
    os.makedirs(BUILD, exist_ok=True)
    path = checkpoint_path(kind, n, seed)
    sim.save_checkpoint(path)
    summary = {"kind": kind, "n": n, "seed": seed, "steps": done, "wall_s": wall, "max_speed": vmax,
               "rest_speed": rest, "at_rest": bool(vmax < rest), "box_hi": hi.tolist(), "grid": [k, k, nz],
               "mean_size": size, "method": "gravity settle from a jittered grid",
               "outside": int(np.sum(np.any((sim.positions < lo) | (sim.positions > hi), axis=1)))}
    with open(path[:-4] + ".json", "w") as fh:
        json.dump(summary, fh, indent=1)
    return summary


def _pair_stats(sim):
    """Contacts per grain, overlap / smaller half-axis of the pair (median, p90), for particle-particle contacts."""
    c = sim.contacts()
    sel = c["kind"] == 0
    sh = sim.shapes
    rmin = sh[:, :6].min(axis=1)
    ov = c["overlap"][sel] / np.minimum(rmin[c["i"][sel]], rmin[c["j"][sel]])
    return {"contacts_per_grain": float(sel.sum()) / sim.n_particles,
            "wall_contacts_per_grain": float((~sel).sum()) / sim.n_particles,
            "overlap_rel_p50": float(np.median(ov)) if len(ov) else 0.0,
            "overlap_rel_p90": float(np.percentile(ov, 90)) if len(ov) else 0.0,
            "overlap_rel_max": float(ov.max()) if len(ov) else 0.0}


def measure(kind, n, steps, threads=1, seed=0, prefilter=None, tolerances=None, reuse=True, warmup=20):
    """One timed run of ``steps`` steps restarted from the settled checkpoint, after ``warmup`` untimed steps (the
    proofs reused across steps with ``reuse`` are not part of the checkpoints written before they existed; the
    warm-up also fills the caches of both configurations alike)."""
    sim = dem.Simulation.load_checkpoint(checkpoint_path(kind, n, seed))
    if threads != sim.threads or prefilter is not None or tolerances is not None or reuse != sim.reuse:
        # engine options are not part of the physical state: rebuild the engine from the checkpoint state
        sim.threads = threads
        if prefilter is not None:
            sim.prefilter = bool(prefilter)
        if tolerances is not None:
            sim.tolerances.update(tolerances)
        sim.reuse = bool(reuse)
        sim._dirty = True
    if warmup:
        sim.run(warmup, progress=False)
    stats = _pair_stats(sim)
    sim.reset_timings()
    t0 = time.perf_counter()
    sim.run(steps, progress=False)
    wall = time.perf_counter() - t0
    tm = sim.timings()
    st = sim.stage_counts()["pair"]
    tot = tm["t_broad"] + tm["t_contact"] + tm["t_integrate"]
    narrow = st["narrow_separated"] + st["narrow_contact"]
    calls = st["support_calls_separated"] + st["support_calls_contact"]
    out = {"n": n, "kind": kind, "prefilter": sim.prefilter, "reuse": sim.reuse, "steps": steps, "wall_s": wall,
           "particle_steps_per_s": n * steps / wall, "us_per_particle_step": 1e6 * wall / (n * steps),
           "split": {"broad": tm["t_broad"] / tot, "contact": tm["t_contact"] / tot,
                     "integration": tm["t_integrate"] / tot},
           "narrow_calls_per_grain_step": narrow / (n * steps),
           "support_calls_per_narrow_call": calls / narrow if narrow else 0.0,
           "support_calls_per_contact": st["support_calls_contact"] / max(1, st["narrow_contact"]),
           "candidates": tm["n_candidates"], "rebuilds": tm["nbuild"], "stages": st}
    out.update(stats)
    after = _pair_stats(sim)
    out["contacts_per_grain_end"] = after["contacts_per_grain"]
    return out


def _median_run(runs):
    """The run with the median time of a list of repeats (its other fields are reported with it)."""
    runs = sorted(runs, key=lambda r: r["us_per_particle_step"])
    med = dict(runs[len(runs) // 2])
    med["repeats_us_per_particle_step"] = [r["us_per_particle_step"] for r in runs]
    return med


STAGES = [("gap_skip", "skipped: gap proved earlier > motion since (reuse)"),
          ("bounding_sphere", "bounding spheres"),
          ("direction_bound", "box/ellipsoid bound along cached (before the boxes) or centre direction (after)"),
          ("obb", "oriented boxes (15-axis SAT)"),
          ("cached_direction", "cached separating direction (2 support calls)"),
          ("narrow_separated", "narrow phase: separated"), ("narrow_contact", "narrow phase: contact")]


def cluster_drift(accuracy, steps=100000):
    """Worst |E/E0 - 1| of the frictionless undamped 8-PSE cluster of tests/test_engine.py over ``steps``."""
    rng = np.random.default_rng(3)
    P = paper_shapes(8, seed=4, eps_range=(0.7, 1.4))
    g = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)]) * 0.12 + 0.07
    sim = dem.Simulation(dt=5e-5, gravity=(0, 0, 0), accuracy=accuracy)
    sim.add_particles(P, g, random_quaternions(8, seed=5), material=dem.Material(density=2650, kn=1e5),
                      velocities=rng.normal(0, 0.3, (8, 3)), angular_velocities=rng.normal(0, 5, (8, 3)))
    sim.add_box((0, 0, 0), (0.31, 0.31, 0.31), material=dem.Material(kn=1e6))
    e0 = sim.energies()["total"]
    worst = 0.0
    for _ in range(100):
        sim.run(steps // 100, progress=False)
        worst = max(worst, abs(sim.energies()["total"] / e0 - 1))
    return worst


def accuracy_sweep(n, steps, repeats, threads=1, drift_steps=100000):
    """Step cost of the settled PSE packing and energy drift of the cluster for each accuracy preset."""
    from dem.simulation import ACCURACY_PRESETS
    runs = {a: [] for a in ACCURACY_PRESETS}
    for _ in range(repeats):
        for a in ACCURACY_PRESETS:
            runs[a].append(measure("pse", n, steps, threads, tolerances=dict(ACCURACY_PRESETS[a])))
    out = []
    for a, rs in runs.items():
        r = _median_run(rs)
        out.append({"accuracy": a, "e_l": ACCURACY_PRESETS[a]["e_l"], "us_per_particle_step": r["us_per_particle_step"],
                    "repeats_us_per_particle_step": r["repeats_us_per_particle_step"],
                    "support_calls_per_contact": r["support_calls_per_contact"],
                    "cluster_drift": cluster_drift(a, drift_steps) if drift_steps else None})
        print(json.dumps(out[-1]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 5000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--depth", type=float, default=5.0, help="bed depth of the settled packings, in grain sizes")
    ap.add_argument("--resettle", action="store_true", help="settle again even if a checkpoint exists")
    ap.add_argument("--settle-only", action="store_true")
    ap.add_argument("--relax-more", type=int, default=0,
                    help="continue relaxing saved packings that are not at rest by up to this many steps")
    ap.add_argument("--settle-threads", type=int, default=1)
    ap.add_argument("--kinds", nargs="+", default=["sphere", "pse"])
    ap.add_argument("--no-prefilter-run", action="store_true", help="skip the PSE run without the prefilter")
    ap.add_argument("--no-reuse-runs", action="store_true", help="skip the runs without proof reuse")
    ap.add_argument("--sweep-size", type=int, default=500, help="grains of the accuracy sweep (0: skip it)")
    ap.add_argument("--drift-steps", type=int, default=100000)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks"))
    args = ap.parse_args(argv)
    settled = {}
    for n in args.sizes:
        for kind in args.kinds:
            p = checkpoint_path(kind, n)
            if args.resettle or not os.path.exists(p):
                if n == TILE_BASE * TILE_LAYOUT[0] * TILE_LAYOUT[1]:
                    tile(kind)
                else:
                    settle(kind, n, depth=args.depth, threads=args.settle_threads)
            with open(p[:-4] + ".json") as fh:
                settled[f"{kind}_{n}"] = json.load(fh)
            if args.relax_more and not settled[f"{kind}_{n}"]["at_rest"]:
                settled[f"{kind}_{n}"] = relax_more(kind, n, args.relax_more)
    if args.settle_only:
        return 0
    res = []
    # (kind, prefilter, reuse); the first of each kind is the default configuration
    configs = [("sphere", True, True), ("pse", True, True)]
    if not args.no_reuse_runs:
        configs += [("sphere", True, False), ("pse", True, False)]
    if not args.no_prefilter_run:
        configs += [("pse", False, False)]
    for n in args.sizes:
        runs = {c: [] for c in configs}
        for _ in range(args.repeats):
            for kind, pre, reuse in configs:
                steps = args.steps if kind == "pse" else args.steps * 4
                r = measure(kind, n, steps, args.threads, prefilter=pre, reuse=reuse)
                runs[(kind, pre, reuse)].append(r)
                print(json.dumps({k: r[k] for k in ("n", "kind", "prefilter", "reuse", "us_per_particle_step",
                                                    "support_calls_per_narrow_call")}), flush=True)
        res += [_median_run(runs[c]) for c in configs]

    def pick(n, kind, pre=True, reuse=True):
        got = [r for r in res if r["n"] == n and r["kind"] == kind and r["prefilter"] == pre and r["reuse"] == reuse]
        return got[0] if got else None

    ratios, ratios_off, ratios_noreuse, ratios_best = {}, {}, {}, {}
    for n in args.sizes:
        s = pick(n, "sphere")
        p = pick(n, "pse")
        ratios[str(n)] = p["us_per_particle_step"] / s["us_per_particle_step"]
        # against the fastest sphere configuration measured (the sphere path may not gain from the reuse)
        sbest = min((r for r in res if r["n"] == n and r["kind"] == "sphere"), key=lambda r: r["us_per_particle_step"])
        ratios_best[str(n)] = p["us_per_particle_step"] / sbest["us_per_particle_step"]
        p1 = pick(n, "pse", True, False)
        s1 = pick(n, "sphere", True, False)
        if p1 and s1:
            ratios_noreuse[str(n)] = p1["us_per_particle_step"] / s1["us_per_particle_step"]
        p0 = pick(n, "pse", False, False)
        if p0:
            ratios_off[str(n)] = p0["us_per_particle_step"] / (s1 or s)["us_per_particle_step"]
    sweep = accuracy_sweep(args.sweep_size, args.steps, args.repeats, args.threads, args.drift_steps) \
        if args.sweep_size else []
    out = {"results": res, "settled": settled, "accuracy_sweep": sweep, "pse_over_sphere_cost": ratios,
           "pse_over_fastest_sphere_cost": ratios_best, "pse_over_sphere_cost_without_reuse": ratios_noreuse,
           "pse_over_sphere_cost_without_prefilter_and_reuse": ratios_off, "threads": args.threads,
           "repeats": args.repeats,
           "steps": args.steps,
           "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                       "cores": os.cpu_count()}}
    os.makedirs(args.out, exist_ok=True)
    atomic_write_text(os.path.join(args.out, "dem.json"), json.dumps(out, indent=1))
    md = ["# DEM step cost", "",
          f"`scripts/bench_dem.py`, {args.threads} thread(s), shared {os.cpu_count()}-core machine (timings are "
          f"noisy: median of {args.repeats} interleaved repeats, all repeats in `dem.json`). Packings at rest, "
          "gravity-settled with the engine (paper section 6.1 parameters: kn 1e5, kt 7e4, friction 0.1, "
          "frictionless walls kn 1e6, local damping 0.3, dt 5e-5 s, gravity on); each timed run restarts from the "
          f"settled checkpoint, runs 20 untimed steps, then {args.steps} timed steps (spheres {4 * args.steps}). "
          "Spheres: the "
          "volume-equivalent spheres of the same PSE rows; default contact accuracy (balanced).", "",
          "Settled packings:", "",
          "| packing | settle steps | settle wall (s) | at rest | max speed (m/s) | bed grid |", "|---|---|---|---|---|---|"]
    for key, s in settled.items():
        md.append(f"| {key} | {s['steps']} | {s['wall_s']:.0f} | {s['at_rest']} | {s['max_speed']:.2g} | "
                  f"{s['grid'][0]} x {s['grid'][1]} x {s['grid'][2]} |")
    md += ["", "5000-grain packings: the settled 500 packing tiled 2 x 5 in a box 2 x 5 times wider (interior walls "
           "removed, contacts and history copied) and relaxed until at rest (column `settle steps`: relax steps).",
           "", "Columns `prefilter` (exact cheap rejections before the narrow phase) and `reuse` (proofs reused across "
           "steps with per-particle motion bounds: gap skips, overlap certificates, seed searches; "
           "`Simulation(reuse=...)`); the first row of each kind is the default.", "",
           "| grains | kind | prefilter | reuse | us / particle-step | particle-steps/s | contacts / grain (+ walls) | "
           "overlap / smaller half-axis p50 (p90) | narrow calls / grain-step | support calls / narrow call | "
           "broad | contact | integration |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        md.append(f"| {r['n']} | {r['kind']} | {'on' if r['prefilter'] else 'off'} | {'on' if r['reuse'] else 'off'} | "
                  f"{r['us_per_particle_step']:.3g} | {r['particle_steps_per_s']:.3g} | "
                  f"{r['contacts_per_grain']:.2f} (+{r['wall_contacts_per_grain']:.2f}) | "
                  f"{100 * r['overlap_rel_p50']:.2f}% ({100 * r['overlap_rel_p90']:.2f}%) | "
                  f"{r['narrow_calls_per_grain_step']:.2f} | {r['support_calls_per_narrow_call']:.2f} | "
                  f"{100 * r['split']['broad']:.1f}% | {100 * r['split']['contact']:.1f}% | "
                  f"{100 * r['split']['integration']:.1f}% |")
    md += ["", "| grains | PSE / sphere step cost (defaults) | PSE / fastest sphere configuration | "
           "both without reuse | PSE without prefilter and reuse / sphere without reuse |", "|---|---|---|---|---|"]
    md += [f"| {n} | {ratios[n]:.2f}x | {ratios_best[n]:.2f}x | "
           + (f"{ratios_noreuse[n]:.2f}x" if n in ratios_noreuse else "-") + " | "
           + (f"{ratios_off[n]:.2f}x" if n in ratios_off else "-") + " |" for n in ratios]
    md += ["", "How the PSE candidate pairs (Verlet list) were decided, fraction of all evaluations "
           "(default configuration):", "", "| stage | " + " | ".join(str(n) for n in args.sizes) + " |",
           "|---|" + "---|" * len(args.sizes)]
    pse = [pick(n, "pse") for n in args.sizes]
    for key, label in STAGES:
        row = []
        for r in pse:
            st = r["stages"]
            tot = sum(st[k] for k, _ in STAGES)
            row.append(f"{100 * st[key] / tot:.1f}%")
        md.append(f"| {label} | " + " | ".join(row) + " |")
    md.append("| narrow-phase support calls per contact | " +
              " | ".join(f"{r['support_calls_per_contact']:.2f}" for r in pse) + " |")
    md.append("| contacts accepted on a carried certificate (no radial distances) | " +
              " | ".join(f"{100 * r['stages']['certificates_reused'] / max(1, r['stages']['narrow_contact']):.1f}%"
                         for r in pse) + " |")
    md.append("| deep-contact seed searches run / skipped (per 1000 contacts) | " +
              " | ".join(f"{1000 * r['stages']['seed_searches_run'] / max(1, r['stages']['narrow_contact']):.2f} / "
                         f"{1000 * r['stages']['seed_searches_skipped'] / max(1, r['stages']['narrow_contact']):.2f}"
                         for r in pse) + " |")
    if sweep:
        md += ["", f"Accuracy presets (`Simulation(accuracy=...)`, collinearity tolerance e_l of the narrow phase): "
               f"step cost of the settled {args.sweep_size}-PSE packing (median of {args.repeats}) and the worst "
               "total-energy drift of the frictionless undamped 8-PSE cluster of `tests/test_engine.py` over "
               f"{args.drift_steps} steps (dt 5e-5 s):", "",
               "| accuracy | e_l | us / particle-step | support calls / contact | cluster energy drift |",
               "|---|---|---|---|---|"]
        md += [f"| {r['accuracy']} | {r['e_l']:.0e} | {r['us_per_particle_step']:.3g} | "
               f"{r['support_calls_per_contact']:.2f} | "
               + (f"{100 * r['cluster_drift']:.3f}% |" if r["cluster_drift"] is not None else "- |") for r in sweep]
    md += ["", "Paper: PSE steps cost 6-7x spheres, contacts 97% of the time.", "",
           "Hand-written notes on these runs (what changed, instruction counts, what is left): `dem_notes.md`.", ""]
    atomic_write_text(os.path.join(args.out, "dem.md"), "\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
