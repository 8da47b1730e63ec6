#!/usr/bin/env bash
# The measurements behind docs/guard.md and docs/scripted.md: the scripted expert on LIBERO-Spatial, 10 tasks x
# official init states 0-9, paired unguarded/RCRM-guarded arms, calibrated on fresh placements only (fresh:10, ten
# seeded placements per task, none of them an official init state). About an hour with 2 workers on an idle 2-core
# machine (~30 episodes a minute). Each step is skipped when its summary exists, so an interrupted campaign continues
# where it stopped. INITS / ABL_INITS / OTHER_INITS shrink it (what docs/guard.md says was run).
# Then: python scripts/guard_tables.py results/final
set -u
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
OUT="${1:-results/final}"
CAL=$OUT/calibration.json
WORKERS="${WORKERS:-2}"
INITS="${INITS:-0-9}"
ABL_INITS="${ABL_INITS:-0-4}"
OTHER_INITS="${OTHER_INITS:-0-2}"
log() { echo "== $(date +%T) $*"; }
run() {
  local out=$1; shift
  [ -f "$OUT/$out/summary.json" ] && return
  log "$out: $*"
  $H --backbone scripted --workers "$WORKERS" --no-progress --out "$OUT/$out" "$@" 2>&1 | grep -v WARNING | tail -3
}
mkdir -p "$OUT"
[ -f "$CAL" ] || $H calibrate --suite spatial --backbone scripted --init fresh:10 --workers "$WORKERS" --no-progress \
  --out "$CAL" --run-dir "$OUT/calibration.run"
G="--suite spatial --guard on --calibration $CAL"
run clean $G --init "$INITS" --stress none
run action-s3 $G --init "$INITS" --stress action --severity 3
for s in 1 2 4 5; do run action-s$s $G --init "$INITS" --stress action --severity $s; done
# Ablations on fewer init states (time); `full` again on those episodes, so every row shares its pairs (the
# severity-3 run itself when it covered the same init states).
[ "$ABL_INITS" = "$INITS" ] && [ ! -e "$OUT/abl-full" ] && ln -s action-s3 "$OUT/abl-full"
for v in full no-rule no-heuristic no-center requery-only clip-only; do
  run abl-$v $G --init "$ABL_INITS" --stress action --severity 3 --guard-opt variant=$v
done
# Severity 4 without its one-step delay: which part of the preset the guard cannot repair.
run action-s4-nodelay $G --init "$ABL_INITS" --stress action --severity 4 --stress-opt action.delay=0
# Stressors that do not reach the scripted expert (no camera, proprio or instruction read): a false-alarm check.
for s in obs-noise lang-paraphrase proprio-noise; do run $s $G --init "$OTHER_INITS" --stress $s --severity 3; done
run object --suite object --guard off --init "$INITS"
log done
