#!/usr/bin/env bash
# Rebuild every committed report under reports/ from the current code, one experiment after the
# other, with no cached dataset reused across code versions (every run.json then records the same
# dataset_code_hash and reuse_stale = false). Usage: experiments/regenerate_reports.sh [NAME ...]
# (default: all, cheapest first; --parallel: four streams side by side). Writes a timing log to
# reports/regenerate.log.
# --parallel: the four long runs side by side from the start, each followed by shorter ones
# (table1, spp_convergence and landing are each most of an hour on 2 cores; realism at 14 frames per point,
# its power-based sample size in experiments/realism.toml, is about 3.5x its 4-frame run: the critical path).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--parallel" ]; then
  streams=("table1 coverage calibration_mismatch" "spp_convergence pose_accuracy"
           "realism outer_inner" "landing range calibration")
  pids=()
  for s in "${streams[@]}"; do
    # shellcheck disable=SC2086
    "$0" $s & pids+=($!)
  done
  rc=0
  for p in "${pids[@]}"; do wait "$p" || rc=1; done
  exit $rc
fi
MB=${MB:-.venv/bin/mirrorbench}
ALL=(coverage pose_accuracy calibration_mismatch table1 outer_inner calibration spp_convergence range realism landing)
names=("$@"); [ ${#names[@]} -eq 0 ] && names=("${ALL[@]}")
log=reports/regenerate.log
echo "# $(date -u +%FT%TZ) code $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- mirrorbench || echo '+dirty')" >> "$log"
for n in "${names[@]}"; do
  t0=$(date +%s)
  case $n in
    calibration) $MB calibrate report experiments/calibration.toml ;;
    landing)     $MB landing experiments/landing.toml --no-progress
                 # flights of other code versions (their ids hash the code) are not in runs.parquet:
                 # the folder keeps exactly the landings of this run
                 ${PY:-.venv/bin/python} - <<'PY'
import shutil
from pathlib import Path

import pandas as pd

keep = set(pd.read_parquet("reports/landing/runs.parquet")["landing_id"])
for d in sorted(Path("reports/landing/flights").iterdir()):
    if d.is_dir() and d.name not in keep:
        print(f"regenerate_reports: removing {d} (not a landing of this run)")
        shutil.rmtree(d)
PY
                 ;;
    *)           $MB run "experiments/$n.toml" --no-progress ;;
  esac
  echo "$n $(( $(date +%s) - t0 )) s" >> "$log"
done
