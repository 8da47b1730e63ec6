#!/usr/bin/env bash
# The measurements behind docs/guard.md and docs/scripted.md: the scripted expert on LIBERO-Spatial, 10 tasks x
# init states 0-9, paired unguarded/RCRM-guarded arms, calibrated on init states 40-49. About 70 minutes with
# 2 workers on an idle 2-core machine (~35 episodes a minute). Each step is skipped when its summary exists, so an
# interrupted campaign continues where it stopped. Then: python scripts/guard_tables.py results/final
set -u
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
OUT="${1:-results/final}"
CAL=$OUT/calibration.json
WORKERS="${WORKERS:-2}"
log() { echo "== $(date +%T) $*"; }
run() {
  local out=$1; shift
  [ -f "$OUT/$out/summary.json" ] && return
  log "$out: $*"
  $H --backbone scripted --workers "$WORKERS" --no-progress --out "$OUT/$out" "$@" 2>&1 | grep -v WARNING | tail -3
}
mkdir -p "$OUT"
[ -f "$CAL" ] || $H calibrate --suite spatial --backbone scripted --init 40-49 --workers "$WORKERS" --no-progress \
  --out "$CAL" --run-dir "$OUT/calibration.run"
G="--suite spatial --guard on --calibration $CAL --init 0-9"
run clean $G --stress none
run action-s3 $G --stress action --severity 3
run object --suite object --guard off --init 0-9
for s in 1 2 4 5; do run action-s$s $G --stress action --severity $s; done
for v in no-rule no-heuristic no-center requery-only clip-only; do
  run abl-$v $G --stress action --severity 3 --guard-opt variant=$v
done
run obs-noise $G --stress obs-noise --severity 3
run lang-paraphrase $G --stress lang-paraphrase --severity 3
run proprio-noise $G --stress proprio-noise --severity 3
log done
