#!/usr/bin/env bash
# Issue 36 item 4 under a stress family: the learned verifier against the unguarded arm, against random-of-K (the
# same K candidates, one drawn at random: is it the verifier or the sampling?), optionally against the last
# candidate (a fixed rule), and against the privileged ceiling (the candidate nearest the scripted expert's plan),
# all on the same paired episodes.
#   1. OUT/NAME-verifier-...: a paired run (unguarded + verifier-guarded), --require-unprivileged;
#   2. OUT/NAME-random-..., OUT/NAME-last-..., OUT/NAME-ceiling-...: its unguarded records reused (scripts/guard_reuse_unguarded.py:
#      the unguarded arm reads nothing of the guard), only the guarded arm run.
# Each run is skipped when its summary exists and resumed when it stopped, so an interrupted campaign continues.
# Usage: scripts/verifier_shift_campaign.sh OUT NAME VERIFIER [run options: --suite, --tasks, --backbone, ...]
#   env: FAMILIES ("action"; "none" is the clean condition), SEVERITY (3), INITS (0-19), K (8), PROPOSAL (policy), SIGMA (0.1), SAMPLES (2, with
#        PROPOSAL=mix: how many of the K are policy chunks), WORKERS (1), ARMS ("verifier random ceiling"; also
#        "last": the last candidate, with PROPOSAL=mix SIGMA=0 K=SAMPLES+1 the vote of the policy chunks)
# PROPOSAL=policy: K queries of the stack; under an action family each re-query is a fresh draw of the channel
# (stressors sit between the backbone and the guard), so a selector that reads the candidates can refuse a
# corrupted one. perturb/shift candidates are built around the delivered chunk and carry its corruption; mix builds
# them around the mean of SAMPLES such draws, gripper by their majority vote.
# Tables: python scripts/sample_tables.py (after scripts/publish_run.py on each run).
set -u
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
PY="${RCRM_PYTHON:-.venv/bin/python}"
OUT="${1:?usage: scripts/verifier_shift_campaign.sh OUT NAME VERIFIER [run options]}"
NAME="${2:?usage: scripts/verifier_shift_campaign.sh OUT NAME VERIFIER [run options]}"
VERIFIER="${3:?usage: scripts/verifier_shift_campaign.sh OUT NAME VERIFIER [run options]}"
shift 3
FAMILIES="${FAMILIES:-action}"; SEVERITY="${SEVERITY:-3}"; INITS="${INITS:-0-19}"
K="${K:-8}"; PROPOSAL="${PROPOSAL:-policy}"; SIGMA="${SIGMA:-0.1}"; WORKERS="${WORKERS:-1}"
ARMS="${ARMS:-verifier random ceiling}"; SAMPLES="${SAMPLES:-2}"
# The guard options every arm shares; each arm adds its selector. The reused runs are seeded with the same list.
shared=("k=$K" "proposal=$PROPOSAL" "sigma=$SIGMA")
[ "$PROPOSAL" = mix ] && shared+=("samples=$SAMPLES")
[ -f "$VERIFIER" ] || { echo "verifier_shift_campaign.sh: no verifier at $VERIFIER (scripts/verifier_rest.sh trains one)" >&2; exit 2; }
log() { echo "== $(date +%T) $*"; }
mkdir -p "$OUT"
tag="$PROPOSAL-k$K"
for family in $FAMILIES; do
  # "none": the clean condition (the clean gate's pairs), named so
  if [ "$family" = none ]; then cond=(--stress none); where=clean
  else cond=(--stress "$family" --severity "$SEVERITY"); where="$family-s$SEVERITY"; fi
  base=(--init "$INITS" "${cond[@]}" --guard sample --workers "$WORKERS" --no-progress "$@")
  source_run="$OUT/$NAME-verifier-$tag-$where"
  for arm in $ARMS; do
    run="$OUT/$NAME-$arm-$tag-$where"
    [ -f "$run/summary.json" ] && continue
    unprivileged=(--require-unprivileged)
    case "$arm" in
      verifier) opts=("${shared[@]}" selector=verifier "path=$VERIFIER") ;;
      random|last) opts=("${shared[@]}" "selector=$arm") ;;
      ceiling)  opts=("${shared[@]}" selector=expert); unprivileged=() ;;
      *) echo "verifier_shift_campaign.sh: unknown arm $arm (verifier, random, last, ceiling)" >&2; exit 2 ;;
    esac
    flags=(); for o in "${opts[@]}"; do flags+=(--guard-opt "$o"); done
    resume=()
    if [ "$arm" != verifier ] && [ ! -f "$run/manifest.json" ]; then
      [ -f "$source_run/summary.json" ] || { echo "verifier_shift_campaign.sh: $arm needs $source_run first" >&2; exit 1; }
      $PY scripts/guard_reuse_unguarded.py "$source_run" "$run" "${opts[@]}" || exit 1
    fi
    [ -f "$run/manifest.json" ] && resume=(--resume)
    log "$run"
    $H run "${base[@]}" "${flags[@]}" "${unprivileged[@]}" --out "$run" "${resume[@]}" 2>&1 | grep -v WARNING | tail -3
    [ -f "$run/summary.json" ] || { echo "verifier_shift_campaign.sh: $run did not finish" >&2; exit 1; }
  done
done
log "done"
