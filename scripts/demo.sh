#!/usr/bin/env bash
# Set up the machine, then run the end-to-end demo on the shipped sample data; everything lands in ./report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${1:-report}
.venv/bin/morpho demo --out "$OUT"
# gravity packing of the 200 grains resampled from the fitted ones (dem builds on morpho's library)
.venv/bin/dem demo pack --library "$OUT/library/resampled_200.parquet" --out "$OUT/packing" -q
# a small triaxial test of the same grains: expansion packing, consolidation to 100 kPa, 5% axial strain
# (rerunning the command resumes an interrupted run; about 1.5 min on one core)
.venv/bin/dem triaxial --library "$OUT/library/resampled_200.parquet" --n 200 --confining 100e3 --strain 0.05 \
    --dt 5e-5 --strain-rate 0.05 --log-every 500 --out "$OUT/triaxial" -q > /dev/null
.venv/bin/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
s = json.loads((out / "packing" / "summary.json").read_text())
line = (f"4. [Gravity packing](packing/) of {s['n_grains']} grains in the dem engine: packing fraction "
        f"{s['packing_fraction']:.3f}, mean coordination {s['mean_coordination']:.2f}, at rest: {s['at_rest']}, "
        f"grains outside the box: {s['grains_outside_box']}; VTP series in packing/vtp/ (open grains.pvd in ParaView).\n")
t = json.loads((out / "triaxial" / "summary.json").read_text())
c = t["stages"]["consolidation"]
line += (f"5. [Triaxial test](triaxial/) of {t['n']} grains (dem triaxial): consolidated to {c['p'] / 1e3:.0f} kPa "
         f"(void ratio {c['void_ratio']:.3f}, coordination {c['coordination']:.2f}), sheared to "
         f"{100 * t['final_eps_z']:.0f}% axial strain: peak q/p {t['peak_q_over_p']:.3f}, final eps_v "
         f"{t['final_eps_v']:.4f}; log.csv, stress_strain.png, fabric.png.\n")
with open(out / "index.md", "a") as fh:
    fh.write(line)
print(line, end="")
PY
echo "==> demo finished: open $OUT/index.md"
