#!/usr/bin/env bash
# Same commands, two commits, same results? A paired stressed run (both arms, RCRM-Guard) and a calibration run,
# each from a clean export of the commit, compared with scripts/same_results.py (timings left out).
#   scripts/house_identity.sh OLD_REV NEW_REV [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
OLD=$1; NEW=$2; WORK="${3:-/tmp/house-identity}"
PY="$(pwd)/.venv/bin/python"
export RCRM_HARNESS_PLUGINS=libero_suites,builtin_backbones,builtin_stressors,builtin_guards HF_HUB_OFFLINE=1
for rev in "$OLD" "$NEW"; do
  src="$WORK/src-$rev"; out="$WORK/out-$rev"
  [ -d "$src" ] || { mkdir -p "$src"; git archive "$rev" | tar -x -C "$src"; }
  mkdir -p "$out"
  (cd "$src" && export PYTHONPATH="$src" && \
   [ -f "$out/paired/summary.json" ] || "$PY" -c 'import sys; from harness.cli import main; sys.exit(main())' run \
     --suite spatial --tasks 0 --init 0-1 --stress action-noise --severity 3 --guard on --workers 1 --no-progress \
     --out "$out/paired" > "$out/paired.log" 2>&1
   [ -f "$out/calibration.json" ] || "$PY" -c 'import sys; from harness.cli import main; sys.exit(main())' calibrate \
     --suite spatial --tasks 0 --init fresh:2 --workers 1 --no-progress --out "$out/calibration.json" \
     > "$out/calibration.log" 2>&1)
done
echo "$OLD -> $NEW"
"$PY" scripts/same_results.py "$WORK/out-$OLD/paired" "$WORK/out-$NEW/paired"
"$PY" scripts/same_results.py "$WORK/out-$OLD/calibration.json" "$WORK/out-$NEW/calibration.json"
