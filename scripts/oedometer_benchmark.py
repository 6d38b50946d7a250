"""Oedometer curve of a library matched to the Sand Atlas Ottawa table: ``benchmarks/oedometer/``.

Builds the library (``morpho library --match ottawa-0000009.csv --n 300``), runs ``dem oedometer`` on it (loading
50, 100, 200, 400 kPa and back down through 200, 100, 50 kPa; resumable: rerunning the script continues the run in
``--work``), optionally checks the resume after a SIGKILL (``--kill-check``: a second run of the same command killed
inside the consolidation, rerun, its ``log.csv`` and ``final.npz`` compared with the uninterrupted run's), and writes
``oedometer.md`` (table of the stages, Cc, Cs, K0), ``compression.png`` and ``summary.json``.

Usage::

    python scripts/oedometer_benchmark.py [--work /tmp/oedometer_bench] [--out benchmarks/oedometer] [--kill-check]
        [--default] [--snow]
"""
import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TABLE = os.path.join(os.path.dirname(ROOT), "shared", "data", "sand_atlas", "ottawa-0000009.csv")
BIN = os.path.dirname(sys.executable)
STRESSES = "50e3,100e3,200e3,400e3"
#: the benchmark's options (besides the required ones): a medium-dense specimen (friction 0.3 in the preparation
#: and in the stages, so the stage transitions do not change the friction), stage and consolidation caps
OPTIONS = ["--unload", "--friction-consolidation", "0.3", "--friction", "0.3", "--stage-max-steps", "60000",
           "--set", "consolidation_max_steps=100000", "-q"]


def command(lib, n, out):
    return [os.path.join(BIN, "dem"), "oedometer", "--library", lib, "--n", str(n), "--stress", STRESSES,
            "--out", out] + OPTIONS


def timed(cmd, run):
    """Run ``cmd`` (the command on the folder ``run``); the wall clock of the run that produced the folder's
    results (s): measured when the folder was new, else the one recorded then (``run/../<name>.wall``)."""
    rec = run.rstrip("/") + ".wall"
    fresh = not os.path.exists(os.path.join(run, "summary.json"))
    t0 = time.time()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    if fresh:
        with open(rec, "w") as fh:
            fh.write(repr(time.time() - t0))
    with open(rec) as fh:
        return float(fh.read())


