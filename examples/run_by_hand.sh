#!/usr/bin/env bash
# The four subcommands by hand, file to file, as a user would run them:
#   trajectory.json --plan--> plan.json --scan--> scan/ --calibrate--> calibration.json
#   --reconstruct--> vol.raw + vol.mhd (+ slice PNGs)
# Usage: examples/run_by_hand.sh [OUT_DIR]   (from the repository root; about 2 minutes)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-by-hand-out}
mkdir -p "$out"
robct() { cargo run --release --quiet -- "$@"; }

# A 90-projection circle in the paper's lab (examples/setup.json is the built-in lab).
cat > "$out/trajectory.json" <<JSON
{"kind": "circle", "count": 90, "range_deg": 360.0, "isocentre_mm": [0, 0, 400]}
JSON

# 1. Plan: IK, collision and beam-occlusion checks, joint paths, timing; a preview picture.
robct plan --trajectory "$out/trajectory.json" --setup "$here/setup.json" \
  --out "$out/plan.json" --preview "$out/plan.png"

# 2. Scan (simulated): the walnut in the holder, robot errors of 0.5 mm / 0.5 degrees.
robct scan --plan "$out/plan.json" --out "$out/scan" --phantom walnut \
  --dose 20000 --error-mm 0.5 --error-deg 0.5 --seed 7 --force

# 3. Calibrate: sphere detection and per-frame pose fitting, overlays, RTK/ASTRA exports.
#    (exit status 1 means some frame failed; it keeps its nominal pose and is marked.)
robct calibrate "$out/scan" --out "$out/calibration.json" --overlays "$out/overlays" \
  --export astra "$out/vectors.txt" --export rtk "$out/geometry.xml" || echo "some frames failed calibration"

# 4. Reconstruct with the calibrated poses (4 x 4 binned frames, 0.4 mm voxels).
robct reconstruct --calibration "$out/calibration.json" --out "$out/vol.raw" \
  --size 108,108,148 --voxel-mm 0.4 --iterations 50 --bin 4

echo "done: $out/vol.mhd (open in 3D Slicer, Fiji, ParaView), slices $out/vol_xy.png $out/vol_xz.png $out/vol_yz.png"
