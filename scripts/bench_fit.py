"""Benchmark of morpho.fit: time and accuracy of every preset, backend and cost on synthetic clouds with known truth
and on the snow CT grains. Writes ``benchmarks/fit.json``, ``benchmarks/fit.md`` and ``benchmarks/fit_pareto.png``.

Synthetic clouds: random PSEs from paper Table 1 group 1 (eps in [0.4, 1.6], l in [0.5, 2], e in [0.2, 0.8]),
uniform random pose, 2000 area-uniform surface points; conditions: clean; Gaussian noise of 1% and 2% of the mean
half-axis; 30% uniform outliers (of the total) in the cloud's bounding box grown by 25% per side; a 60% partial
view (the 60% of points facing a random direction). IoU: scrambled Sobol sampling (2^16 points) of the common box
of the fitted and the true solid.

Timing: whole fits incl. preprocessing, one process, run as a user runs them: the script does NOT set
``OMP_NUM_THREADS`` (the fit itself must not spin up thread pools). CPU time of the process
(``time.process_time``, robust to other jobs sharing the machine) and wall time (``FitResult.time``), medians per
preset at 2000 / 3000 / 5000 clean points (per grain the fastest of 3 runs of the deterministic fit; the IoUs are
computed after the timed fits, so the timed loop holds fits only), for the compiled LM backend (default), the Ceres backend with the
compiled model, and -- measured in the same run -- the Ceres backend with the NumPy reference model
(``kernel="numpy"``, the model of the previous version), so the speed-up is a ratio from one run. The machine's
calibration figure (``scripts/_common.machine_calibration``: a fixed single-threaded NumPy/SciPy workload) is
recorded in the JSON and the Markdown, so tables from different machines compare.

Bias and calibration (``--bias``, also part of a full run): RMS of the z-scores ``(fit - truth) / std`` around the
truth per parameter (8 shape parameters relabelled into the true frame, and the centre) for each preset, over 4
asymmetric shapes (different +/- half-axes on every axis, eps 0.4-1.6) x Gaussian noise 0.5 / 1 / 3% of the mean
half-axis x 500 / 2000 / 5000 points x random poses; ``accurate, refine=None`` is the accurate preset without its
bias-corrected orthogonal refinement (the previous version). ``benchmarks/fit_bias.md`` explains the numbers.

Usage: python scripts/bench_fit.py [--grains 20] [--timing-grains 15] [--snow PATH] [--quick] [--timing-only]
[--bias] [--bias-poses 6] [--profile]
"""
import argparse
import importlib
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine, machine_calibration  # noqa: E402

from morpho import PolySuperellipsoid  # noqa: E402
from morpho.fit import fit_points, solid_iou  # noqa: E402
from morpho.transforms import quaternion_to_matrix, random_quaternions  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "benchmarks")

PRESET_NAMES = ("fast", "balanced", "accurate")
GOALS_MS = {"fast": 5.0, "balanced": 15.0, "accurate": 30.0}  # issue 14: per grain at 3000 points, one core
CONFIGS = [  # (name, preset, options, conditions)
    ("fast", "fast", {}, None),
    ("balanced", "balanced", {}, None),
    ("accurate", "accurate", {}, None),
    ("fast/ceres", "fast", {"backend": "ceres"}, None),
    ("balanced/ceres", "balanced", {"backend": "ceres"}, None),
    ("accurate/ceres", "accurate", {"backend": "ceres"}, None),
    ("balanced/solina", "balanced", {"cost": "solina"}, ("clean", "noise2", "partial60")),
    ("balanced/inside_outside", "balanced", {"cost": "inside_outside"}, ("clean", "noise2", "partial60")),
    ("balanced/scipy", "balanced", {"backend": "scipy"}, ("clean", "noise2")),
]
CONDITIONS = ["clean", "noise1", "noise2", "outliers30", "partial60"]
TIMING_VARIANTS = [  # (name, options): default (compiled LM), pyceres + compiled model, pyceres + NumPy model
    ("lm", {}),
    ("ceres", {"backend": "ceres"}),
    ("ceres+numpy", {"backend": "ceres", "kernel": "numpy"}),
]


def make_cases(n, n_points=2000, seed=2024):
    rng = np.random.default_rng(seed)
    quats = random_quaternions(n, seed=seed + 1)
    cases = []
    for k in range(n):
        shape = PolySuperellipsoid.from_elongation_eccentricity(rng.uniform(0.5, 2, 3), rng.uniform(0.2, 0.8, 3),
                                                                *rng.uniform(0.4, 1.6, 2))
        rot = quaternion_to_matrix(quats[k])
        c = rng.normal(0, 2, 3)
        local = shape.sample_surface(n_points, seed=seed + k)
        world = local @ rot.T + c
        rs = np.mean(shape.radii)
        clouds = {"clean": world,
                  "noise1": world + 0.01 * rs * rng.normal(size=world.shape),
                  "noise2": world + 0.02 * rs * rng.normal(size=world.shape)}
        lo, hi = world.min(0), world.max(0)
        m = 0.25 * (hi - lo)
        n_out = int(round(0.3 / 0.7 * len(world)))
        clouds["outliers30"] = np.vstack([world, rng.uniform(lo - m, hi + m, (n_out, 3))])
        view = rng.normal(size=3)
        view /= np.linalg.norm(view)
        score = (world - c) @ view
        clouds["partial60"] = world[score >= np.quantile(score, 0.4)]
        cases.append({"truth": (shape, rot, c), "clouds": clouds})
    return cases


