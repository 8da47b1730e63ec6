#!/usr/bin/env bash
# Issue 13, "beyond the preset it was tuned on": every action-channel built-in separately at severity 3, paired
# unguarded/RCRM-guarded arms, scripted expert, LIBERO-Spatial, official init states $INITS (default 0: 10 pairs a
# family), shipped calibration (fresh placements only). Each step is skipped when its summary exists.
# REUSE=DIR: seed each family's run with DIR/<family>'s unguarded arm (an earlier run of the same command; the
# unguarded arm reads nothing of the guard), so a changed guard costs only its guarded arm.
# Usage: scripts/guard_families.sh OUT [extra run args, e.g. --guard-opt abstain=on]
set -u
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
OUT="${1:-results/families}"; shift || true
INITS="${INITS:-0}"
FAMILIES="${FAMILIES:-action-noise action-burst gripper-flip action-drop action-bias action-scale action-delay action}"
mkdir -p "$OUT"
for f in $FAMILIES; do
  [ -f "$OUT/$f/summary.json" ] && continue
  echo "== $(date +%T) $f"
  resume=()
  if [ -n "${REUSE:-}" ] && [ -f "$REUSE/$f/summary.json" ]; then
    [ -f "$OUT/$f/manifest.json" ] || .venv/bin/python scripts/guard_reuse_unguarded.py "$REUSE/$f" "$OUT/$f" || exit 1
    resume=(--resume)
  fi
  $H run --suite spatial --backbone scripted --guard on --init "$INITS" --stress "$f" --severity 3 \
    --workers "${WORKERS:-1}" --no-progress --out "$OUT/$f" "${resume[@]}" "$@" 2>&1 | grep -v WARNING | tail -3
done
echo "== $(date +%T) done"
