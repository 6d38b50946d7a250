"""Reproduce the contact-detection validation of paper section 5.3.3 (Figs. 15-18, Table 1) with our kernel.

Three groups of Table 1 (1: PSEs, 2: superellipsoids, 3: ellipsoids), the paper's pair protocol
(:func:`dem.contact_pairs.paper_pairs`), 10^4 pairs each: non-contacting pairs (d in [-0.25, 0]) give the iteration PDF;
contacting pairs (d in [0, 0.01]) give the CDFs of the contact-point and depth relative errors (Eq. 38; the contact
point error is the larger of the errors of the two points, divided by the mean half-axis of the pair), the iteration
PDF and the support-call CDF. Plus the flat face-to-face case (Fig. 18): blocky grains stacked face to face.
Cold start throughout (no cached normal).

Writes ``benchmarks/contact.md``, ``benchmarks/contact.json`` and ``benchmarks/contact_fig15_17.png``,
``benchmarks/contact_fig18.png``.

Usage: ``python scripts/fig15_17_contact.py [--n 10000] [--out benchmarks]``
"""
import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dem import contact as C  # noqa: E402
from dem import contact_pairs as CP  # noqa: E402

KEYS = ("shape_a", "pos_a", "quat_a", "shape_b", "pos_b", "quat_b")
PAPER = {  # paper section 5.3.3 as summarised in REFERENCE.md section 4
    "zero_iter_separated": "66-70%", "within3_separated": "97%", "errors_below_1e-3": "95%",
    "mean_iterations": "about 5", "mean_support_calls": "about 20", "calls_p95": "30",
}


def run_group(group, n, seed):
    sep = CP.paper_pairs(group, n, (-0.25, 0.0), seed=seed)
    con = CP.paper_pairs(group, n, (0.0, 0.01), seed=seed + 100)
    rs = C.detect_pairs(**{k: sep[k] for k in KEYS})
    rc = C.detect_pairs(**{k: con[k] for k in KEYS})
    depth_err = np.abs(rc.overlap - con["depth"]) / con["depth"]
    pt_err = np.maximum(np.linalg.norm(rc.point_a - con["point_a"], axis=1),
                        np.linalg.norm(rc.point_b - con["point_b"], axis=1)) / con["r_mean"]
    stats = dict(
        n=n,
        separated=dict(false_contacts=int(np.sum(rs.overlap > 0)), nan=int(np.sum(~np.isfinite(rs.overlap))),
                       zero_iterations=float(np.mean(rs.iterations == 0)),
                       within3=float(np.mean(rs.iterations <= 3)), mean_calls=float(rs.support_calls.mean())),
        contact=dict(missed=int(np.sum(rc.overlap <= 0)), nan=int(np.sum(~np.isfinite(rc.overlap))),
                     depth_below_1e3=float(np.mean(depth_err < 1e-3)), point_below_1e3=float(np.mean(pt_err < 1e-3)),
                     depth_err_p50=float(np.median(depth_err)), depth_err_max=float(depth_err.max()),
                     point_err_p50=float(np.median(pt_err)), point_err_max=float(pt_err.max()),
                     mean_iterations=float(rc.iterations.mean()), mean_calls=float(rc.support_calls.mean()),
                     calls_p95=float(np.percentile(rc.support_calls, 95)),
                     methods={C.METHODS[k]: int(v) for k, v in enumerate(np.bincount(rc.method,
                                                                                       minlength=len(C.METHODS)))
                              if v}),
    )
    curves = dict(sep_iter=rs.iterations, con_iter=rc.iterations, calls=rc.support_calls, depth_err=depth_err,
                  pt_err=pt_err)
    return stats, curves