def run_synthetic(cases, configs, conditions):
    rows = []
    for name, preset, opts, conds in configs:
        for cond in conditions:
            if conds is not None and cond not in conds:
                continue
            modes = [False, True] if cond in ("outliers30", "partial60") else [False]
            if conds is not None:
                modes = [False]
            for robust in modes:
                ious, times, verr, conv, cpu, fits = [], [], [], [], [], []
                for case in cases:
                    t0 = time.process_time()
                    r = fit_points(case["clouds"][cond], preset, robust=robust, **opts)
                    cpu.append(time.process_time() - t0)
                    fits.append(r)
                # scored after the timed fits (see run_timing)
                for r, case in zip(fits, cases):
                    ious.append(solid_iou(r, case["truth"]))
                    times.append(r.time)
                    verr.append((r.shape.volume - case["truth"][0].volume) / case["truth"][0].volume)
                    conv.append(r.converged)
                row = {"config": name, "preset": preset, "options": opts, "condition": cond, "robust": robust,
                       "n": len(cases), "iou_median": float(np.median(ious)),
                       "iou_p10": float(np.percentile(ious, 10)), "iou_mean": float(np.mean(ious)),
                       "abs_volume_error_median": float(np.median(np.abs(verr))),
                       "time_median_ms": 1e3 * float(np.median(times)),
                       "time_p90_ms": 1e3 * float(np.percentile(times, 90)),
                       "cpu_median_ms": 1e3 * float(np.median(cpu)), "cpu_p90_ms": 1e3 * float(np.percentile(cpu, 90)),
                       "converged_fraction": float(np.mean(conv))}
                rows.append(row)
                print(f"{name:26s} {cond:10s} robust={robust!s:5s} IoU med {row['iou_median']:.4f} "
                      f"p10 {row['iou_p10']:.4f} cpu {row['cpu_median_ms']:.1f} ms wall {row['time_median_ms']:.1f} ms",
                      flush=True)
    return rows


BIAS_SHAPES = (  # asymmetric on every axis, eps over the range of sand grains (as tests/test_fit_uncertainty.py)
    ((1.0, 0.8, 0.7, 0.6, 0.45, 0.5), 0.7, 1.2),
    ((1.2, 0.7, 0.9, 0.55, 0.6, 0.35), 0.4, 1.6),
    ((0.9, 1.1, 0.5, 0.75, 0.7, 0.4), 1.6, 0.5),
    ((0.6, 0.85, 1.0, 0.7, 0.5, 0.65), 1.0, 0.8),
)
BIAS_NOISE = (0.005, 0.01, 0.03)
BIAS_POINTS = (500, 2000, 5000)
BIAS_CONFIGS = [("fast", "fast", {}), ("balanced", "balanced", {}), ("accurate", "accurate", {}),
                ("accurate, refine=None", "accurate", {"refine": None}),
                ("balanced, refine=orthogonal", "balanced", {"refine": "orthogonal"})]
BIAS_NAMES = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2", "cx", "cy", "cz")


def run_bias(poses=6, seed=7):
    """RMS z around the truth per parameter, per config: pooled, per noise level, per point count; mean z; CPU."""
    from morpho.fit import align_shape_parameters

    clouds = []
    for i, (radii, e1, e2) in enumerate(BIAS_SHAPES):
        shape = PolySuperellipsoid(radii, e1, e2)
        pool = shape.sample_surface(20000, seed=seed + i)
        scale = float(np.mean(shape.radii))
        for j, noise in enumerate(BIAS_NOISE):
            for k, n in enumerate(BIAS_POINTS):
                rng = np.random.default_rng([seed, i, j, k])
                for _ in range(poses):
                    q = rng.normal(size=4)
                    rot = quaternion_to_matrix(q / np.linalg.norm(q))
                    c = rng.normal(0.0, 1.0, 3)
                    pts = pool[rng.choice(len(pool), n, replace=False)] @ rot.T + c
                    clouds.append((shape, rot, c, pts + noise * scale * rng.normal(size=pts.shape), (i, j, k)))
    out = {}
    for name, preset, opts in BIAS_CONFIGS:
        z, cells, cpu = [], [], []
        for shape, rot, c, pts, cell in clouds:
            t0 = time.process_time()
            r = fit_points(pts, preset, **opts)
            cpu.append(time.process_time() - t0)
            est, cov, _ = align_shape_parameters(r, rot)
            std = np.r_[np.sqrt(np.diagonal(cov)), np.sqrt(np.diagonal(r.covariance)[8:11])]
            z.append((np.r_[est, r.center] - np.r_[shape.params, c]) / std)
            cells.append(cell)
        z, cells = np.array(z), np.array(cells)

        def rms(m):
            return np.sqrt(np.mean(z[m] ** 2, axis=0)).tolist()

        row = {"preset": preset, "options": opts, "n_fits": len(z), "rms_z": rms(slice(None)),
               "mean_z": z.mean(axis=0).tolist(), "cpu_median_ms": 1e3 * float(np.median(cpu)),
               "rms_z_by_noise": {str(v): rms(cells[:, 1] == j) for j, v in enumerate(BIAS_NOISE)},
               "rms_z_by_points": {str(v): rms(cells[:, 2] == k) for k, v in enumerate(BIAS_POINTS)},
               "rms_z_by_shape": {str(i): rms(cells[:, 0] == i) for i in range(len(BIAS_SHAPES))},
               "rms_z_by_cell": {f"{BIAS_NOISE[j]}/{BIAS_POINTS[k]}": rms((cells[:, 1] == j) & (cells[:, 2] == k))
                                 for j in range(len(BIAS_NOISE)) for k in range(len(BIAS_POINTS))}}
        out[name] = row
        print(f"bias {name:28s} RMS z " + " ".join(f"{v:.2f}" for v in row["rms_z"]) +
              f" | cpu {row['cpu_median_ms']:.1f} ms", flush=True)
    return {"poses": poses, "shapes": [list(r) + [e1, e2] for r, e1, e2 in BIAS_SHAPES], "noise": list(BIAS_NOISE),
            "points": list(BIAS_POINTS), "parameters": list(BIAS_NAMES), "configs": out}


