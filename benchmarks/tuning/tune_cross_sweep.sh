#!/usr/bin/env bash
# The L_S-options sweep of docs/tuning.md on a seed-0 tuning rig (never one of the reproduction's).
#
#   benchmarks/tuning/tune_cross_sweep.sh RIG TOLERANCE SPEC_JSON [SPEC_JSON ...]
#
# For 2 and 8 labeled cameras (cam00,cam08 and the 8 even cameras): prior once, then cross with
# each SPEC_JSON (spec fields, e.g. '{"lambda_s": 0.3, "source_push": "labeled"}'), all at
# lambda_p 0.1 and the given tolerance_px. One line per run (benchmarks/tuning/tune.py), two runs at a
# time, one torch thread each. PRIOR=0 skips the prior runs (they repeat to the digit).
set -euo pipefail
cd "$(dirname "$0")/../.."
rig=$1 tol=$2
shift 2
with_tolerance() { .venv/bin/python -c 'import json, sys; d = json.loads(sys.argv[1]); d["tolerance_px"] = float(sys.argv[2]); print(json.dumps(d))' "$1" "$tol"; }
jobs=()
for labeled in cam00,cam08 cam00,cam02,cam04,cam06,cam08,cam10,cam12,cam14; do
  if [ "${PRIOR:-1}" != 0 ]; then jobs+=("prior|$(with_tolerance '{}')|$labeled"); fi
  for variant in "$@"; do
    jobs+=("cross|$(with_tolerance "$variant")|$labeled")
  done
done
printf '%s\n' "${jobs[@]}" | xargs -P 2 -d '\n' -I{} sh -c \
  'IFS="|" read -r method spec labeled <<JOB
{}
JOB
  .venv/bin/python benchmarks/tuning/tune.py "$0" 96 small 600 "$method" "$spec" "$labeled" 1' "$rig"