def min_overlap_reference(sa, sb, pos_b, quat_b, half_width=0.05, levels=26, grid=7):
    """Independent reference of the overlap min_c f(c), f(c) = h_A(c) + h_B(-c) (A at the origin unrotated), for
    pairs whose minimiser lies near +z: a zoom grid search over the chart c = (x, y, 1)/|.| (grid x grid points over
    [-w, w]^2 around the best point, w shrunk by 0.4 per level), vectorised over the pairs with the NumPy support
    function of :mod:`morpho.geometry`. No part of the kernel is used."""
    from morpho.geometry import support
    from morpho.transforms import quaternion_to_matrix

    n = len(pos_b)
    rb = quaternion_to_matrix(quat_b)
    t = np.linspace(-1.0, 1.0, grid)
    gx, gy = [g.ravel() for g in np.meshgrid(t, t)]
    centre = np.zeros((n, 2))
    w = half_width
    best = np.full(n, np.inf)
    for _ in range(levels):
        xy = centre[:, None, :] + w * np.stack([gx, gy], axis=1)[None]
        c = np.concatenate([xy, np.ones((n, len(gx), 1))], axis=2)
        c /= np.linalg.norm(c, axis=2, keepdims=True)
        cf = c.reshape(-1, 3)
        ha = np.einsum("ij,ij->i", cf, support(cf, sa[:6], sa[6], sa[7]))
        loc = np.einsum("nji,nmj->nmi", rb, -c).reshape(-1, 3)
        hb = np.einsum("ij,ij->i", loc, support(loc, sb[:6], sb[6], sb[7])) + \
            np.einsum("nmj,nj->nm", -c, pos_b).ravel()
        f = (ha + hb).reshape(n, -1)
        k = np.argmin(f, axis=1)
        best = np.minimum(best, f[np.arange(n), k])
        centre = xy[np.arange(n), k]
        w *= 0.4
    return best


def face_to_face(n, seed):
    """Fig. 18: two blocky superellipsoids face to face along z, B rotated about z, laterally offset.

    The construction gives d = f(+z), the overlap measured along the face normal. With eps > 0 the faces are
    slightly curved and the true overlap min_c f(c) lies a little below d (by up to ~7% of d at eps 0.4 for the
    shallowest pairs, where the lateral offset tilts the minimiser); errors are reported against both the
    construction and the independent reference minimum (:func:`min_overlap_reference`)."""
    rng = np.random.default_rng(seed)
    rows = []
    curves = {}
    for eps in (0.1, 0.2, 0.4):
        a = np.array([1.0, 1.0, 0.8, 0.8, 0.5, 0.5, eps, eps])
        b = np.array([0.7, 0.7, 0.6, 0.6, 0.4, 0.4, eps, eps])
        d = rng.uniform(1e-4, 1e-2, n)
        th = rng.uniform(-0.3, 0.3, n)
        q = np.column_stack([np.cos(th / 2), np.zeros(n), np.zeros(n), np.sin(th / 2)])
        off = rng.uniform(-0.2, 0.2, (n, 2))
        pos_b = np.column_stack([off, 0.5 + 0.4 - d])
        r = C.detect_pairs(a, np.zeros(3), [1, 0, 0, 0], b, pos_b, q)
        ref = min_overlap_reference(a, b, pos_b, q)
        err_d = np.abs(r.overlap - d) / d
        err = np.abs(r.overlap - ref) / ref
        mid_z = 0.5 - 0.5 * d
        pz = 0.5 * (r.point_a[:, 2] + r.point_b[:, 2])
        rows.append(dict(eps=eps, missed=int(np.sum(r.overlap <= 0)), depth_below_1e3=float(np.mean(err < 1e-3)),
                         depth_err_max=float(err.max()), depth_err_p50=float(np.median(err)),
                         above_reference=int(np.sum(r.overlap > ref * (1 + 1e-9) + 1e-15)),
                         below_reference=int(np.sum(r.overlap < ref * (1 - 1e-9) - 1e-15)),
                         construction_below_1e3=float(np.mean(err_d < 1e-3)),
                         construction_err_max=float(err_d.max()),
                         reference_below_construction_max=float(np.max((d - ref) / d)),
                         normal_z_min=float(np.min(np.abs(r.normal[:, 2]))),
                         contact_z_err_max=float(np.max(np.abs(pz - mid_z))),
                         mean_calls=float(r.support_calls.mean()),
                         methods={C.METHODS[k]: int(v) for k, v in enumerate(np.bincount(r.method,
                                                                                          minlength=len(C.METHODS)))
                                  if v}))
        curves[eps] = err
    return rows, curves