def _z_stats(z):
    return {"mean": z.mean(axis=0), "spread": z.std(axis=0, ddof=1), "rms": np.sqrt(np.mean(z * z, axis=0))}


def _predicted_radial_bias(shape, noise, n=20000, seed=3):
    """Second-order bias of the radial-distance least squares at the truth (identity pose), physical units:
    ``dx = -(J^T J)^-1 sum_i [0.5 s^2 lap r_i J_i + 0.5 s^2 d/dx |grad_p r_i|^2]`` (the expected residual and the
    covariance of a residual with its own Jacobian), split into the two terms; on ``n`` noise-free points."""
    from morpho import _fit_model as fm

    pts = shape.sample_surface(n, seed=seed)
    x = np.r_[shape.params, np.zeros(6)]
    s2 = (noise * float(np.mean(shape.radii))) ** 2
    r, j = fm.evaluate_compiled(x, pts, np.eye(3), "radial", True)

    def gsum(xx):
        jj = fm.evaluate_compiled(xx, pts, np.eye(3), "radial", True)[1]
        return float(np.sum(jj[:, 8:11] ** 2))

    grad = np.empty(14)
    for k in range(14):
        dx = np.zeros(14)
        dx[k] = 1e-6
        grad[k] = (gsum(x + dx) - gsum(x - dx)) / 2e-6
    h = 1e-3 * float(np.mean(shape.radii))
    lap = -6.0 * r
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        lap += fm.evaluate_compiled(x, pts + e, np.eye(3), "radial", False)
        lap += fm.evaluate_compiled(x, pts - e, np.eye(3), "radial", False)
    lap /= h * h
    a = j.T @ j
    t_mean = -np.linalg.solve(a, j.T @ (0.5 * s2 * lap))
    t_grad = -np.linalg.solve(a, 0.5 * s2 * grad)
    g2 = np.sum(j[:, 8:11] ** 2, axis=1)
    return {"mean_term": t_mean, "gradient_norm_term": t_grad, "total": t_mean + t_grad,
            "mean_grad_norm2": float(np.mean(g2)), "p95_grad_norm2": float(np.percentile(g2, 95))}


