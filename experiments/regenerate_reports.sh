#!/usr/bin/env bash
# Rebuild every committed report under reports/ from the current code, one experiment after the
# other, with no cached dataset reused across code versions (every run.json then records the same
# dataset_code_hash and reuse_stale = false). Usage: experiments/regenerate_reports.sh [NAME ...]
# (default: all, cheapest first; --parallel: four streams side by side). Writes a timing log to
# reports/regenerate.log.
# --parallel: the four long runs side by side from the start, each followed by shorter ones
# (table1, spp_convergence, realism and landing are each most of an hour on 2 cores; stream_effects
# follows table1 in its stream because it reuses Table 1's rendered frames from cache/frames).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--parallel" ]; then
  streams=("table1 stream_effects coverage calibration_mismatch" "spp_convergence pose_accuracy stream_realism"
           "realism outer_inner realism_limits" "landing range calibration")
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
ALL=(stream_realism coverage pose_accuracy calibration_mismatch table1 stream_effects outer_inner calibration
     spp_convergence range realism realism_limits landing)
names=("$@"); [ ${#names[@]} -eq 0 ] && names=("${ALL[@]}")
log=reports/regenerate.log
echo "# $(date -u +%FT%TZ) code $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- mirrorbench || echo '+dirty')" >> "$log"
for n in "${names[@]}"; do
  t0=$(date +%s)
  case $n in
    calibration) $MB calibrate report experiments/calibration.toml ;;
    stream_realism) $MB realism stream scenes/table1_indoor.toml --fit --no-progress ;;
    realism_limits) $MB realism limits scenes/table1_indoor.toml --no-progress ;;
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
