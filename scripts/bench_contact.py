"""Speed of the contact kernel: microseconds per pair, cold and warm start, per paper group and for spheres, and
coal (FCL successor) GJK/EPA on the same ellipsoid pairs of group 3, side by side in one run.

Our kernel is timed on batches (one call into Cython for the whole batch, serial, no Python in the loop). coal is
timed from Python, one ``coal.collide`` per pair; the Python part of its time is estimated by the same loop calling
a no-op Python function with the same arguments, and by a loop of the cheapest coal binding call
(``CollisionResult.clear``). Both accuracies (depth, normal, contact points against the constructed truth) are
reported. Writes ``benchmarks/contact_bench.json`` and ``benchmarks/contact_bench.md``.

Usage: ``python scripts/bench_contact.py [--n 10000] [--repeats 5] [--out benchmarks]``
"""
import argparse
import json
import platform
import sys
import time
import types
from pathlib import Path

import numpy as np

from dem import contact as C
from dem import contact_pairs as CP
from morpho.transforms import quaternion_multiply, quaternion_to_matrix

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _errors(overlap, normal, pa, pb, P):
    depth = np.abs(overlap - P["depth"]) / P["depth"]
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", normal, P["normal"]), -1.0, 1.0))
    pt = np.maximum(np.linalg.norm(pa - P["point_a"], axis=1), np.linalg.norm(pb - P["point_b"], axis=1))
    pt = pt / P["r_mean"]
    return dict(missed=int(np.sum(overlap <= 0)), depth_p50=float(np.median(depth)),
                depth_p99=float(np.percentile(depth, 99)), depth_below_1e3=float(np.mean(depth < 1e-3)),
                normal_p50_rad=float(np.median(ang)), normal_p99_rad=float(np.percentile(ang, 99)),
                point_p50=float(np.median(pt)), point_below_1e3=float(np.mean(pt < 1e-3)))


def _perturbed(P, rng, angle=0.01, shift=1e-3):
    """Same pairs after a small 'time step': B rotated by ~angle rad and shifted by shift (relative)."""
    n = len(P["depth"])
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    th = angle * rng.uniform(0.5, 1.0, n)
    dq = np.column_stack([np.cos(th / 2), np.sin(th / 2)[:, None] * axis])
    Q = dict(P)
    Q["quat_b"] = quaternion_multiply(dq, P["quat_b"])
    Q["pos_b"] = P["pos_b"] + shift * P["r_mean"][:, None] * rng.normal(size=(n, 3))
    return Q