def run_bias_diagnosis(poses=20, n_points=2000, noises=(0.01, 0.03), seed=11):
    """Where the bias comes from (benchmarks/fit_bias.md): z statistics of the radial fit (accurate without the
    refinement), of the first-order orthogonal refinement without the second-order offsets, and of the full
    refinement; the predicted second-order bias of the radial fit against its measured mean error; the scaling of
    the bias with the noise; the voxel downsampling's centroid shrinkage at 0.5% noise and 5000 points."""
    import morpho.fit.driver as F  # fit_points looks its steps up here
    from morpho import _fit_solvers as S
    from morpho.fit import align_shape_parameters

    def first_order_only(res, y, r0, lower, upper, sw, backend, kw):
        res = S.solve(backend, res.x, y, r0, "orthogonal", lower, upper, sw=sw, **kw)
        return res, np.zeros(len(y)), 0.0

    full = F.refine_orthogonal
    variants = [("radial (accurate, refine=None)", {"refine": None}, None),
                ("orthogonal, first order only", {}, first_order_only),
                ("orthogonal + second-order offsets (accurate)", {}, None)]
    out = {"poses": poses, "n_points": n_points, "shapes": {}}
    for i, (radii, e1, e2) in enumerate(BIAS_SHAPES[:3]):
        shape = PolySuperellipsoid(radii, e1, e2)
        pool = shape.sample_surface(40000, seed=seed + i)
        scale = float(np.mean(shape.radii))
        rec = {"shape": [list(radii), e1, e2]}
        for noise in noises:
            rng = np.random.default_rng([seed, i, int(noise * 1e4)])
            clouds = []
            for _ in range(poses):
                q = rng.normal(size=4)
                rot = quaternion_to_matrix(q / np.linalg.norm(q))
                c = rng.normal(0.0, 1.0, 3)
                pts = pool[rng.choice(len(pool), n_points, replace=False)] @ rot.T + c
                clouds.append((rot, c, pts + noise * scale * rng.normal(size=pts.shape)))
            for name, opts, patch in variants:
                if patch is not None:
                    F.refine_orthogonal = patch
                try:
                    z, err = [], []
                    for rot, c, pts in clouds:
                        r = fit_points(pts, "accurate", **opts)
                        est, cov, _ = align_shape_parameters(r, rot)
                        std = np.r_[np.sqrt(np.diagonal(cov)), np.sqrt(np.diagonal(r.covariance)[8:11])]
                        d = np.r_[est - shape.params, r.center - c]
                        z.append(d / std)
                        err.append(d)
                finally:
                    F.refine_orthogonal = full
                st = {k: v.tolist() for k, v in _z_stats(np.array(z)).items()}
                st["mean_error"] = np.mean(err, axis=0).tolist()
                st["sem_error"] = (np.std(err, axis=0, ddof=1) / np.sqrt(len(err))).tolist()
                rec[f"{noise}/{name}"] = st
                print(f"diag shape {i} noise {noise} {name:45s} mean z " + " ".join(f"{v:+.1f}" for v in st["mean"]) +
                      " | spread " + " ".join(f"{v:.2f}" for v in st["spread"]) + " | RMS " +
                      " ".join(f"{v:.2f}" for v in st["rms"]), flush=True)
            pred = _predicted_radial_bias(shape, noise)
            rec[f"{noise}/predicted_radial_bias"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                                    for k, v in pred.items()}
            print(f"diag shape {i} noise {noise} predicted radial bias (shape params) " +
                  " ".join(f"{v:+.5f}" for v in pred["total"][:8]) + " | measured " +
                  " ".join(f"{v:+.5f}" for v in rec[f"{noise}/radial (accurate, refine=None)"]["mean_error"][:8]) +
                  f" | mean |grad r|^2 {pred['mean_grad_norm2']:.3f}", flush=True)
        out["shapes"][str(i)] = rec
    # the voxel downsampling: 5000 points, 0.5% noise, accurate with cell centroids (as the other presets) or members
    vox = {}
    ds = F.voxel_downsample
    for name, force in (("cell centroids", True), ("one member per cell (accurate)", None)):
        if force:
            F.voxel_downsample = lambda p, t, rng, average=True: ds(p, t, rng, average=True)
        try:
            z = []
            for i, (radii, e1, e2) in enumerate(BIAS_SHAPES):
                shape = PolySuperellipsoid(radii, e1, e2)
                pool = shape.sample_surface(40000, seed=seed + i)
                rng = np.random.default_rng([seed, i, 5])
                for _ in range(max(4, poses // 2)):
                    q = rng.normal(size=4)
                    rot = quaternion_to_matrix(q / np.linalg.norm(q))
                    pts = pool[rng.choice(len(pool), 5000, replace=False)] @ rot.T
                    pts = pts + 0.005 * float(np.mean(shape.radii)) * rng.normal(size=pts.shape)
                    r = fit_points(pts, "accurate")
                    est, cov, _ = align_shape_parameters(r, rot)
                    z.append((est - shape.params) / np.sqrt(np.diagonal(cov)))
        finally:
            F.voxel_downsample = ds
        vox[name] = {k: v.tolist() for k, v in _z_stats(np.array(z)).items()}
        print(f"diag voxel {name:32s} mean z " + " ".join(f"{v:+.2f}" for v in vox[name]["mean"]) + " | RMS " +
              " ".join(f"{v:.2f}" for v in vox[name]["rms"]), flush=True)
    out["voxel_downsampling_0.5pct_5000"] = vox
    return out


def _bias_lines(doc):
    b = doc.get("bias")
    if not b:
        return []
    names = b["parameters"]
    L = ["", f"## Bias and calibration of the error bars (RMS of z = (fit - truth) / std around the truth; "
         f"{len(b['shapes'])} asymmetric shapes x noise {', '.join(f'{100 * v:g}%' for v in b['noise'])} x "
         f"{' / '.join(str(v) for v in b['points'])} points x {b['poses']} poses)", "",
         "1 = calibrated; above 1 the error bars are too small or the fit biased (the mean z is the bias in "
         "standard errors). `accurate, refine=None` is the accurate preset without its bias-corrected orthogonal "
         "refinement (the previous version). Why and how: `benchmarks/fit_bias.md`.", "",
         "| config | " + " | ".join(names) + " | max RMS z | max \\|mean z\\| | worst cell (noise/points: RMS z) | "
         "median CPU ms |", "|---|" + "---|" * (len(names) + 4)]
    for name, r in b["configs"].items():
        worst = max(r["rms_z_by_cell"].items(), key=lambda kv: max(kv[1]))
        L.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in r["rms_z"]) + f" | {max(r['rms_z']):.2f} | "
                 f"{max(abs(v) for v in r['mean_z']):.2f} | {worst[0]}: {max(worst[1]):.2f} | "
                 f"{r['cpu_median_ms']:.1f} |")
    L += ["", "Max RMS z over the parameters per noise level and point count:", "",
          "| config | " + " | ".join(f"noise {k}" for k in next(iter(b["configs"].values()))["rms_z_by_noise"]) +
          " | " + " | ".join(f"{k} points" for k in next(iter(b["configs"].values()))["rms_z_by_points"]) + " |",
          "|---|" + "---|" * (len(b["noise"]) + len(b["points"]))]
    for name, r in b["configs"].items():
        L.append(f"| {name} | " + " | ".join(f"{max(v):.2f}" for v in r["rms_z_by_noise"].values()) + " | " +
                 " | ".join(f"{max(v):.2f}" for v in r["rms_z_by_points"].values()) + " |")
    return L


