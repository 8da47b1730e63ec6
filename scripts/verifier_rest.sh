#!/usr/bin/env bash
# Issue 36 item 3: the ReST rounds of the learned verifier, on fresh placements only (never an official init state).
#   round 0: the sample guard executes the delivered chunk (selector first, or FIRST) and labels every query's K
#            candidates, against the scripted expert (LABEL=expert: label=expert) or by each one's simulated outcome
#            (LABEL=consequence: label=rollout, while ROLLOUTS simulations last in an episode), dumping each query;
#            the verifier is trained on that dump with the same label.
#   round r: the guard executes the candidate the current verifier (round r-1's model) prefers, labels and dumps as
#            before, on placements of its own (fresh:N@SEED+r, run seed SEED+r); the verifier is retrained on every
#            dump so far (on-policy search data accumulates).
# Each round's run resumes and its training is skipped when its model exists, so an interrupted loop continues.
# Usage: scripts/verifier_rest.sh OUT [run options: --suite, --tasks, --backbone, --backbone-opt, --stress, ...]
#   env: ROUNDS (3), FRESH (placements per task and round, 20), SEED (0), K (8), PROPOSAL (perturb), SIGMA (0.1),
#        EPOCHS (30), WORKERS (1), MAX_STEPS (empty: the suite's), LABEL (expert or consequence), ROLLOUTS (20),
#        FIRST (round 0's selector: first, or random to execute the equal-budget control's choices)
# Models: OUT/round-R/verifier.pt with verifier.card.json and verifier.card.md beside it.
set -u
cd "$(dirname "$0")/.."
H="${RCRM_HARNESS:-.venv/bin/rcrm-harness}"
OUT="${1:?usage: scripts/verifier_rest.sh OUT [run options]}"; shift
ROUNDS="${ROUNDS:-3}"; FRESH="${FRESH:-20}"; SEED="${SEED:-0}"
K="${K:-8}"; PROPOSAL="${PROPOSAL:-perturb}"; SIGMA="${SIGMA:-0.1}"; EPOCHS="${EPOCHS:-30}"
LABEL="${LABEL:-expert}"; FIRST="${FIRST:-first}"
case "$LABEL" in
  expert) guard_label=(--guard-opt label=expert) ;;
  consequence) guard_label=(--guard-opt label=rollout --guard-opt "rollouts=${ROLLOUTS:-20}") ;;
  *) echo "verifier_rest.sh: LABEL=$LABEL: choose expert or consequence" >&2; exit 2 ;;
esac
for a in "$@"; do
  case "$a" in
    --init|--init=*|--episodes|--episodes=*|--out|--out=*|--seed|--seed=*|--guard|--guard=*)
      echo "verifier_rest.sh: $a is set by the loop (fresh placements, round seeds, the sample guard); drop it" >&2
      exit 2 ;;
  esac
done
steps=(); [ -n "${MAX_STEPS:-}" ] && steps=(--max-steps "$MAX_STEPS")
mkdir -p "$OUT"
dumps=()
for ((r = 0; r < ROUNDS; r++)); do
  run="$OUT/round-$r.run"
  if ((r == 0)); then select=(--guard-opt "selector=$FIRST")
  else select=(--guard-opt selector=verifier --guard-opt "path=$OUT/round-$((r - 1))/verifier.pt"); fi
  if [ ! -f "$run/summary.json" ]; then
    resume=(); [ -f "$run/manifest.json" ] && resume=(--resume)
    echo "== $(date +%T) round $r: run ${select[*]}"
    $H run --init "fresh:$FRESH@$((SEED + r))" --seed "$((SEED + r))" --only-arm guarded \
      --guard sample --guard-opt "k=$K" --guard-opt "proposal=$PROPOSAL" --guard-opt "sigma=$SIGMA" \
      "${guard_label[@]}" --guard-opt "dump=$run/dump" "${select[@]}" \
      --workers "${WORKERS:-1}" --no-progress "${steps[@]}" --out "$run" "${resume[@]}" "$@" 2>&1 \
      | grep -v WARNING | tail -3
    [ -f "$run/summary.json" ] || { echo "verifier_rest.sh: round $r's run did not finish ($run)" >&2; exit 1; }
  fi
  dumps+=("$run/dump")
  model="$OUT/round-$r/verifier.pt"
  if [ ! -f "$model" ]; then
    echo "== $(date +%T) round $r: train on ${#dumps[@]} dump(s)"
    $H verifier train --data "${dumps[@]}" --out "$model" --rounds "$((r + 1))" --epochs "$EPOCHS" \
      --seed "$SEED" --label "$LABEL" || exit 1
  fi
done
echo "== $(date +%T) done: $OUT/round-$((ROUNDS - 1))/verifier.pt"
