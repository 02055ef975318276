#!/usr/bin/env bash
# The settings sweep of docs/tuning.md on a seed-0 tuning rig (never one of the reproduction's).
#
#   benchmarks/tuning/tune_sweep.sh RIG TOLERANCE [MARGIN]
#
# RIG: a folder written by `crossview synth ... --seed 0` (docs/tuning.md has the commands).
# For 2 and 8 labeled cameras (cam00,cam08 and the 8 even cameras): no_aug once, then prior
# and cross at lambda_p 0.5 and 0.1, each with tolerance_px 0 and TOLERANCE; with MARGIN, also
# prior and cross with prior_margin_px MARGIN (tolerance 0). One line per run (benchmarks/tuning/tune.py).
set -euo pipefail
cd "$(dirname "$0")/../.."
rig=$1 tol=$2 margin=${3:-}
py=.venv/bin/python
for labeled in cam00,cam08 cam00,cam02,cam04,cam06,cam08,cam10,cam12,cam14; do
  "$py" benchmarks/tuning/tune.py "$rig" 96 small 600 no_aug '{}' "$labeled" 1
  for lp in 0.5 0.1; do
    for t in 0 "$tol"; do
      "$py" benchmarks/tuning/tune.py "$rig" 96 small 600 prior,cross "{\"lambda_p\": $lp, \"tolerance_px\": $t}" "$labeled" 1
    done
    if [ -n "$margin" ]; then
      "$py" benchmarks/tuning/tune.py "$rig" 96 small 600 prior,cross \
        "{\"lambda_p\": $lp, \"tolerance_px\": 0, \"prior_margin_px\": $margin}" "$labeled" 1
    fi
  done
done
