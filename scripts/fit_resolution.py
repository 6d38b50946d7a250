"""Resolution study: how many voxels across does a grain need before its angularity (eps) and asymmetry are measured?

Synthetic CT (the generator of ``scripts/make_synthetic_ct.py``: partial-volume rendering, Gaussian blur
sigma 0.7 voxel, additive noise 500 on a 8000 / 30000 grey contrast) of one known random PSE per volume (paper
Table 1 group 1: eps in [0.4, 1.6], l in [0.5, 2], e in [0.2, 0.8], random pose) at grain sizes from about 5 to 60
voxels per equivalent diameter; each volume is segmented with :func:`morpho.ct.segment` as a user would (seeds
far apart, so one grain stays one grain; small grains kept) and its marching-cubes surface is fitted with
:func:`morpho.fit.fit_points` (preset ``balanced``). The fitted parameters are relabelled to the true frame
(:func:`morpho.fit.align_shape_parameters`) and compared with the truth: eps1, eps2 (absolute error), the
asymmetries ``e = r+ / (r+ + r-)`` of the three axes (relative error), the half-axes (relative error), the
descriptors flatness, elongation, sphericity (absolute error), the volumetric IoU; the z-score spread
``std((fit - true) / shape_std)`` of the fit's asymptotic standard errors per parameter; and the calibrated error
bars of ``uncertainty="reimage"`` (:func:`morpho._reimage.apply_reimage`, K = 32 re-imaged refits per grain, up to
grain scale 25, about 30 voxels per diameter, by default): the bias-corrected parameters' actual errors beside
their standard errors, and the RMS z = (fit - true) / std around the truth with the asymptotic and the re-imaging
error bars.

Writes ``benchmarks/fit_resolution.json``, ``benchmarks/fit_resolution.md`` and ``benchmarks/fit_resolution.png``.

Usage: python scripts/fit_resolution.py [--grains 12] [--scales 2.5,3.5,5,7,10,14,20,28] [--quick]
[--reimage-k 32] [--reimage-max-scale 25]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import BENCH, atomic_write_text, machine, machine_calibration, write_json  # noqa: E402
from make_synthetic_ct import make_volume  # noqa: E402

from morpho import PolySuperellipsoid  # noqa: E402
from morpho._reimage import apply_reimage  # noqa: E402
from morpho.ct import segment  # noqa: E402
from morpho.descriptors import pse_descriptors  # noqa: E402
from morpho.fit import FitResult, align_shape_parameters, fit_points, solid_iou  # noqa: E402

# grain_scale of the generator = half the longest length in voxels (x U(0.8, 1.1)); the median equivalent diameter
# is about 1.6 grain_scale for these shapes (the generator's random aspect ratios spread it by about 2x per level)
DEFAULT_SCALES = (3.0, 4.5, 6.0, 8.5, 12.0, 17.0, 25.0, 36.0)
EPS_TOL = 0.05
ASYM_TOL = 0.05
PARAMS = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2")
#: re-imaged refits per grain of the calibrated error bars (``uncertainty="reimage"``), and the largest grain
#: scale at which they are computed by default (their cost grows with the grain: about 1 s CPU per grain at
#: 24 voxels per diameter)
REIMAGE_K = 32
REIMAGE_MAX_SCALE = 25.0


def one_grain(scale, seed, preset, reimage_k=0):
    """Render, segment and fit one grain; return a dict of truth, fit and errors (or None if not segmented)."""
    for factor in (4.2, 5.5, 7.0):  # the generator needs room for its (loose) bounding radius
        size = int(np.ceil(factor * scale)) + 14
        try:
            vol, truth = make_volume(size=size, n_grains=1, voxel_size=1.0, seed=seed, grain_scale=scale,
                                     supersample=4 if scale <= 12 else 2)
            break
        except (ValueError, RuntimeError):
            continue
    else:
        return None
    g = truth["grains"][0]
    shape = PolySuperellipsoid.from_dict(g["shape"])
    rot = np.asarray(g["rotation"], dtype=np.float64)
    center = np.asarray(g["center"], dtype=np.float64)
    seg_opts = {"min_voxels": 8, "min_distance": max(3, int(4 * scale))}
    grains = segment(vol, voxel_size=1.0, **seg_opts)
    if not grains:
        return None
    grain = min(grains, key=lambda gr: float(np.linalg.norm(gr.centroid - center)))
    t0 = time.process_time()
    res = fit_points(grain.points, preset)
    cpu = time.process_time() - t0
    est, cov, ang = align_shape_parameters(res, rot)
    true = np.r_[shape.radii, shape.eps1, shape.eps2]
    std = np.sqrt(np.diagonal(cov))
    d_true = pse_descriptors(true[None, :])
    d_fit = pse_descriptors(est[None, :], shape_cov=cov[None])
    asym_t = true[0:6:2] / (true[0:6:2] + true[1:6:2])
    asym_f = est[0:6:2] / (est[0:6:2] + est[1:6:2])
    reim = None
    if reimage_k:
        # the calibrated error bars: re-imaging with the blur, noise and grey levels estimated from this scan
        d = dict(res.to_dict(), grain_id=int(grain.label))
        doc = {"grains": [d], "failures": [], "summary": {}}
        summary = apply_reimage(doc, {str(grain.label): grain}, vol, seg_opts, preset, k=reimage_k, seed=seed)
        g2 = doc["grains"][0]
        info = g2["extra"]["reimage"]
        reim = {"status": info["status"], "cpu_s": info.get("cpu_s"), "k_used": info.get("k_used"),
                "psf_sigma_vox": info.get("psf_sigma_vox"), "noise": info.get("noise"),
                "estimator": info.get("estimator"), "wall_s": summary["wall_s"]}
        if info["status"] == "ok":
            est2, cov2, _ = align_shape_parameters(FitResult.from_dict(g2), rot)
            std2 = np.sqrt(np.diagonal(cov2))
            reim.update({"fit": est2.tolist(), "std": std2.tolist(), "z": ((est2 - true) / std2).tolist(),
                         "eps_err": (est2[6:8] - true[6:8]).tolist(),
                         "radius_rel_err": ((est2[:6] - true[:6]) / true[:6]).tolist(),
                         "radius_rel_std": (std2[:6] / true[:6]).tolist()})
    return {
        "reimage": reim,
        "seed": seed, "scale": scale, "d_eq_vox": float(d_true["equivalent_diameter"][0]),
        "longest_vox": float(d_true["major_axis_length"][0]), "n_points": int(len(grain.points)),
        "n_used": int(res.n_used), "cpu_s": cpu, "converged": bool(res.converged), "frame_angle": ang,
        "iou": solid_iou(res, (shape, rot, center), 2 ** 14),
        "true": true.tolist(), "fit": est.tolist(), "std": std.tolist(),
        "z": ((est - true) / std).tolist(),
        "eps_err": (est[6:8] - true[6:8]).tolist(),
        "asym_rel_err": ((asym_f - asym_t) / asym_t).tolist(),
        "radius_rel_err": ((est[:6] - true[:6]) / true[:6]).tolist(),
        "radius_rel_std": (std[:6] / true[:6]).tolist(),
        "desc_err": {k: float(d_fit[k][0] - d_true[k][0]) for k in ("flatness", "elongation", "sphericity")},
        "desc_std": {k: float(d_fit[f"{k}_std"][0]) for k in ("flatness", "elongation", "sphericity")},
    }


def summarise(rows, n_attempted):
    """Per-resolution medians / 90th percentiles of the absolute errors and z-score spreads."""
    ok = [r for r in rows if r["frame_angle"] < np.radians(20)]
    out = {"n_attempted": n_attempted, "n": len(rows), "n_frame_ok": len(ok),
           "d_eq_vox_median": float(np.median([r["d_eq_vox"] for r in rows])),
           "longest_vox_median": float(np.median([r["longest_vox"] for r in rows])),
           "n_points_median": float(np.median([r["n_points"] for r in rows])),
           "iou_median": float(np.median([r["iou"] for r in rows])),
           "cpu_ms_median": 1e3 * float(np.median([r["cpu_s"] for r in rows])),
           "converged_fraction": float(np.mean([r["converged"] for r in rows]))}
    miss = [r for r in rows if r["frame_angle"] >= np.radians(20)]
    out["frame_miss_iou"] = [float(r["iou"]) for r in miss]
    out["frame_miss_true_eps_gap"] = [float(abs(r["true"][6] - r["true"][7])) for r in miss]
    if not ok:
        return out
    eps = np.abs(np.array([r["eps_err"] for r in ok])).ravel()
    asym = np.abs(np.array([r["asym_rel_err"] for r in ok])).ravel()
    rad = np.abs(np.array([r["radius_rel_err"] for r in ok])).ravel()
    z = np.array([r["z"] for r in ok])
    std = np.array([r["std"] for r in ok])
    out.update({
        "eps_abs_err_median": float(np.median(eps)), "eps_abs_err_p90": float(np.percentile(eps, 90)),
        "asym_rel_err_median": float(np.median(asym)), "asym_rel_err_p90": float(np.percentile(asym, 90)),
        "radius_rel_err_median": float(np.median(rad)), "radius_rel_err_p90": float(np.percentile(rad, 90)),
        "eps_std_median": float(np.median(std[:, 6:8])),
        "z_spread": {p: float(np.std(z[:, k], ddof=1)) if len(ok) > 1 else None for k, p in enumerate(PARAMS)},
        "z_mean": {p: float(np.mean(z[:, k])) for k, p in enumerate(PARAMS)},
        "z_spread_all": float(np.std(z, ddof=1)) if len(ok) > 1 else None,
        "desc_abs_err_median": {k: float(np.median([abs(r["desc_err"][k]) for r in ok]))
                                for k in ("flatness", "elongation", "sphericity")},
        "desc_std_median": {k: float(np.median([r["desc_std"][k] for r in ok]))
                            for k in ("flatness", "elongation", "sphericity")},
        "rms_z": {"radii": _rms(z[:, :6]), "eps": _rms(z[:, 6:8])},
        "radius_rel_std_median": float(np.median([r["radius_rel_std"] for r in ok])),
    })
    tried = [r for r in ok if r.get("reimage")]
    if tried:
        cal = [r for r in tried if r["reimage"]["status"] == "ok"]
        out["reimage"] = {"n_tried": len(tried), "n_ok": len(cal),
                          "cpu_s_median": float(np.median([r["reimage"]["cpu_s"] for r in tried
                                                           if r["reimage"]["cpu_s"] is not None]))}
        if cal:
            zc = np.array([r["reimage"]["z"] for r in cal])
            zb = np.array([r["z"] for r in cal])
            out["reimage"].update({
                "rms_z": {"radii": _rms(zc[:, :6]), "eps": _rms(zc[:, 6:8])},
                "rms_z_asymptotic_same_grains": {"radii": _rms(zb[:, :6]), "eps": _rms(zb[:, 6:8])},
                "rms_z_per_param": {p: _rms(zc[:, k]) for k, p in enumerate(PARAMS)},
                "eps_abs_err_median": float(np.median(np.abs([r["reimage"]["eps_err"] for r in cal]))),
                "eps_std_median": float(np.median([r["reimage"]["std"][6:8] for r in cal])),
                "radius_rel_err_median": float(np.median(np.abs([r["reimage"]["radius_rel_err"] for r in cal]))),
                "radius_rel_std_median": float(np.median([r["reimage"]["radius_rel_std"] for r in cal])),
                "psf_sigma_median": float(np.median([r["reimage"]["psf_sigma_vox"] for r in cal])),
            })
    return out


def _rms(z):
    return float(np.sqrt(np.mean(np.square(z))))


def threshold(levels, key, tol):
    """Smallest equivalent diameter (voxels) from which ``key`` stays <= tol at every coarser-to-finer level
    (log-linear interpolation between the last failing and the first passing level); None if never."""
    d = [lv["d_eq_vox_median"] for lv in levels]
    v = [lv.get(key) for lv in levels]
    for i in range(len(levels)):
        if all(x is not None and x <= tol for x in v[i:]):
            if i == 0:
                return d[0], True  # already met at the coarsest level
            x0, x1, y0, y1 = np.log(d[i - 1]), np.log(d[i]), v[i - 1], v[i]
            f = (y0 - tol) / (y0 - y1) if y0 != y1 else 1.0
            return float(np.exp(x0 + f * (x1 - x0))), False
    return None, False


def plot(levels, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = [lv["d_eq_vox_median"] for lv in levels]

    def re(key, sub=None):
        out = []
        for lv in levels:
            v = lv.get("reimage", {}).get(key, np.nan)
            out.append(v.get(sub, np.nan) if isinstance(v, dict) else v)
        return out

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    for key, lab in (("eps_abs_err_median", "|eps error| median"), ("eps_abs_err_p90", "|eps error| p90"),
                     ("eps_std_median", "std eps, asymptotic, median")):
        ax[0].plot(d, [lv.get(key, np.nan) for lv in levels], "o-", label=lab)
    ax[0].plot(d, re("eps_abs_err_median"), "s--", label="|eps error| median, reimage (bias-corrected)")
    ax[0].plot(d, re("eps_std_median"), "s-", label="std eps, reimage, median")
    ax[0].axhline(EPS_TOL, color="k", ls="--", lw=0.8, label=f"{EPS_TOL}")
    ax[0].set_ylabel("eps1, eps2")
    for key, lab in (("asym_rel_err_median", "|asymmetry rel. error| median"),
                     ("asym_rel_err_p90", "|asymmetry rel. error| p90"),
                     ("radius_rel_err_median", "|half-axis rel. error| median"),
                     ("radius_rel_std_median", "half-axis rel. std, asymptotic, median")):
        ax[1].plot(d, [lv.get(key, np.nan) for lv in levels], "o-", label=lab)
    ax[1].plot(d, re("radius_rel_err_median"), "s--", label="|half-axis rel. error| median, reimage")
    ax[1].plot(d, re("radius_rel_std_median"), "s-", label="half-axis rel. std, reimage, median")
    ax[1].axhline(ASYM_TOL, color="k", ls="--", lw=0.8, label=f"{ASYM_TOL:.0%}")
    ax[1].set_ylabel("relative error")
    for grp, c in (("radii", "C0"), ("eps", "C1")):
        ax[2].plot(d, [lv.get("rms_z", {}).get(grp, np.nan) for lv in levels], "o:", color=c,
                   label=f"{grp}, asymptotic std")
        ax[2].plot(d, re("rms_z", grp), "s-", color=c, label=f"{grp}, reimage std")
    ax[2].axhspan(0.6, 1.7, color="0.9", label="goal 0.6-1.7")
    ax[2].set_yscale("log")
    ax[2].set_ylabel("RMS z around the truth, (fit - true) / std")
    for a in ax:
        a.set_xscale("log")
        a.set_xlabel("equivalent diameter (voxels)")
        a.legend(fontsize=6.5)
    ax[0].set_yscale("log")
    ax[1].set_yscale("log")
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def write_md(doc, path):
    lv = doc["levels"]
    a = doc["answer"]
    L = ["# Resolution study (`scripts/fit_resolution.py`)", "",
         f"Machine: {doc['machine']}; calibration figure {doc['calibration']['calibration_s']:.3f} s "
         f"(`scripts/_common.machine_calibration`). {doc['grains_per_level']} random PSEs (paper Table 1 group 1) "
         f"per resolution, one per synthetic CT volume (`scripts/make_synthetic_ct.py`: partial volume, blur "
         f"sigma 0.7 voxel, noise 500 on a 8000/30000 contrast), segmented with `morpho.ct.segment` and fitted "
         f"with preset `{doc['preset']}`; parameters relabelled to the true frame. Errors: eps absolute, "
         "asymmetry e = r+/(r+ + r-) relative, half-axes relative, all axes pooled; statistics over the grains "
         "whose fitted frame matches the true one within 20 degrees (`frame ok`); `segmented` counts the volumes in "
         "which `segment` found a grain at all (the smallest grains of the coarsest levels are lost to the "
         "threshold).", "",
         "## Answer", "",
         f"* **eps within {EPS_TOL}**: median error from **{_fmt_thr(a['eps_median'])}** voxels per equivalent "
         f"diameter, 90% of grains from **{_fmt_thr(a['eps_p90'])}** voxels.",
         f"* **asymmetry within {ASYM_TOL:.0%}**: median from **{_fmt_thr(a['asym_median'])}** voxels, 90% of "
         f"grains from **{_fmt_thr(a['asym_p90'])}** voxels.", "",
         "(Interpolated log-linearly between the resolutions below; the longest grain length is about 1.6x the "
         "equivalent diameter for these shapes.)", "",
         "## Errors per resolution", "",
         "| d_eq (vox) | longest (vox) | points | segmented | frame ok | IoU | eps err med / p90 | std eps med | "
         "asym rel err med / p90 | half-axis rel err med / p90 | flatness / elongation / sphericity err med | "
         "their std med | CPU ms |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in lv:
        if "eps_abs_err_median" not in x:
            continue
        de, ds = x["desc_abs_err_median"], x["desc_std_median"]
        L.append(f"| {x['d_eq_vox_median']:.1f} | {x['longest_vox_median']:.1f} | {x['n_points_median']:.0f} | "
                 f"{x['n']}/{x['n_attempted']} | {x['n_frame_ok']}/{x['n']} | {x['iou_median']:.3f} | {x['eps_abs_err_median']:.3f} / "
                 f"{x['eps_abs_err_p90']:.3f} | {x['eps_std_median']:.3f} | {100 * x['asym_rel_err_median']:.1f}% / "
                 f"{100 * x['asym_rel_err_p90']:.1f}% | {100 * x['radius_rel_err_median']:.1f}% / "
                 f"{100 * x['radius_rel_err_p90']:.1f}% | {de['flatness']:.3f} / {de['elongation']:.3f} / "
                 f"{de['sphericity']:.3f} | {ds['flatness']:.3f} / {ds['elongation']:.3f} / {ds['sphericity']:.3f} | "
                 f"{x['cpu_ms_median']:.0f} |")
    L += ["", "Grains whose fitted frame differs from the true one (excluded above): their IoU with the true solid "
          "and the true |eps1 - eps2| (near 0 the z axis is interchangeable with x or y, so a different axis "
          "assignment describes nearly the same solid and cannot be relabelled parameter by parameter):", "",
          "| d_eq (vox) | frame misses | their IoU | their true abs(eps1 - eps2) |", "|---|---|---|---|"]
    for x in lv:
        if x.get("frame_miss_iou"):
            L.append(f"| {x['d_eq_vox_median']:.1f} | {len(x['frame_miss_iou'])} | "
                     + ", ".join(f"{v:.3f}" for v in x["frame_miss_iou"]) + " | "
                     + ", ".join(f"{v:.2f}" for v in x["frame_miss_true_eps_gap"]) + " |")
    L += ["", "## Calibration of `FitResult.shape_std` on CT points", "",
          "z-score spread std((fit - true) / shape_std) per parameter (1 = honest; > 1 = the standard errors are "
          "too small). CT errors are dominated by systematic effects (partial volume, blur, the marching-cubes "
          "surface, correlated neighbouring points), which the residual-variance covariance does not see.", "",
          "| d_eq (vox) | " + " | ".join(PARAMS) + " | all | mean z eps1 / eps2 |",
          "|---|" + "---|" * (len(PARAMS) + 2)]
    for x in lv:
        if not x.get("z_spread") or x["z_spread_all"] is None:
            continue
        L.append(f"| {x['d_eq_vox_median']:.1f} | " + " | ".join(f"{x['z_spread'][p]:.2f}" for p in PARAMS) +
                 f" | {x['z_spread_all']:.2f} | {x['z_mean']['eps1']:+.2f} / {x['z_mean']['eps2']:+.2f} |")
    L += ["", "## Calibrated error bars (`fit_ct(..., uncertainty=\"reimage\")`)", "",
          f"Each grain (up to grain scale {doc.get('reimage_max_scale', REIMAGE_MAX_SCALE):g}) is also re-imaged "
          f"(`morpho._reimage`, K = {doc.get('reimage_k', REIMAGE_K)} refits): blur, noise and grey levels "
          "estimated from its own scan, the grain re-rendered at random sub-voxel offsets and perturbed "
          "parameters, segmented and refitted as the scan was; the parameters are bias-corrected (indirect "
          "inference) and the standard errors come from the spread of the refits. Actual errors of the corrected "
          "parameters beside their calibrated standard errors, and the RMS z = (fit - true) / std around the "
          "truth (1 = honest) with the asymptotic (`before`) and the re-imaging (`after`) error bars, on the "
          "grains calibrated (the `before` column over the same grains). A grain whose re-imaging fails "
          "(too few usable refits: another axis chosen as z in most refits, or the grain lost) is flagged "
          "(`extra.reimage.status`) and its error bars are left undetermined (infinite); `calibrated` counts the "
          "grains re-imaged successfully.", "",
          "| d_eq (vox) | calibrated | eps err med (fit / corrected) | std eps med (asympt. / reimage) | "
          "half-axis rel err med (fit / corrected) | rel std med (asympt. / reimage) | RMS z radii before / after | "
          "RMS z eps before / after | PSF sigma est. (vox) | CPU s per grain |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for x in lv:
        rm = x.get("reimage")
        if not rm or "rms_z" not in rm:
            if rm:
                L.append(f"| {x['d_eq_vox_median']:.1f} | {rm['n_ok']}/{rm['n_tried']} | | | | | | | | "
                         f"{rm['cpu_s_median']:.2f} |")
            continue
        b = rm["rms_z_asymptotic_same_grains"]
        L.append(f"| {x['d_eq_vox_median']:.1f} | {rm['n_ok']}/{rm['n_tried']} | {x['eps_abs_err_median']:.3f} / "
                 f"{rm['eps_abs_err_median']:.3f} | {x['eps_std_median']:.4f} / {rm['eps_std_median']:.4f} | "
                 f"{100 * x['radius_rel_err_median']:.1f}% / {100 * rm['radius_rel_err_median']:.1f}% | "
                 f"{100 * x['radius_rel_std_median']:.2f}% / {100 * rm['radius_rel_std_median']:.2f}% | "
                 f"{b['radii']:.1f} / **{rm['rms_z']['radii']:.2f}** | {b['eps']:.1f} / **{rm['rms_z']['eps']:.2f}** | "
                 f"{rm['psf_sigma_median']:.2f} | {rm['cpu_s_median']:.2f} |")
    L += ["", "RMS z per parameter with the re-imaging error bars:", "",
          "| d_eq (vox) | " + " | ".join(PARAMS) + " |", "|---|" + "---|" * len(PARAMS)]
    for x in lv:
        rm = x.get("reimage")
        if rm and "rms_z_per_param" in rm:
            L.append(f"| {x['d_eq_vox_median']:.1f} | " + " | ".join(f"{rm['rms_z_per_param'][p]:.2f}"
                                                                   for p in PARAMS) + " |")
    L += ["", "![resolution](fit_resolution.png)", "", f"Run time {doc['wall_time_s']:.0f} s.", ""]
    atomic_write_text(path, "\n".join(L))


def _fmt_thr(t):
    v, at_start = t
    if v is None:
        return "not reached in the range studied"
    return f"<= {v:.1f} (met at the coarsest level)" if at_start else f"{v:.1f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=12)
    ap.add_argument("--scales", default=",".join(str(s) for s in DEFAULT_SCALES))
    ap.add_argument("--preset", default="balanced")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--reimage-k", type=int, default=REIMAGE_K,
                    help="re-imaged refits per grain for the calibrated error bars (0: none)")
    ap.add_argument("--reimage-max-scale", type=float, default=REIMAGE_MAX_SCALE,
                    help="re-image grains up to this grain scale only (cost grows with the grain)")
    ap.add_argument("--out", default=str(BENCH))
    ap.add_argument("--from-json", help="re-summarise and re-render an earlier fit_resolution.json (no new fits)")
    args = ap.parse_args(argv)
    if args.from_json:
        import json
        with open(args.from_json, encoding="utf-8") as fh:
            doc = json.load(fh)
        for lv in doc["levels"]:
            rows = [r for r in doc["grains"] if r["scale"] == lv["grain_scale"]]
            new = summarise(rows, lv["n_attempted"])
            new["grain_scale"] = lv["grain_scale"]
            lv.clear()
            lv.update(new)
        write_json(os.path.join(args.out, "fit_resolution.json"), doc)
        write_md(doc, os.path.join(args.out, "fit_resolution.md"))
        plot(doc["levels"], os.path.join(args.out, "fit_resolution.png"))
        return 0
    scales = [float(s) for s in args.scales.split(",")]
    n = args.grains
    if args.quick:
        scales, n = scales[:2] + scales[-1:], 3
    t0 = time.perf_counter()
    cal = machine_calibration()
    levels, raw = [], []
    for s in scales:
        rows = []
        for k in range(n):
            r = one_grain(s, seed=1000 * int(10 * s) + k, preset=args.preset,
                          reimage_k=args.reimage_k if s <= args.reimage_max_scale else 0)
            if r is not None:
                rows.append(r)
        lv = summarise(rows, n)
        lv["grain_scale"] = s
        levels.append(lv)
        raw.extend(rows)
        print(f"scale {s:5.1f}: d_eq {lv['d_eq_vox_median']:5.1f} vox, {lv['n_frame_ok']}/{lv['n']} frame ok, "
              f"eps err med {lv.get('eps_abs_err_median', np.nan):.3f} p90 {lv.get('eps_abs_err_p90', np.nan):.3f}, "
              f"asym rel err med {lv.get('asym_rel_err_median', np.nan):.3f} p90 "
              f"{lv.get('asym_rel_err_p90', np.nan):.3f}, RMS z {lv.get('rms_z')}, reimage "
              f"{ {kk: lv.get('reimage', {}).get(kk) for kk in ('n_ok', 'n_tried', 'rms_z', 'cpu_s_median')} }",
              flush=True)
    answer = {"eps_median": threshold(levels, "eps_abs_err_median", EPS_TOL),
              "eps_p90": threshold(levels, "eps_abs_err_p90", EPS_TOL),
              "asym_median": threshold(levels, "asym_rel_err_median", ASYM_TOL),
              "asym_p90": threshold(levels, "asym_rel_err_p90", ASYM_TOL)}
    m = machine()
    doc = {"machine": f"{m['cpu']}, {m['cores']} cores, Python {m['python']}", "calibration": cal,
           "preset": args.preset, "grains_per_level": n, "eps_tolerance": EPS_TOL, "asymmetry_tolerance": ASYM_TOL,
           "levels": levels, "answer": answer, "grains": raw, "wall_time_s": time.perf_counter() - t0,
           "reimage_k": args.reimage_k, "reimage_max_scale": args.reimage_max_scale}
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "fit_resolution.json"), doc)
    write_md(doc, os.path.join(args.out, "fit_resolution.md"))
    plot(levels, os.path.join(args.out, "fit_resolution.png"))
    print(f"answer: {answer}; wrote {args.out}/fit_resolution.* in {doc['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