def kill_check(lib, n, work, ref):
    """Run the command in ``work/killed``, SIGKILL it once the log has a consolidation row past its first
    checkpoint, rerun it, compare with the uninterrupted run ``ref``."""
    out = os.path.join(work, "killed")
    shutil.rmtree(out, ignore_errors=True)
    p = subprocess.Popen(command(lib, n, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed_at = None
    while p.poll() is None:
        time.sleep(0.5)
        try:
            with open(os.path.join(out, "log.csv")) as fh:
                rows = [line.split(",")[:2] for line in fh.read().split("\n")[1:-1]]
        except OSError:
            continue
        cons = [int(r[1]) for r in rows if r[0] == "consolidation"]
        if len(cons) >= 2 and os.path.exists(os.path.join(out, "checkpoint.npz")) and \
                cons[-1] - cons[0] >= 3000:
            p.send_signal(signal.SIGKILL)
            p.wait()
            killed_at = ("consolidation", cons[-1])
            break
    subprocess.run(command(lib, n, out), check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(out, "log.csv"), "rb") as a, open(os.path.join(ref, "log.csv"), "rb") as b:
        same_log = a.read() == b.read()
    fa, fb = np.load(os.path.join(out, "final.npz")), np.load(os.path.join(ref, "final.npz"))
    differ = [k for k in fa.files if not (np.array_equal(fa[k], fb[k], equal_nan=True) if fa[k].dtype.kind == "f"
                                          else np.array_equal(fa[k], fb[k]))]
    return {"killed_at": killed_at, "log_identical": same_log, "final_arrays_differing": differ,
            "final_arrays": len(fa.files)}


def section(title, intro, cmd, run, png, out):
    """Run ``cmd`` into ``run`` (or reuse it); the lines of an md section with its stage table (and ``png``)."""
    wall = timed(cmd, run)
    shutil.copyfile(os.path.join(run, "compression.png"), os.path.join(out, png))
    with open(os.path.join(run, "summary.json")) as fh:
        s = json.load(fh)
    c = s["stages"]["consolidation"]
    lines = ["", f"## {title}", "", intro + f" Consolidation: stop `{c['stop_reason']}` after {c['steps']} steps, "
             f"e = {c['void_ratio']:.4f}, unbalanced force {c['unbalanced_force']:.2g}; dt auto = {s['dt']:.4g} s.",
             "", "| stage | sigma_v goal (kPa) | stop | steps | sigma_v (kPa) | sigma_h (kPa) | K0 | e | eps_axial |",
             "|---|---|---|---|---|---|---|---|---|"]
    for x in s["stages"]["oedometer"]:
        lines.append(f"| {x['name']} | {x['target'] / 1e3:g} | {x['stop_reason']} | {x['steps']} | "
                     f"{x['sigma_v'] / 1e3:.2f} | {x['sigma_h'] / 1e3:.2f} | {x['K0']:.3f} | {x['void_ratio']:.4f} | "
                     f"{x['eps_axial']:.5f} |")
    lines += ["", f"Cc = {s['Cc']:.4f} (RMS residual {s['Cc_residual']:.2g}), Cs = {s['Cs']:.4f} (RMS residual "
                  f"{s['Cs_residual']:.2g}), Cs / Cc = {s['Cs'] / s['Cc']:.2f}; largest |eps_lateral| "
                  f"{s['max_abs_eps_lateral']:g}; wall clock {wall:.0f} s (1 thread, 2 shared cores).",
              "", f"![{title}]({png})"]
    return lines


def default_section(lib, n, work, out):
    """The command with its defaults only (frictionless dense preparation)."""
    cmd = [os.path.join(BIN, "dem"), "oedometer", "--library", lib, "--n", str(n), "--stress", STRESSES, "--unload",
           "--out", os.path.join(work, "default_run"), "-q"]
    return section("The same library with the defaults only (frictionless preparation, dense)",
                   f"`dem oedometer --library ottawa300.json --n {n} --stress {STRESSES} --unload --out D` "
                   "(friction 0 in the preparation, 0.3 in the stages).", cmd, os.path.join(work, "default_run"),
                   "compression_default.png", out)


def snow_section(work, out):
    """Fit the grains of snow.tif, build a library of the converged fits, run the benchmark's command on 150 of
    them; the lines of the md section (and ``compression_snow.png``)."""
    ct = os.path.join(os.path.dirname(ROOT), "shared", "data", "ct", "snow.tif")
    fits = os.path.join(work, "snow_fits.json")
    lib = os.path.join(work, "snow_lib.json")
    if not os.path.exists(fits):
        subprocess.run([os.path.join(BIN, "morpho"), "fit", ct, "--ct", "--voxel-size", "5e-5", "--threshold",
                        "otsu", "-o", fits], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if not os.path.exists(lib):
        subprocess.run([os.path.join(BIN, "morpho"), "library", "--from-fits", fits, "-o", lib], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = os.path.join(work, "snow_run")
    return section("150 grains fitted from the snow CT scan",
                   "`morpho fit ../shared/data/ct/snow.tif --ct --voxel-size 5e-5 --threshold otsu`, `morpho library "
                   "--from-fits` (the converged fits), the benchmark's command with `--n 150`.",
                   command(lib, 150, run), run, "compression_snow.png", out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default="/tmp/oedometer_bench")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "oedometer"))
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--kill-check", action="store_true")
    ap.add_argument("--default", action="store_true",
                    help="also the command with its defaults only on the Ottawa library (a few minutes)")
    ap.add_argument("--snow", action="store_true",
                    help="also the library fitted from ../shared/data/ct/snow.tif (morpho fit, 150 grains)")
    args = ap.parse_args(argv)
    os.makedirs(args.work, exist_ok=True)
    os.makedirs(args.out, exist_ok=True)
    lib = os.path.join(args.work, "ottawa300.json")
    if not os.path.exists(lib):
        subprocess.run([os.path.join(BIN, "morpho"), "library", "--match", TABLE, "--n", str(args.n), "--seed", "0",
                        "-o", lib], check=True)
    run = os.path.join(args.work, "run")
    wall = timed(command(lib, args.n, run), run)
    with open(os.path.join(run, "summary.json")) as fh:
        s = json.load(fh)
    kc = kill_check(lib, args.n, args.work, run) if args.kill_check else None
    shutil.copyfile(os.path.join(run, "compression.png"), os.path.join(args.out, "compression.png"))
    shutil.copyfile(os.path.join(run, "summary.json"), os.path.join(args.out, "summary.json"))
    c = s["stages"]["consolidation"]
    k0 = [x["K0"] for x in s["stages"]["oedometer"]]
    lines = [
        "# Oedometric compression of 300 grains matched to the Sand Atlas Ottawa table",
        "",
        "Generated by `python scripts/oedometer_benchmark.py" + (" --kill-check" if kc else "") +
        (" --default" if args.default else "") + (" --snow" if args.snow else "") + "`. Library: "
        "`morpho library --match ../shared/data/sand_atlas/ottawa-0000009.csv --n 300 --seed 0`. Command:",
        "",
        "```",
        "dem oedometer --library ottawa300.json --n 300 --stress " + STRESSES + " --out run " + " ".join(OPTIONS[:-1]),
        "```",
        "",
        f"Rigid-wall box, linear contacts (kn = kt = 100 MPa x r_mean = {s['kn']:.4g} N/m), dt auto = "
        f"{s['dt']:.4g} s, local damping 0.3, grain friction 0.3 in the preparation and the stages. Isotropic "
        f"consolidation to 50 kPa: stop `{c['stop_reason']}` after {c['steps']} steps, e = {c['void_ratio']:.4f}. "
        "Then the four lateral walls are fixed and the z walls servo sigma_v through the stages; each stage stops "
        "when sigma_v is within 1% of its goal and the unbalanced force ratio is below 1e-3 (or on the plateau "
        "rule, or at its step cap).",
        "",
        "| stage | sigma_v goal (kPa) | stop | steps | sigma_v (kPa) | sigma_h (kPa) | K0 | e | eps_axial | "
        "eps_lateral | unbalanced |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for x in s["stages"]["oedometer"]:
        lines.append(f"| {x['name']} | {x['target'] / 1e3:g} | {x['stop_reason']} | {x['steps']} | "
                     f"{x['sigma_v'] / 1e3:.2f} | {x['sigma_h'] / 1e3:.2f} | {x['K0']:.3f} | {x['void_ratio']:.4f} | "
                     f"{x['eps_axial']:.5f} | {x['eps_lateral']:.1g} | {x['unbalanced_force']:.2g} |")
    lines += [
        "",
        f"- compression index Cc = {s['Cc']:.4f} (least squares of e on log10 sigma_v over the 4 loading stages; "
        f"RMS residual {s['Cc_residual']:.2g} in e)",
        f"- swelling index Cs = {s['Cs']:.4f} (over 400 kPa and the 3 unloading stages; RMS residual "
        f"{s['Cs_residual']:.2g}); Cs / Cc = {s['Cs'] / s['Cc']:.2f}",
        f"- largest |eps_lateral| over the oedometric stages: {s['max_abs_eps_lateral']:g} (the lateral walls do not "
        "move)",
        f"- wall clock of the run: {wall:.0f} s (1 thread, on 2 cores shared with other jobs)",
        "",
        f"K0 of load_1 is that of the isotropic consolidation at the same stress ({k0[0]:.3f}); on virgin "
        f"loading it falls ({', '.join(f'{v:.3f}' for v in k0[1:len(s['stresses'])])}): Jaky's K0 = 1 - sin(phi) "
        f"gives phi = {math.degrees(math.asin(1 - k0[len(s['stresses']) - 1])):.1f} deg at the last loading stage; "
        "it rises again on unloading (overconsolidation).",
        "",
        "![e against log sigma_v and K0](compression.png)",
    ]
    if kc:
        lines += ["", f"Resume after SIGKILL: a second run of the same command killed at {kc['killed_at'][0]} step "
                      f"{kc['killed_at'][1]} and rerun: log.csv identical to the uninterrupted run's: "
                      f"{kc['log_identical']}; arrays of final.npz differing: {kc['final_arrays_differing'] or 'none'}"
                      f" (of {kc['final_arrays']})."]
    if args.default:
        lines += default_section(lib, args.n, args.work, args.out)
    if args.snow:
        lines += snow_section(args.work, args.out)
    with open(os.path.join(args.out, "oedometer.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(json.dumps({"Cc": s["Cc"], "Cs": s["Cs"], "K0": s["K0"], "kill_check": kc}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