def run_timing(cases, sizes=(2000, 3000, 5000), repeats=3):
    """Median over the grains of the fastest of ``repeats`` runs, CPU and wall ms per grain on clean clouds of each
    size, per preset and timing variant.

    The variants run interleaved grain by grain, so a change of the machine's load hits all of them alike; the
    fastest of a few runs of the same (deterministic) fit removes transient slowdowns of the shared VM, which
    moved the medians of whole runs by up to 50%."""
    out = {}
    for n_pts in sizes:
        clouds = []
        for k, case in enumerate(cases):
            shape, rot, c = case["truth"]
            clouds.append(shape.sample_surface(n_pts, seed=1000 + k) @ rot.T + c)
        for preset in PRESET_NAMES:
            cpu = {v: [] for v, _ in TIMING_VARIANTS}
            wall = {v: [] for v, _ in TIMING_VARIANTS}
            iou = {v: [] for v, _ in TIMING_VARIANTS}
            fits = {v: [] for v, _ in TIMING_VARIANTS}
            for cloud in clouds:
                best_c = {v: np.inf for v, _ in TIMING_VARIANTS}
                best_w = dict(best_c)
                last = {}
                for _ in range(repeats):  # the fastest of a few runs: a transient slowdown of the VM is not the fit
                    for v, opts in TIMING_VARIANTS:
                        t0, w0 = time.process_time(), time.perf_counter()
                        last[v] = fit_points(cloud, preset, **opts)
                        best_c[v] = min(best_c[v], time.process_time() - t0)
                        best_w[v] = min(best_w[v], time.perf_counter() - w0)
                for v, _ in TIMING_VARIANTS:
                    cpu[v].append(best_c[v])
                    wall[v].append(best_w[v])
                    fits[v].append(last[v])
            # scored after the timed loop, so that it holds fits only (the IoU's large array operations, possibly
            # multi-threaded BLAS, would otherwise run between the timed fits and could be charged to them)
            for v, _ in TIMING_VARIANTS:
                iou[v] = [solid_iou(r, case["truth"], n_points=2 ** 14) for r, case in zip(fits[v], cases)]
            for v, _ in TIMING_VARIANTS:
                key = f"{preset}/{v}/{n_pts}"
                out[key] = {"preset": preset, "variant": v, "n_points": n_pts, "n": len(cases),
                            "cpu_median_ms": 1e3 * float(np.median(cpu[v])),
                            "wall_median_ms": 1e3 * float(np.median(wall[v])),
                            "iou_median": float(np.median(iou[v]))}
                print(f"timing {key:28s} cpu {out[key]['cpu_median_ms']:7.2f} ms wall {out[key]['wall_median_ms']:7.2f} ms "
                      f"IoU {out[key]['iou_median']:.4f}", flush=True)
    return out


PROFILE_STAGES = [  # (label, module of morpho.fit where fit_points' steps look the name up, attribute wrapped)
    ("validation + dedup (prepare_points)", "driver", "prepare_points"),
    ("outlier removal", "driver", "density_filter"),
    ("outlier removal", "driver", "statistical_outlier_removal"),
    ("voxel downsampling", "driver", "voxel_downsample"),
    ("PCA", "driver", "pca"),
    ("initial guesses", "driver", "initial_x"),
    ("duality candidates (setup)", "driver", "dual_candidates"),
    ("radial distances (ranking, scores, rms/p95)", "driver", "radial"),
    ("radial distances (ranking, scores, rms/p95)", "scores", "radial"),
    ("mass properties (principal pose)", "driver", "principal_pose"),
    ("covariance", "driver", "parameter_covariance"),
    ("quaternions", "driver", "matrix_to_quaternion"),
]


