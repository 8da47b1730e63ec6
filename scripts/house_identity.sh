#!/usr/bin/env bash
# Same commands, two commits, same results? From each commit, installed on its own (`pip install --no-deps --target`,
# so each run loads that commit's modules and its own entry points, whatever the layout): a paired stressed run
# (both arms, RCRM-Guard), a calibration run and one `rest` round, compared with scripts/same_results.py (timings and
# provenance left out).
#   scripts/house_identity.sh OLD_REV NEW_REV [WORK_DIR]
# TASKS, INIT and FRESH choose the episodes (default tasks 0-1, official init states 0-9 for the paired run and 10
# fresh placements a task for calibration and rest: 20 pairs each, two envs to build); MAX_STEPS caps every episode
# (default: the suite's budget); WORKERS the worker processes (default 1); ONLY=OLD_REV produces one commit's
# results without comparing (to run the two sides at different times); IGNORE=KEY leaves out a key one side's code
# does not write yet.
set -euo pipefail
cd "$(dirname "$0")/.."
OLD=$1; NEW=$2; WORK="${3:-/tmp/house-identity}"
PY="${PY:-$(pwd)/.venv/bin/python}"
TASKS="${TASKS:-0-1}"; INIT="${INIT:-0-9}"; FRESH="${FRESH:-fresh:10}"; WORKERS="${WORKERS:-1}"
common=(--workers "$WORKERS" --no-progress ${MAX_STEPS:+--max-steps "$MAX_STEPS"})
export RCRM_HARNESS_PLUGINS=libero_suites,builtin_backbones,builtin_stressors,builtin_guards HF_HUB_OFFLINE=1
cli=(-c 'import sys; from harness.cli import main; sys.exit(main())')
produce() {
  local rev=$1 src="$WORK/src-$1" site="$WORK/site-$1" out="$WORK/out-$1"
  [ -d "$src" ] || { mkdir -p "$src"; git archive "$rev" | tar -x -C "$src"; }
  [ -d "$site" ] || "$PY" -m pip install -q --no-deps --no-build-isolation --target "$site" "$src" > /dev/null
  mkdir -p "$out"
  # From $out, not $src: the export's own folders must not shadow what its install put under one namespace.
  (cd "$out" && export PYTHONPATH="$site" && \
   { [ -f paired/summary.json ] || "$PY" "${cli[@]}" run --suite spatial --tasks "$TASKS" --init "$INIT" \
       --stress action-noise --severity 3 --guard on "${common[@]}" --out paired \
       > paired.log 2>&1; } && \
   { [ -f calibration.json ] || "$PY" "${cli[@]}" calibrate --suite spatial --tasks "$TASKS" --init "$FRESH" \
       "${common[@]}" --out calibration.json > calibration.log 2>&1; } && \
   { [ -f rest/rest.json ] || "$PY" "${cli[@]}" rest --suite spatial --tasks "$TASKS" --init "$FRESH" \
       --stress action-noise --severity 3 --rounds 1 "${common[@]}" --out rest \
       > rest.log 2>&1; })
}
if [ -n "${ONLY:-}" ]; then produce "$ONLY"; exit 0; fi
produce "$OLD"; produce "$NEW"
echo "$OLD -> $NEW"
status=0
for what in paired calibration.json rest; do
  "$PY" scripts/same_results.py ${IGNORE:+--ignore "$IGNORE"} "$WORK/out-$OLD/$what" "$WORK/out-$NEW/$what" || status=1
done
exit $status