def load_baseline(path):
    """A previously built dem._contact extension (e.g. the kernel before a change), loaded under another package
    name, wrapped like :func:`dem.contact.detect_pairs` (same validation, same batch entry point)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("contact_baseline._contact", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    if not hasattr(mod, "pairs_batch"):
        # a build from before the entry points lost their underscore (_defaults, _pairs_batch, ...)
        mod = types.SimpleNamespace(**{name: getattr(mod, "_" + name) for name in
                                       ("pairs_batch", "walls_batch", "facets_batch", "bounding_radius_batch")},
                                    tolerance_defaults=mod._defaults, METHOD_NAMES=mod.METHOD_NAMES)

    def detect(normal_guess=None, threads=0, **kw):
        saved = C._contact
        try:
            C._contact = mod
            return C.detect_pairs(normal_guess=normal_guess, threads=threads, **kw)
        finally:
            C._contact = saved

    return detect


def bench_ours(P, repeats, rng, detect=None, **tol):
    detect = C.detect_pairs if detect is None else detect
    kw = dict({k: P[k] for k in KEYS}, **tol)
    cold = detect(**kw, threads=1)
    t_cold = _median_time(lambda: detect(**kw, threads=1), repeats)
    Q = _perturbed(P, rng)
    kq = dict({k: Q[k] for k in KEYS}, **tol)
    warm = detect(**kq, normal_guess=cold.normal, threads=1)
    t_warm = _median_time(lambda: detect(**kq, normal_guess=cold.normal, threads=1), repeats)
    n = len(P["depth"])
    return dict(us_cold=1e6 * t_cold / n, us_warm=1e6 * t_warm / n,
                calls_cold=float(cold.support_calls.mean()), calls_warm=float(warm.support_calls.mean()),
                iters_cold=float(cold.iterations.mean()), iters_warm=float(warm.iterations.mean()),
                accuracy=_errors(cold.overlap, cold.normal, cold.point_a, cold.point_b, P) if P["depth"].min() > 0
                else dict(false_contacts=int(np.sum(cold.overlap > 0))))


def bench_coal(P, repeats, epa_tolerance=None, gjk_tolerance=None):
    import coal

    n = len(P["depth"])
    sa, sb = P["shape_a"], P["shape_b"]
    ea = [coal.Ellipsoid(float(s[0]), float(s[2]), float(s[4])) for s in sa]
    eb = [coal.Ellipsoid(float(s[0]), float(s[2]), float(s[4])) for s in sb]
    ra = quaternion_to_matrix(P["quat_a"])
    rb = quaternion_to_matrix(P["quat_b"])
    ta = [coal.Transform3s(ra[i], P["pos_a"][i].copy()) for i in range(n)]
    tb = [coal.Transform3s(rb[i], P["pos_b"][i].copy()) for i in range(n)]
    req = coal.CollisionRequest()
    req.enable_contact = True
    req.num_max_contacts = 1
    if epa_tolerance is not None:
        req.epa_tolerance = epa_tolerance
    if gjk_tolerance is not None:
        req.gjk_tolerance = gjk_tolerance
    res = coal.CollisionResult()
    collide = coal.collide

    def run():
        for i in range(n):
            res.clear()
            collide(ea[i], ta[i], eb[i], tb[i], req, res)

    def noop(a, b, c, d, e, f):
        return None

    def run_noop():
        for i in range(n):
            res.clear()
            noop(ea[i], ta[i], eb[i], tb[i], req, res)

    def run_clear():
        for i in range(n):
            res.clear()

    overlap = np.empty(n)
    normal = np.empty((n, 3))
    pa = np.empty((n, 3))
    pb = np.empty((n, 3))
    for i in range(n):
        res.clear()
        hit = collide(ea[i], ta[i], eb[i], tb[i], req, res)
        if hit:
            ct = res.getContacts()[0]
            overlap[i] = -ct.penetration_depth
            normal[i] = ct.normal
            pa[i] = ct.getNearestPoint1()
            pb[i] = ct.getNearestPoint2()
        else:
            overlap[i] = -1.0
            normal[i] = np.nan
            pa[i] = np.nan
            pb[i] = np.nan
    t = _median_time(run, repeats)
    t_noop = _median_time(run_noop, repeats)
    t_clear = _median_time(run_clear, repeats)
    out = dict(us=1e6 * t / n, us_python_loop_noop=1e6 * t_noop / n, us_loop_clear_only=1e6 * t_clear / n,
               us_minus_python_loop=1e6 * (t - t_noop) / n,
               epa_tolerance=float(req.epa_tolerance), gjk_tolerance=float(req.gjk_tolerance))
    if P["depth"].min() > 0:
        good = np.isfinite(normal[:, 0])
        acc = _errors(np.where(good, overlap, -1.0), np.where(good[:, None], normal, [1.0, 0, 0]),
                      np.where(good[:, None], pa, 0.0), np.where(good[:, None], pb, 0.0), P)
        # coal's normal may point either way: report the angle to the nearer of +/- the truth
        ang = np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", normal[good], P["normal"][good])), 0, 1))
        acc["normal_p50_rad"] = float(np.median(ang))
        acc["normal_p99_rad"] = float(np.percentile(ang, 99))
        out["accuracy"] = acc
    else:
        out["accuracy"] = dict(false_contacts=int(np.sum(overlap > 0)))
    return out


def sphere_pairs(n, rng):
    ra = rng.uniform(0.5, 1.0, n)
    rb = rng.uniform(0.5, 1.0, n)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = (ra + rb) - rng.uniform(0.0, 0.01, n)
    sa = np.column_stack([np.repeat(ra[:, None], 6, 1), np.ones((n, 2))])
    sb = np.column_stack([np.repeat(rb[:, None], 6, 1), np.ones((n, 2))])
    pos_b = d * dist[:, None]
    return dict(shape_a=sa, pos_a=np.zeros((n, 3)), quat_a=np.tile([1.0, 0, 0, 0], (n, 1)), shape_b=sb,
                pos_b=pos_b, quat_b=np.tile([1.0, 0, 0, 0], (n, 1)), normal=d, depth=ra + rb - dist,
                point_a=d * ra[:, None], point_b=pos_b - d * rb[:, None], r_mean=0.5 * (ra + rb))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks")
    ap.add_argument("--baseline", default=None,
                    help="path of an earlier build of dem/_contact*.so, timed side by side on the same pairs")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(2024)
    base = load_baseline(args.baseline) if args.baseline else None
    out = dict(n=args.n, repeats=args.repeats, python=sys.version.split()[0], machine=platform.machine(),
               processor=platform.processor(), tolerances=C.default_tolerances(), groups={})
    for name, P in [("group1_contact", CP.paper_pairs(1, args.n, (0.0, 0.01), seed=1)),
                    ("group2_contact", CP.paper_pairs(2, args.n, (0.0, 0.01), seed=2)),
                    ("group3_contact", CP.paper_pairs(3, args.n, (0.0, 0.01), seed=3)),
                    ("group1_separated", CP.paper_pairs(1, args.n, (-0.25, 0.0), seed=4)),
                    ("group3_separated", CP.paper_pairs(3, args.n, (-0.25, 0.0), seed=5)),
                    ("spheres_contact", sphere_pairs(args.n, rng))]:
        seed_state = rng.bit_generator.state
        out["groups"][name] = dict(ours=bench_ours(P, args.repeats, rng))
        if base is not None:
            after_state = rng.bit_generator.state
            rng.bit_generator.state = seed_state  # the same perturbed (warm) pairs for the baseline
            out["groups"][name]["baseline"] = bench_ours(P, args.repeats, rng, detect=base)
            rng.bit_generator.state = after_state
        if name.startswith("group3"):
            out["groups"][name]["coal_default"] = bench_coal(P, args.repeats)
            if name == "group3_contact":
                out["groups"][name]["ours_tight"] = bench_ours(P, args.repeats, rng, e_l=1e-7)
                out["groups"][name]["coal_tight"] = bench_coal(P, args.repeats, epa_tolerance=1e-8,
                                                               gjk_tolerance=1e-10)
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "contact_bench.json").write_text(json.dumps(out, indent=1))
    (outdir / "contact_bench.md").write_text(render(out))
    print(render(out))


def render(out):
    L = [f"# Contact kernel speed ({out['n']} pairs per set, median of {out['repeats']} runs, serial)", "",
         f"Python {out['python']}, {out['machine']}; tolerances {out['tolerances']}.", "",
         "Ours: one batch call into the Cython kernel (no Python in the loop). Warm: the same pairs after a small "
         "step (B rotated by 0.005-0.01 rad, shifted by 1e-3 of the mean radius), started from the cold normals.",
         "", "| set | ours cold us/pair | ours warm us/pair | support calls cold / warm | iterations cold / warm |",
         "|---|---|---|---|---|"]
    for name, g in out["groups"].items():
        o = g["ours"]
        L.append(f"| {name} | {o['us_cold']:.3f} | {o['us_warm']:.3f} | {o['calls_cold']:.2f} / "
                 f"{o['calls_warm']:.2f} | {o['iters_cold']:.2f} / {o['iters_warm']:.2f} |")
    if any("baseline" in g for g in out["groups"].values()):
        L += ["", "## Before / after (the baseline build timed in the same run, same pairs)", "",
              "Warm on a separated set = separated pairs with the cached normal of the previous step "
              "('separated-warm').", "",
              "| set | before cold us | after cold us | ratio | before warm us | after warm us | ratio | "
              "calls cold before / after | calls warm before / after |", "|---|---|---|---|---|---|---|---|---|"]
        for name, g in out["groups"].items():
            if "baseline" not in g:
                continue
            b, o = g["baseline"], g["ours"]
            L.append(f"| {name} | {b['us_cold']:.3f} | {o['us_cold']:.3f} | {b['us_cold'] / o['us_cold']:.2f} | "
                     f"{b['us_warm']:.3f} | {o['us_warm']:.3f} | {b['us_warm'] / o['us_warm']:.2f} | "
                     f"{b['calls_cold']:.2f} / {o['calls_cold']:.2f} | {b['calls_warm']:.2f} / "
                     f"{o['calls_warm']:.2f} |")
    L += ["", "## Group 3 (ellipsoids) against coal GJK/EPA, same pairs", "",
          "| set | method | us/pair | us/pair minus Python loop | ratio coal/ours (total) | "
          "ratio (coal minus loop)/ours (default) | missed | depth err p50 / p99 | normal err p50 / p99 (rad) | "
          "point err p50 | depth < 1e-3 |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("group3_contact", "group3_separated"):
        g = out["groups"][name]
        o = g["ours"]
        a = o["accuracy"]
        if "depth_p50" in a:
            L.append(f"| {name} | ours cold | {o['us_cold']:.3f} | - | 1 | 1 | {a['missed']} | {a['depth_p50']:.1e} "
                     f"/ {a['depth_p99']:.1e} | {a['normal_p50_rad']:.1e} / {a['normal_p99_rad']:.1e} | "
                     f"{a['point_p50']:.1e} | {a['depth_below_1e3']:.4f} |")
        else:
            L.append(f"| {name} | ours cold | {o['us_cold']:.3f} | - | 1 | 1 | false contacts "
                     f"{a['false_contacts']} | | | | |")
        if "ours_tight" in g:
            t = g["ours_tight"]
            a = t["accuracy"]
            L.append(f"| {name} | ours cold, tight (e_l 1e-7) | {t['us_cold']:.3f} | - | "
                     f"{t['us_cold'] / o['us_cold']:.2f} (vs ours default) | - | {a['missed']} | "
                     f"{a['depth_p50']:.1e} / {a['depth_p99']:.1e} | {a['normal_p50_rad']:.1e} / "
                     f"{a['normal_p99_rad']:.1e} | {a['point_p50']:.1e} | {a['depth_below_1e3']:.4f} |")
        for key in ("coal_default", "coal_tight"):
            if key not in g:
                continue
            c = g[key]
            a = c["accuracy"]
            label = f"coal ({'default' if key == 'coal_default' else 'tight'}: epa_tol {c['epa_tolerance']:.0e}, " \
                    f"gjk_tol {c['gjk_tolerance']:.0e})"
            r1 = c["us"] / o["us_cold"]
            r2 = c["us_minus_python_loop"] / o["us_cold"]
            if "depth_p50" in a:
                L.append(f"| {name} | {label} | {c['us']:.3f} | {c['us_minus_python_loop']:.3f} | {r1:.1f} | "
                         f"{r2:.1f} | {a['missed']} | {a['depth_p50']:.1e} / {a['depth_p99']:.1e} | "
                         f"{a['normal_p50_rad']:.1e} / {a['normal_p99_rad']:.1e} | {a['point_p50']:.1e} | "
                         f"{a['depth_below_1e3']:.4f} |")
            else:
                L.append(f"| {name} | {label} | {c['us']:.3f} | {c['us_minus_python_loop']:.3f} | {r1:.1f} | "
                         f"{r2:.1f} | false contacts {a['false_contacts']} | | | | |")
    c = out["groups"]["group3_contact"]["coal_default"]
    L += ["", f"Python part of coal's time: the same loop calling a no-op Python function with the same six "
              f"arguments costs {c['us_python_loop_noop']:.3f} us/pair (the loop with only `res.clear()`: "
              f"{c['us_loop_clear_only']:.3f} us/pair); the pybind11 argument conversion inside `coal.collide` is "
              "not separable from Python and stays in coal's 'minus loop' column, so that column is an upper bound "
              "of coal's C++ time.", ""]
    return "\n".join(L)


if __name__ == "__main__":
    main()