def plot(curves, path):
    fig, ax = plt.subplots(2, 3, figsize=(14, 8))
    for g, cv in curves.items():
        lab = f"group {g}"
        it = cv["sep_iter"]
        ax[0, 0].hist(it, bins=np.arange(0, max(it.max(), 10) + 2) - 0.5, density=True, histtype="step", label=lab)
        it = cv["con_iter"]
        ax[0, 1].hist(it, bins=np.arange(0, min(it.max(), 40) + 2) - 0.5, density=True, histtype="step", label=lab)
        calls = np.sort(cv["calls"])
        ax[0, 2].plot(calls, np.arange(1, len(calls) + 1) / len(calls), label=lab)
        for k, key in ((0, "pt_err"), (1, "depth_err")):
            e = np.sort(np.maximum(cv[key], 1e-17))
            ax[1, k].semilogx(e, np.arange(1, len(e) + 1) / len(e), label=lab)
    ax[0, 0].set(title="non-contacting: iterations (PDF)", xlabel="iterations")
    ax[0, 1].set(title="contacting: iterations (PDF)", xlabel="iterations")
    ax[0, 2].set(title="contacting: support calls (CDF)", xlabel="support calls", xlim=(0, 60))
    ax[1, 0].set(title="contact point relative error (CDF)", xlabel="|p - p_true| / mean radius")
    ax[1, 1].set(title="depth relative error (CDF)", xlabel="|delta - d| / d")
    for k in (0, 1):
        ax[1, k].axvline(1e-3, color="k", lw=0.8, ls="--")
        ax[1, k].axhline(0.95, color="0.6", lw=0.8, ls=":")
    ax[1, 2].axis("off")
    for a in ax.flat:
        if a.has_data():
            a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_face(curves, path):
    fig, ax = plt.subplots(figsize=(6, 4))
    for eps, e in curves.items():
        e = np.sort(np.maximum(e, 1e-17))
        ax.semilogx(e, np.arange(1, len(e) + 1) / len(e), label=f"eps = {eps}")
    ax.axvline(1e-3, color="k", lw=0.8, ls="--")
    ax.set(title="flat face-to-face (Fig. 18): depth relative error (CDF)", xlabel="|delta - d| / d")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def render(stats, face, tol, n):
    L = ["# Contact detection: paper section 5.3.3 reproduced", "",
         f"{n} pairs per group and case, paper pair protocol (`dem.contact_pairs.paper_pairs`), cold start, default "
         f"tolerances {tol}. One support call = one evaluation of S_A(c) - S_B(-c) (both bodies), as in the paper.",
         "", "## Non-contacting pairs (d in [-0.25, 0])", "",
         "| | group 1 | group 2 | group 3 | paper |", "|---|---|---|---|---|"]
    g = [stats[k]["separated"] for k in (1, 2, 3)]
    L.append("| false contacts | " + " | ".join(str(x["false_contacts"]) for x in g) + " | - |")
    L.append("| zero iterations | " + " | ".join(f"{100 * x['zero_iterations']:.1f}%" for x in g)
             + f" | {PAPER['zero_iter_separated']} |")
    L.append("| within 3 iterations | " + " | ".join(f"{100 * x['within3']:.1f}%" for x in g)
             + f" | {PAPER['within3_separated']} |")
    L.append("| mean support calls | " + " | ".join(f"{x['mean_calls']:.2f}" for x in g) + " | - |")
    L += ["", "## Contacting pairs (d in [0, 0.01])", "", "| | group 1 | group 2 | group 3 | paper |",
          "|---|---|---|---|---|"]
    g = [stats[k]["contact"] for k in (1, 2, 3)]
    L.append("| missed contacts | " + " | ".join(str(x["missed"]) for x in g) + " | - |")
    L.append("| NaN | " + " | ".join(str(x["nan"]) for x in g) + " | - |")
    L.append("| depth rel. error < 1e-3 | " + " | ".join(f"{100 * x['depth_below_1e3']:.2f}%" for x in g)
             + f" | {PAPER['errors_below_1e-3']} |")
    L.append("| contact point rel. error < 1e-3 | " + " | ".join(f"{100 * x['point_below_1e3']:.2f}%" for x in g)
             + f" | {PAPER['errors_below_1e-3']} |")
    L.append("| depth error median / max | " + " | ".join(f"{x['depth_err_p50']:.1e} / {x['depth_err_max']:.1e}"
                                                         for x in g) + " | - |")
    L.append("| point error median / max | " + " | ".join(f"{x['point_err_p50']:.1e} / {x['point_err_max']:.1e}"
                                                         for x in g) + " | - |")
    L.append("| mean iterations | " + " | ".join(f"{x['mean_iterations']:.2f}" for x in g)
             + f" | {PAPER['mean_iterations']} |")
    L.append("| mean support calls | " + " | ".join(f"{x['mean_calls']:.2f}" for x in g)
             + f" | {PAPER['mean_support_calls']} |")
    L.append("| 95th percentile of support calls | " + " | ".join(f"{x['calls_p95']:.0f}" for x in g)
             + f" | {PAPER['calls_p95']} |")
    L.append("| deciding path | " + " | ".join(", ".join(f"{k} {v}" for k, v in x["methods"].items()) for x in g)
             + " | - |")
    L += ["", "Note: where the constructed normal is not the global minimiser of the overlap (curved, pointed "
              "pairs), the kernel may legitimately report a smaller depth than the construction; those count as "
              "errors here.", "",
          "## Flat face-to-face (Fig. 18)", "",
          "Blocky superellipsoids (1, 0.8, 0.5) and (0.7, 0.6, 0.4), face to face along z, B rotated about z by "
          "up to 0.3 rad and offset laterally by up to 0.2, constructed depth d = f(+z) in [1e-4, 1e-2]. With eps > 0 "
          "the faces are slightly curved and the true overlap min_c f(c) lies below d (column 'ref below d': at "
          "most that fraction of d): depth errors are measured against an independent reference minimum (zoom grid "
          "search of f over the normals near +z with the NumPy support function, "
          "`min_overlap_reference`); the error against d is given too. 'above/below ref': pairs whose reported "
          "depth exceeds / undercuts the reference by more than 1e-9 relative.", "",
          "| eps | missed | depth err < 1e-3 (vs ref) | median / max err (vs ref) | above / below ref | "
          "err < 1e-3 vs d / max err vs d | ref below d (max) | min abs(n_z) | max contact z error | mean calls | "
          "deciding path |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in face:
        L.append(f"| {r['eps']} | {r['missed']} | {100 * r['depth_below_1e3']:.2f}% | {r['depth_err_p50']:.1e} / "
                 f"{r['depth_err_max']:.1e} | {r['above_reference']} / {r['below_reference']} | "
                 f"{100 * r['construction_below_1e3']:.2f}% / {r['construction_err_max']:.1e} | "
                 f"{100 * r['reference_below_construction_max']:.2f}% | "
                 f"{r['normal_z_min']:.9f} | {r['contact_z_err_max']:.1e} | {r['mean_calls']:.1f} | "
                 + ", ".join(f"{k} {v}" for k, v in r["methods"].items()) + " |")
    L += ["", "Figures: `contact_fig15_17.png` (iteration PDFs, support-call CDF, error CDFs), `contact_fig18.png`.",
          ""]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--out", default="benchmarks")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stats, curves = {}, {}
    for g in (1, 2, 3):
        stats[g], curves[g] = run_group(g, args.n, seed=1000 * g)
    face, fcurves = face_to_face(args.n, seed=7)
    plot(curves, out / "contact_fig15_17.png")
    plot_face(fcurves, out / "contact_fig18.png")
    tol = C.default_tolerances()
    (out / "contact.json").write_text(json.dumps(dict(groups={str(k): v for k, v in stats.items()},
                                                      face_to_face=face, tolerances=tol), indent=1))
    text = render(stats, face, tol, args.n)
    (out / "contact.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
