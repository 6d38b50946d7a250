"""Helpers shared by the benchmark and figure scripts: atomic JSON/Markdown output, machine info."""
import json
import os
import platform
from pathlib import Path

from morpho._atomic import atomic_write_text  # noqa: F401  (re-exported for the scripts)

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def write_json(path, data):
    atomic_write_text(path, json.dumps(data, indent=2, default=float) + "\n")


def machine():
    import numpy as np
    return {"python": platform.python_version(), "numpy": np.__version__, "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count()}


def machine_calibration(repeats=7):
    """Time a fixed single-threaded NumPy/SciPy workload (the machine's calibration figure).

    Every benchmark records this figure in the same run as its own timings, so tables from different machines
    compare: divide a timing by ``calibration_s`` to get a machine-independent cost in "calibration units".
    The workload is deterministic and single-threaded (BLAS is not used): a 2^18-point complex FFT, a sort of
    10^6 floats, 2x10^5 cKDTree queries on 10^5 points and 2x10^6 elementwise ``exp``/``log``/``pow``.

    Returns
    -------
    dict
        ``calibration_s`` (median seconds of one workload), ``calibration_runs_s`` (every repeat),
        ``calibration_workload`` (a description).
    """
    import time

    import numpy as np
    from scipy.fft import fft
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(20261217)
    sig = rng.standard_normal(2 ** 18) + 1j * rng.standard_normal(2 ** 18)
    arr = rng.random(10 ** 6)
    pts = rng.random((10 ** 5, 3))
    qry = rng.random((2 * 10 ** 5, 3))
    x = rng.random(2 * 10 ** 6) + 0.5
    tree = cKDTree(pts)

    def work():
        fft(sig, workers=1)
        np.sort(arr, kind="quicksort")
        tree.query(qry, k=1, workers=1)
        np.power(np.exp(np.log(x)), 0.7)

    work()  # warm caches and lazy imports
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        work()
        runs.append(time.perf_counter() - t0)
    return {"calibration_s": float(np.median(runs)), "calibration_runs_s": [float(r) for r in runs],
            "calibration_workload": "fft 2^18 complex + sort 1e6 + cKDTree 2e5 queries on 1e5 points + "
                                    "exp/log/pow of 2e6 doubles, one thread, median of %d" % repeats}


def md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out) + "\n"