def run_profile(cases, n_pts=3000, reps=3):
    """Median ms per fit of each stage of fit_points (timers around the module's helpers), per preset and backend.

    The solver calls are split into the solves on the coarse subset (starts, duality candidates) and the solves
    on all points (refinement); "other" is the rest of fit_points (normalisation, bounds, Python glue)."""
    import morpho.fit as F
    from morpho import _fit_solvers as S

    clouds = [case["truth"][0].sample_surface(n_pts, seed=1000 + k) @ case["truth"][1].T + case["truth"][2]
              for k, case in enumerate(cases)]
    acc = {}
    originals = {}

    def wrap(label, fn):
        def inner(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0
        return inner

    for label, mod, attr in PROFILE_STAGES:
        m = importlib.import_module(f"morpho.fit.{mod}")
        originals[mod, attr] = getattr(m, attr)
        setattr(m, attr, wrap(label, originals[mod, attr]))
    solve0 = S.solve

    def solve(backend, x0, pts, *a, **k):
        t0 = time.perf_counter()
        try:
            return solve0(backend, x0, pts, *a, **k)
        finally:
            label = "solver: coarse subset" if len(pts) < solve.n_full else "solver: all points"
            acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0
            acc["solver calls"] = acc.get("solver calls", 0.0) + 1.0
    S.solve = solve
    out = {}
    try:
        for v, opts in (("lm", {}), ("ceres", {"backend": "ceres"})):
            for preset in PRESET_NAMES:
                solve.n_full = min(F.PRESETS[preset]["max_points"], n_pts)
                per = []
                for _ in range(reps):
                    for cloud in clouds:
                        acc.clear()
                        t0 = time.perf_counter()
                        fit_points(cloud, preset, **opts)
                        total = time.perf_counter() - t0
                        st = dict(acc)
                        calls = st.pop("solver calls", 0.0)
                        st["other"] = total - sum(st.values())
                        st["total"] = total
                        st["solver calls"] = calls * 1e-3  # x 1e3 below: a count
                        per.append(st)
                labels = sorted({k for st in per for k in st})
                out[f"{preset}/{v}"] = {k: 1e3 * float(np.median([st.get(k, 0.0) for st in per])) for k in labels}
                print(f"profile {preset}/{v}: " + ", ".join(f"{k} {val:.2f}" for k, val in out[f"{preset}/{v}"].items()),
                      flush=True)
    finally:
        for (mod, attr), fn in originals.items():
            setattr(importlib.import_module(f"morpho.fit.{mod}"), attr, fn)
        S.solve = solve0
    return out


def write_profile_md(prof, path, n_grains, n_pts=3000):
    cols = [f"{p}/{v}" for v in ("lm", "ceres") for p in PRESET_NAMES]
    order = ["validation + dedup (prepare_points)", "outlier removal", "voxel downsampling", "PCA",
             "initial guesses", "solver: coarse subset", "solver: all points", "duality candidates (setup)",
             "radial distances (ranking, scores, rms/p95)", "covariance", "mass properties (principal pose)",
             "quaternions", "other", "total", "solver calls"]
    L = ["# Where the time of a fit goes (`scripts/bench_fit.py --profile`)", "",
         f"Median ms per stage of one `fit_points` call at {n_pts} clean points ({n_grains} synthetic grains of "
         "the benchmark, 3 repetitions, one process, `OMP_NUM_THREADS` not set; timers around the helpers of "
         "`morpho/fit.py`, so the stage medians need not add up to the median total). `solver calls` is the "
         "median number of local solves per fit.", "",
         "| stage | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for k in order:
        vals = [prof[c].get(k, 0.0) for c in cols]
        if k == "solver calls":
            L.append(f"| {k} | " + " | ".join(f"{v:.0f}" for v in vals) + " |")
        else:
            L.append(f"| {k} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    L.append("")
    # notes below the marker (e.g. the same table of an earlier version) survive a re-run
    marker = "<!-- kept on re-run -->"
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            old = fh.read()
        if marker in old:
            L.append(old[old.index(marker):])
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(L))
    os.replace(tmp, path)


def run_snow(path):
    from morpho.ct import load_volume, segment
    vol = load_volume(path)
    t0 = time.perf_counter()
    grains = segment(vol, voxel_size=1.0)
    t_seg = time.perf_counter() - t0
    res = {"n_grains": len(grains), "segment_time_s": t_seg,
           "n_points_median": float(np.median([len(g.points) for g in grains])),
           "n_voxels_median": float(np.median([g.n_voxels for g in grains])),
           "mesh_over_voxel_volume_median": float(np.median([g.mesh_volume / g.voxel_volume for g in grains])),
           "presets": {}}
    for name, preset, opts in (("fast", "fast", {}), ("balanced", "balanced", {}), ("accurate", "accurate", {}),
                               ("fast/ceres", "fast", {"backend": "ceres"}),
                               ("accurate/ceres", "accurate", {"backend": "ceres"})):
        rs, cpu = [], []
        for g in grains:
            t0 = time.process_time()
            rs.append(fit_points(g.points, preset, reference=g, **opts))
            cpu.append(time.process_time() - t0)
        ve = np.array([r.volume_error for r in rs])
        res["presets"][name] = {
            "abs_volume_error_median": float(np.median(np.abs(ve))),
            "abs_volume_error_p90": float(np.percentile(np.abs(ve), 90)),
            "volume_error_median": float(np.median(ve)),
            "rms_median_voxels": float(np.median([r.rms for r in rs])),
            "p95_median_voxels": float(np.median([r.p95 for r in rs])),
            "iou_mask_median": float(np.median([r.iou for r in rs])),
            "time_median_ms": 1e3 * float(np.median([r.time for r in rs])),
            "cpu_median_ms": 1e3 * float(np.median(cpu)),
            "converged_fraction": float(np.mean([r.converged for r in rs])),
            "eps1_std_median": float(np.median([r.shape_std[6] for r in rs])),
            "eps2_std_median": float(np.median([r.shape_std[7] for r in rs]))}
        print(f"snow {name}: {res['presets'][name]}", flush=True)
    return res


def pareto_plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, cond in zip(axes, ["clean", "noise2"]):
        sel = [r for r in rows if r["condition"] == cond and not r["robust"]]
        for r in sel:
            err = max(1 - r["iou_median"], 1e-5)  # floor: an IoU of 1.0000 stays visible on the log axis
            ax.scatter(r["cpu_median_ms"], err, s=30)
            ax.annotate(r["config"], (r["cpu_median_ms"], err), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        pts = sorted((r["cpu_median_ms"], max(1 - r["iou_median"], 1e-5)) for r in sel)
        front, best = [], np.inf
        for t, e in pts:
            if e < best:
                front.append((t, e))
                best = e
        if front:
            ax.plot(*zip(*front), "k--", lw=0.8, label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("median CPU time per grain (ms, 2000 points, one core)")
        ax.set_ylabel("1 - median volumetric IoU (floor 1e-5)")
        ax.set_title(f"{cond}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def _timing_table(doc):
    t = doc["timing"]
    cal = doc.get("calibration_cpu_s") or doc["calibration"]["calibration_s"]
    sizes = sorted({v["n_points"] for v in t.values()})
    bias = (doc.get("bias") or {}).get("configs", {})
    L = ["| preset | variant | " + " | ".join(f"CPU ms {n}" for n in sizes) + " | wall ms 3000 | IoU 3000 | "
         "CPU 3000 / calibration CPU | goal 3000 | speed-up vs NumPy model (3000, CPU) | "
         "bias: max RMS z around the truth (max \\|mean z\\|) |",
         "|---|---|" + "---|" * len(sizes) + "---|---|---|---|---|---|"]
    for preset in PRESET_NAMES:
        for v, _ in TIMING_VARIANTS:
            rows = [t.get(f"{preset}/{v}/{n}") for n in sizes]
            if any(r is None for r in rows):
                continue
            r3 = t.get(f"{preset}/{v}/3000", rows[-1])
            ref = t.get(f"{preset}/ceres+numpy/{r3['n_points']}")
            sp = f"{ref['cpu_median_ms'] / r3['cpu_median_ms']:.2f}x" if ref and v != "ceres+numpy" else "1 (reference)"
            goal = GOALS_MS[preset]
            ok = "met" if r3["cpu_median_ms"] <= goal else "not met"
            b = bias.get(preset)
            bz = f"{max(b['rms_z']):.2f} ({max(abs(x) for x in b['mean_z']):.2f})" if b and v == "lm" else "-"
            L.append(f"| {preset} | {v} | " + " | ".join(f"{r['cpu_median_ms']:.2f}" for r in rows) +
                     f" | {r3['wall_median_ms']:.2f} | {r3['iou_median']:.4f} | {1e-3 * r3['cpu_median_ms'] / cal:.4f} | "
                     f"<= {goal:g} ms: {ok if v != 'ceres+numpy' else '-'} | {sp} | {bz} |")
    return L


def write_md(doc, path):
    cal = doc["calibration"]
    L = ["# Fitting benchmark (`scripts/bench_fit.py`)", "",
         f"Machine: {doc['machine']}; load average at the start {doc['loadavg_start']}, at the end "
         f"{doc['loadavg_end']} (a shared 2-core machine: CPU times are the robust figure, wall times include the "
         f"waiting for the core). `OMP_NUM_THREADS` = {doc['omp_num_threads']!r} (not set by the script: timings "
         "as a user runs them).", "",
         f"**Calibration figure** (`scripts/_common.machine_calibration`, {cal['calibration_workload']}): "
         f"**{cal['calibration_s']:.3f} s** wall (runs {', '.join(f'{v:.3f}' for v in cal['calibration_runs_s'])}); "
         f"its CPU time in this run **{doc['calibration_cpu_s']:.3f} s** (the column `CPU / calibration CPU` "
         "divides CPU times by this). Divide a timing by the calibration figure to compare machines; on a "
         "loaded machine compare the CPU figures.", "",
         f"## Time per grain (clean clouds, {doc['n_timing']} grains, medians over the grains of the fastest of "
         f"{doc.get('timing_repeats', 1)} runs of each fit; whole fits incl. preprocessing)", "",
         "Variants: `lm` = default (compiled Levenberg-Marquardt, compiled model), `ceres` = pyceres with the "
         "compiled model (`backend=\"ceres\"`), `ceres+numpy` = pyceres with the NumPy reference model "
         "(`kernel=\"numpy\"`: the previous version's configuration), measured interleaved in the same run.", ""]
    L += _timing_table(doc)
    L += _bias_lines(doc)
    L += ["", f"## Accuracy ({doc['n_grains']} random PSEs of paper Table 1 group 1, random pose, 2000 points)", "",
          "IoU = volumetric IoU with the true solid (scrambled Sobol, 2^16 points in the common box).", "",
          "| config | condition | robust | median IoU | p10 IoU | median abs vol. err | median CPU ms | p90 CPU ms | "
          "median wall ms | converged |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["synthetic"]:
        L.append(f"| {r['config']} | {r['condition']} | {'yes' if r['robust'] else 'no'} | {r['iou_median']:.4f} | "
                 f"{r['iou_p10']:.4f} | {100 * r['abs_volume_error_median']:.2f}% | {r['cpu_median_ms']:.1f} | "
                 f"{r['cpu_p90_ms']:.1f} | {r['time_median_ms']:.1f} | {100 * r['converged_fraction']:.0f}% |")
    s = doc.get("snow")
    if s:
        L += ["", "## Snow micro-CT (`../shared/data/ct/snow.tif`, voxel units)", "",
              f"{s['n_grains']} interior grains (segmentation {s['segment_time_s']:.2f} s; median "
              f"{s['n_voxels_median']:.0f} voxels, {s['n_points_median']:.0f} surface points). Volume error = "
              "(V_PSE - V_voxels) / V_voxels; IoU against the voxel mask (snow grains are not convex). "
              "eps std = median `FitResult.shape_std` of eps1 / eps2 (the misfit of a non-PSE grain counts as "
              "noise).", "",
              "| preset | median abs vol. err | p90 abs vol. err | median signed | median rms (vox) | "
              "median p95 (vox) | median IoU (mask) | median CPU ms | converged | median std eps1 / eps2 |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for k, v in s["presets"].items():
            L.append(f"| {k} | {100 * v['abs_volume_error_median']:.2f}% | {100 * v['abs_volume_error_p90']:.2f}% | "
                     f"{100 * v['volume_error_median']:+.2f}% | {v['rms_median_voxels']:.3f} | "
                     f"{v['p95_median_voxels']:.3f} | {v['iou_mask_median']:.3f} | {v['cpu_median_ms']:.1f} | "
                     f"{100 * v['converged_fraction']:.0f}% | {v['eps1_std_median']:.3f} / {v['eps2_std_median']:.3f} |")
    L += ["", "![Pareto](fit_pareto.png)", "", f"Total run time {doc['wall_time_s']:.0f} s.", ""]
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(L))
    os.replace(tmp, path)


def _loadavg():
    try:
        return " / ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def _timing_only(args):
    jp = os.path.join(args.out, "fit.json")
    with open(jp, encoding="utf-8") as fh:
        doc = json.load(fh)
    t0 = time.perf_counter()
    doc["loadavg_start"] = _loadavg()
    c0 = time.process_time()
    doc["calibration"] = machine_calibration()
    doc["calibration_cpu_s"] = (time.process_time() - c0) / (len(doc["calibration"]["calibration_runs_s"]) + 1)
    doc["omp_num_threads"] = os.environ.get("OMP_NUM_THREADS")
    cases = make_cases(max(doc["n_grains"], args.timing_grains))
    doc["timing"] = run_timing(cases[:args.timing_grains], repeats=args.repeats)
    if args.bias:
        doc["bias"] = run_bias(args.bias_poses)
    doc["n_timing"] = args.timing_grains
    doc["timing_repeats"] = args.repeats
    doc["loadavg_end"] = _loadavg()
    doc["timing_wall_time_s"] = time.perf_counter() - t0
    with open(jp + ".tmp", "w") as fh:
        json.dump(doc, fh, indent=1)
    os.replace(jp + ".tmp", jp)
    write_md(doc, os.path.join(args.out, "fit.md"))
    print(f"re-measured the timing section of {jp} in {doc['timing_wall_time_s']:.0f} s")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=20)
    ap.add_argument("--timing-grains", type=int, default=15)
    ap.add_argument("--snow", default=os.path.join(HERE, "..", "..", "shared", "data", "ct", "snow.tif"))
    ap.add_argument("--no-snow", action="store_true")
    ap.add_argument("--quick", action="store_true", help="few grains and configs (smoke run)")
    ap.add_argument("--repeats", type=int, default=3, help="timing: runs per fit, the fastest counts")
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--timing-only", action="store_true",
                    help="re-measure the calibration figure and the timing table only, keeping the accuracy and "
                         "snow sections of an existing fit.json")
    ap.add_argument("--bias", action="store_true",
                    help="with --timing-only: also re-measure the bias / calibration section (a full run always does)")
    ap.add_argument("--bias-poses", type=int, default=6, help="bias section: poses per shape x noise x points")
    ap.add_argument("--bias-diagnosis", action="store_true",
                    help="where the bias comes from (benchmarks/fit_bias.md) -> benchmarks/fit_bias.json")
    ap.add_argument("--profile", action="store_true",
                    help="time the stages of fit_points per preset and backend -> benchmarks/fit_profile.md")
    args = ap.parse_args(argv)
    if args.profile:
        prof = run_profile(make_cases(args.timing_grains))
        write_profile_md(prof, os.path.join(args.out, "fit_profile.md"), args.timing_grains)
        return 0
    if args.bias_diagnosis:
        diag = run_bias_diagnosis()
        os.makedirs(args.out, exist_ok=True)
        jp = os.path.join(args.out, "fit_bias.json")
        with open(jp + ".tmp", "w") as fh:
            json.dump(diag, fh, indent=1)
        os.replace(jp + ".tmp", jp)
        print(f"wrote {jp}")
        return 0
    if args.timing_only:
        return _timing_only(args)
    n = 3 if args.quick else args.grains
    nt = 3 if args.quick else args.timing_grains
    configs = CONFIGS[:2] if args.quick else CONFIGS
    t0 = time.perf_counter()
    load0 = _loadavg()
    c0 = time.process_time()
    cal = machine_calibration()
    cal_cpu = (time.process_time() - c0) / (len(cal["calibration_runs_s"]) + 1)
    print(f"calibration {cal['calibration_s']:.3f} s (cpu {cal_cpu:.3f} s)", flush=True)
    cases = make_cases(max(n, nt))
    timing = run_timing(cases[:nt], (2000, 3000) if args.quick else (2000, 3000, 5000), repeats=args.repeats)
    rows = run_synthetic(cases[:n], configs, CONDITIONS)
    bias = run_bias(2 if args.quick else args.bias_poses)
    m = machine()
    doc = {"machine": f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, NumPy {m['numpy']}",
           "calibration": cal, "calibration_cpu_s": cal_cpu, "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
           "loadavg_start": load0, "n_grains": n, "n_timing": nt, "timing_repeats": args.repeats,
           "goals_ms_3000": GOALS_MS,
           "timing": timing, "synthetic": rows, "bias": bias}
    if os.path.exists(args.snow) and not args.no_snow and not args.quick:
        doc["snow"] = run_snow(args.snow)
    doc["loadavg_end"] = _loadavg()
    doc["wall_time_s"] = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    jp = os.path.join(args.out, "fit.json")
    with open(jp + ".tmp", "w") as fh:
        json.dump(doc, fh, indent=1)
    os.replace(jp + ".tmp", jp)
    write_md(doc, os.path.join(args.out, "fit.md"))
    pareto_plot(rows, os.path.join(args.out, "fit_pareto.png"))
    print(f"wrote {args.out}/fit.json, fit.md, fit_pareto.png in {doc['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
