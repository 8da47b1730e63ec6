#!/usr/bin/env bash
# Issue 13's measurement: the ReST loop's rounds, evaluated paired on held-out official init states, and the
# repair-strategy table at equal budget. Every stage is skipped when its summary exists (resumable).
#
#   scripts/rest_campaign.sh OUT
#
# 0. per evaluation family, the guard without learned channels on the official init states, paired in full
# 1. rest: ROUNDS rounds of collect -> filter -> label -> fit on fresh placements (COLLECT per task), backbone
#    BACKBONE, training stress TRAIN (one stacked condition) at severities COLLECT_SEVERITY -> OUT/value/round-R/.
#    A range, not severity 3 alone: under action-burst,gripper-flip@3 the unsteered expert failed all 30 collection
#    episodes, which leaves a failure predictor nothing to tell apart (Brier 0 against a base rate of 1).
# 2. per evaluation family (EVAL_FAMILIES: the training family and families never used in training), on the official
#    init states EVAL_INITS of tasks TASKS: per round, the guard with V and the failure predictor; for the last round
#    also with each alone: the guarded arm only, against step 0's unguarded records (scripts/guard_reuse_unguarded.py:
#    the unguarded arm reads nothing of the guard)
# 3. held-out model metrics: a `variant=record` run under TRAIN on EVAL_INITS, its arm alone (it never steers, so
#    its episodes are the backbone's own; scripts/rest_heldout_metrics.py scores every round's models on them)
# 4. repair strategies at equal budget (REPAIR_FAMILIES): every `repair=` choice, max_queries_step and max_evals fixed
#
# Tables: python scripts/rest_tables.py OUT
set -euo pipefail
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
PY="${PYTHON:-.venv/bin/python}"
OUT="${1:?usage: scripts/rest_campaign.sh OUT}"
BACKBONE="${BACKBONE:-scripted}"; SUITE="${SUITE:-spatial}"; TASKS="${TASKS:-0-9}"
TRAIN="${TRAIN:-action-burst,gripper-flip}"; ROUNDS="${ROUNDS:-2}"; COLLECT="${COLLECT:-fresh:2@100}"
COLLECT_SEVERITY="${COLLECT_SEVERITY:-1,2,3}"
EVAL_INITS="${EVAL_INITS:-0}"; WORKERS="${WORKERS:-2}"
EVAL_FAMILIES="${EVAL_FAMILIES:-$TRAIN action action-noise}"
REPAIR_FAMILIES="${REPAIR_FAMILIES:-action-noise}"; MAX_EVALS="${MAX_EVALS:-16}"; MAX_QUERIES_STEP="${MAX_QUERIES_STEP:-4}"
COMMON=(--suite "$SUITE" --backbone "$BACKBONE" --tasks "$TASKS" --severity 3 --workers "$WORKERS" --no-progress)
mkdir -p "$OUT"
say() { echo "== $(date +%T) $*"; }

paired() {  # paired DIR ARGS...: a full paired run (both arms)
  local dir=$1; shift
  [ -f "$dir/summary.json" ] && return 0
  say "$dir"
  "$H" run "${COMMON[@]}" --guard on --out "$dir" $( [ -d "$dir" ] && echo --resume ) "$@"
}
guarded_only() {  # guarded_only BASE DIR STRESS KEY=VALUE...: BASE's unguarded arm, the guarded arm with these options
  local base=$1 dir=$2 stress=$3; shift 3
  [ -f "$dir/summary.json" ] && return 0
  say "$dir ($*)"
  [ -d "$dir" ] || "$PY" scripts/guard_reuse_unguarded.py "$base" "$dir" "$@"
  local opts=() kv
  for kv in "$@"; do opts+=(--guard-opt "$kv"); done
  "$H" run "${COMMON[@]}" --guard on "${opts[@]}" --init "$EVAL_INITS" --stress "$stress" \
    --out "$dir" --resume
}

# the guard without learned channels, paired in full: these need no model, so they run first
for f in $EVAL_FAMILIES $REPAIR_FAMILIES; do paired "$OUT/eval/$f/base" --init "$EVAL_INITS" --stress "$f"; done

if [ ! -f "$OUT/value/rest.json" ]; then
  say "rest: $ROUNDS rounds under $TRAIN@$COLLECT_SEVERITY on $COLLECT"
  "$H" rest "${COMMON[@]}" --severity "$COLLECT_SEVERITY" --stress "$TRAIN" --init "$COLLECT" --rounds "$ROUNDS" \
    --out "$OUT/value" \
    $( [ -d "$OUT/value" ] && echo --resume )
fi

# held-out model metrics: the training family's official episodes with the recording guard (it never steers)
paired "$OUT/metrics-run" --init "$EVAL_INITS" --stress "$TRAIN" --guard-opt variant=record --only-arm guarded
[ -f "$OUT/heldout_metrics.jsonl" ] || "$PY" scripts/rest_heldout_metrics.py "$OUT/metrics-run" \
  $(for r in $(seq 1 "$ROUNDS"); do echo "$OUT/value/round-$r"; done) > "$OUT/heldout_metrics.jsonl"

# every round's V + failure predictor on every family, then the last round's channels one at a time
for r in $(seq 1 "$ROUNDS"); do
  m="$OUT/value/round-$r"
  for f in $EVAL_FAMILIES; do
    guarded_only "$OUT/eval/$f/base" "$OUT/eval/$f/r$r-both" "$f" "neural=$m/neural.npz" "value=$m/value.npz"
  done
done
m="$OUT/value/round-$ROUNDS"
for f in $EVAL_FAMILIES; do
  guarded_only "$OUT/eval/$f/base" "$OUT/eval/$f/r$ROUNDS-value" "$f" "value=$m/value.npz"
  guarded_only "$OUT/eval/$f/base" "$OUT/eval/$f/r$ROUNDS-neural" "$f" "neural=$m/neural.npz"
done

for f in $REPAIR_FAMILIES; do
  base="$OUT/eval/$f/base"
  # the default repair, vote, is the base run itself (same options): its row is base's
  for s in best-of-n cem beam puct random-shooting; do
    guarded_only "$base" "$OUT/repair/$f/$s" "$f" "repair=$s" "max_evals=$MAX_EVALS" "max_queries_step=$MAX_QUERIES_STEP"
  done
done
# every repair of every guarded run kept the risk rule (rcrm-harness audit exits non-zero if one did not)
for run in "$OUT"/eval/*/* "$OUT"/repair/*/*; do
  [ -f "$run/summary.json" ] && { "$H" audit "$run" > "$run/audit.txt" 2>&1 || echo "AUDIT FAILED: $run"; }
done
say done
