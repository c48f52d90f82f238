#!/usr/bin/env bash
# Rebuild every committed report under reports/ from the current code, one experiment after the
# other, with no cached dataset reused across code versions (every run.json then records the same
# dataset_code_hash and reuse_stale = false). Usage: experiments/regenerate_reports.sh [NAME ...]
# (default: all, cheapest first). Writes a timing log to reports/regenerate.log.
set -euo pipefail
cd "$(dirname "$0")/.."
MB=${MB:-.venv/bin/mirrorbench}
ALL=(coverage pose_accuracy calibration_mismatch table1 outer_inner calibration spp_convergence range realism landing)
names=("$@"); [ ${#names[@]} -eq 0 ] && names=("${ALL[@]}")
log=reports/regenerate.log
echo "# $(date -u +%FT%TZ) code $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- mirrorbench || echo '+dirty')" >> "$log"
for n in "${names[@]}"; do
  t0=$(date +%s)
  case $n in
    calibration) $MB calibrate report experiments/calibration.toml ;;
    landing)     $MB landing experiments/landing.toml --no-progress ;;
    *)           $MB run "experiments/$n.toml" --no-progress ;;
  esac
  echo "$n $(( $(date +%s) - t0 )) s" >> "$log"
done
