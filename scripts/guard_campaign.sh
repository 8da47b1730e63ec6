#!/usr/bin/env bash
# The measurements behind docs/guard.md and docs/scripted.md: the scripted expert on LIBERO-Spatial, 10 tasks x
# init states 0-9, paired unguarded/RCRM-guarded arms, calibrated on init states 40-49. About an hour with
# 2 workers on an idle 2-core machine (~30 episodes a minute). Each step is skipped when its summary exists, so an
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
G="--suite spatial --guard on --calibration $CAL"
run clean $G --init 0-9 --stress none
run action-s3 $G --init 0-9 --stress action --severity 3
run object --suite object --guard off --init 0-9
for s in 1 2 4 5; do run action-s$s $G --init 0-9 --stress action --severity $s; done
# Ablations on init states 0-4 (time); `full` again on those episodes, so every row shares its pairs.
for v in full no-rule no-heuristic no-center requery-only clip-only; do
  run abl-$v $G --init 0-4 --stress action --severity 3 --guard-opt variant=$v
done
# Severity 4 without its one-step delay: which part of the preset the guard cannot repair.
run action-s4-nodelay $G --init 0-4 --stress action --severity 4 --stress-opt action.delay=0
# Stressors that do not reach the scripted expert (no camera, proprio or instruction read): a false-alarm check.
for s in obs-noise lang-paraphrase proprio-noise; do run $s $G --init 0-2 --stress $s --severity 3; done
log done
