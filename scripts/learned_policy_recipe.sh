#!/usr/bin/env bash
# A learned visuomotor policy trained here, from the harness's own demonstrations, then measured with the harness:
#   demos (scripted expert, fresh placements, seed 0) -> lerobot-train (ACT from scratch, a checkpoint every 1000
#   steps) -> checkpoint selection (clean success of each checkpoint on fresh placements of seed 2) -> calibrate the
#   guard on the chosen one (fresh placements, seed 1) -> paired evaluation on the official init states. The four
#   sets of initial scenes are disjoint, so neither the choice nor the calibration flatters the reported rates.
#
#   SUITE=spatial TASK=0 SIZE=64 STEPS=4000 scripts/learned_policy_recipe.sh
#   DEMO_STRESS=action-noise DEMO_SEVERITY=2 DEMO_CHUNK=1 ...   the same with DART-style demonstrations (below)
#
# The policy: LeRobot ACT from scratch (no pretrained weights can be downloaded here), 64x64 frames of both cameras,
# dim_model 256 / feed-forward 1024 (19M parameters, 11M of them the ResNet-18), chunk 20, 10 actions executed per
# query, learning rate 1e-4 (LeRobot's ACT default, 1e-5, is meant for fine-tuning a pretrained ResNet).
# CPU cost per training step depends on the machine: 0.4 s (2 threads, idle) on the 2-core machine the recipe was
# written on, 1.83 s (2 threads, idle) / 2.05 s (1 thread) / 2.4 s (1 thread, an evaluation on the other core) on a
# slower 2-core one (where env.step with both cameras takes 800 ms), so STEPS=4000 is 30 min to 2.5 h. Collection
# renders both cameras at every step (what a dataset needs): 30 demonstrations took 24 min with 2 workers there.
# Under a loaded machine set THREADS=1: two OpenMP threads that lose their cores to other processes were 10x slower.
# Re-running the script picks up where it stopped: demos resume, training resumes from its last checkpoint.
# Checkpoints stay out of git: this script rebuilds them (not bit for bit: CPU training here is not reproducible,
# and two trainings of one command landed far apart, docs/learned-policy.md).
#
# Checkpoint selection (SELECT_INITS, default fresh:10@2; SELECT_INITS=none takes the last checkpoint, as the
# recipe did before): the training loss is no guide, since on task 0 it kept falling while success collapsed from
# 11/20 at step 4000 to 1/20 at 6000 (docs/learned-policy.md). The runs and the choice: $OUT/select/fresh_10_2/.
# Evaluation of the chosen checkpoint STEP, under $OUT/eval/STEP-cal_fresh_10_1 (the calibration's placements name the
# folder: every run in it uses that calibration; each stage skipped when done, resumable): clean
# success on official init states EVAL_INITS (the policy never saw them), every stress family at severity 3 on
# STRESS_INITS, and severity sweeps of obs-noise, visual-patch, sim-camera and the action preset on SWEEP_INITS; all
# paired, unguarded vs RCRM-guarded, the guard calibrated on fresh placements of this checkpoint. Tables:
#   E=$OUT/eval/STEP-cal_fresh_10_1; python scripts/stress_table.py $E/clean $E/s3/* $E/sweep*/*
set -euo pipefail
cd "$(dirname "$0")/.."
H=.venv/bin
SUITE="${SUITE:-spatial}"; TASK="${TASK:-0}"; SIZE="${SIZE:-64}"; DEMOS="${DEMOS:-50}"; STEPS="${STEPS:-4000}"
CHUNK="${CHUNK:-20}"; EXECUTE="${EXECUTE:-10}"; EVAL_INITS="${EVAL_INITS:-0-49}"; THREADS="${THREADS:-2}"
STRESS_INITS="${STRESS_INITS:-0-9}"; SWEEP_INITS="${SWEEP_INITS:-0-4}"; WORKERS="${WORKERS:-2}"
OUT="${OUT:-results/learned/${SUITE}-t${TASK}-${SIZE}px}"
SELECT_INITS="${SELECT_INITS:-fresh:10@2}"; CALIBRATION_INITS="${CALIBRATION_INITS:-fresh:10@1}"
# MAX_STEPS=N shortens every episode after training (a departure from the protocol that each manifest records): for
# checking the recipe's wiring (tests/test_scripts.py), never for a number.
HORIZON=(); [ -n "${MAX_STEPS:-}" ] && HORIZON=(--max-steps "$MAX_STEPS")
slug() { printf %s "$1" | tr -c 'A-Za-z0-9-' _; }  # fresh:10@2 -> fresh_10_2: a folder per setting, never a stale one
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1  # everything is local: a hub lookup would fail here anyway

# DEMO_STRESS=action-noise DEMO_SEVERITY=2: DART-style demonstrations. The stressor pushes the robot off the expert's
# path, and each frame is labelled with the expert's own action (--label intended), so the data holds the states a
# cloned policy drifts into together with the expert's way back. DEMO_CHUNK=1 makes the expert re-plan at every
# step, so every label is its correction from the state the frame shows; by default it re-plans every 8 steps (its
# chunk), and the labels within a chunk are its plan from the last query, which a DART build at 8 (task 0,
# docs/learned-policy.md) could not learn from.
DEMO_ARGS=()
[ -n "${DEMO_STRESS:-}" ] && DEMO_ARGS=(--stress "$DEMO_STRESS" --severity "${DEMO_SEVERITY:-2}" --label intended)
[ -n "${DEMO_CHUNK:-}" ] && DEMO_ARGS+=(--backbone-opt "chunk_size=$DEMO_CHUNK")
if [ ! -f "$OUT/demos/meta/info.json" ]; then
  "$H/rcrm-harness" demos --suite "$SUITE" --tasks "$TASK" --init "fresh:$DEMOS" --resize "$SIZE" --out "$OUT/demos" \
    "${DEMO_ARGS[@]}" $( [ -d "$OUT/demos.run" ] && echo --resume )
fi
# Training resumes from its last checkpoint (saved every 1000 steps) when it was stopped, or when STEPS is raised
# past the checkpoint's step: a session that ends mid-training loses at most 1000 steps, and nothing downstream
# runs on a checkpoint short of STEPS.
LAST_STEP=$(sed -n 's/.*"step": *\([0-9]*\).*/\1/p' "$OUT/train/checkpoints/last/training_state/training_step.json" 2>/dev/null || true)
if [ "${LAST_STEP:-0}" -lt "$STEPS" ]; then
  if [ -n "$LAST_STEP" ]; then  # lerobot-train's own resume: weights, optimizer, scheduler and data-loader step
    TRAIN=(--config_path="$OUT/train/checkpoints/last/pretrained_model/train_config.json" --resume=true)
  else
    # Stopped before its first checkpoint: nothing to resume, and lerobot-train refuses an existing --output_dir.
    [ -d "$OUT/train" ] && { echo "recipe: $OUT/train holds no checkpoint; training starts again" >&2; rm -rf "$OUT/train"; }
    TRAIN=(--dataset.repo_id="rcrm-harness/${SUITE}-t${TASK}" --dataset.root="$OUT/demos"
      --policy.type=act --policy.device=cpu --policy.push_to_hub=false --policy.pretrained_backbone_weights=null
      --policy.chunk_size="$CHUNK" --policy.n_action_steps="$EXECUTE" --policy.dim_model=256
      --policy.dim_feedforward=1024 --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4
      --batch_size=16 --save_freq=1000 --log_freq=100 --num_workers=1 --wandb.enable=false --eval_freq=0
      --output_dir="$OUT/train")
  fi
  # The weights depend on the thread count (float summation order), so the log names it beside the command.
  echo "recipe: lerobot-train with OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS, to step $STEPS" | tee -a "$OUT/train.log" >&2
  OMP_NUM_THREADS="$THREADS" MKL_NUM_THREADS="$THREADS" /usr/bin/time -v "$H/lerobot-train" "${TRAIN[@]}" \
    --steps="$STEPS" 2> >(tee -a "$OUT/train.log" >&2)
fi
policy() { POLICY=(--backbone lerobot --backbone-opt "path=$1/pretrained_model" --backbone-opt "resize=$SIZE"); }
if [ "$SELECT_INITS" = none ]; then  # last -> NNNNNN, named as the selection names it (one path per checkpoint)
  CHOSEN="$OUT/train/checkpoints/$(basename "$(cd "$OUT/train/checkpoints/last" && pwd -P)")"
else
  SELECT="$OUT/select/$(slug "$SELECT_INITS")${MAX_STEPS:+-h$MAX_STEPS}"; SELECTION=()
  for ckpt in "$OUT"/train/checkpoints/[0-9]*; do  # oldest first: the glob sorts the zero-padded steps
    [ $((10#$(basename "$ckpt"))) -le "$STEPS" ] || continue  # STEPS lowered: none past it
    run="$SELECT/$(basename "$ckpt")"; SELECTION+=("$run"); policy "$ckpt"
    [ -f "$run/summary.json" ] || "$H/rcrm-harness" run --suite "$SUITE" --tasks "$TASK" "${POLICY[@]}" \
      --guard off --stress none --init "$SELECT_INITS" --workers "$WORKERS" --no-progress --out "$run" \
      "${HORIZON[@]}" $( [ -d "$run" ] && echo --resume )
  done
  "$H/python" scripts/select_checkpoint.py "${SELECTION[@]}" --json "$SELECT/selected.json"
  CHOSEN=$("$H/python" -c 'import json, sys; print(json.load(open(sys.argv[1]))["chosen"]["checkpoint"])' \
    "$SELECT/selected.json"); CHOSEN=$(dirname "$CHOSEN")
fi
STEP=$(basename "$CHOSEN"); EVAL="$OUT/eval/$STEP-cal_$(slug "$CALIBRATION_INITS")${MAX_STEPS:+-h$MAX_STEPS}"
policy "$CHOSEN"
echo "recipe: evaluating checkpoint $STEP ($CHOSEN) under $EVAL" >&2
# Every run under $EVAL uses this calibration: a changed CALIBRATION_INITS or horizon gets a folder of its own.
[ -f "$EVAL/calibration.json" ] || { mkdir -p "$EVAL"; "$H/rcrm-harness" calibrate --suite "$SUITE" --tasks "$TASK" \
  "${POLICY[@]}" --init "$CALIBRATION_INITS" --workers "$WORKERS" --no-progress --out "$EVAL/calibration.json" \
  "${HORIZON[@]}" $( [ -d "$EVAL/calibration.run" ] && echo --resume ); }
paired() {  # paired() OUT ARGS...: one paired run, resumed when it exists, skipped when its summary exists
  local out=$1; shift
  [ -f "$out/summary.json" ] && return 0
  "$H/rcrm-harness" --suite "$SUITE" --tasks "$TASK" "${POLICY[@]}" --guard on --calibration "$EVAL/calibration.json" \
    --workers "$WORKERS" --no-progress --out "$out" "${HORIZON[@]}" $( [ -d "$out" ] && echo --resume ) "$@"
}
# CLEAN=0: a second lane of stress runs beside one that runs the clean stage; start it once $EVAL/calibration.json
# exists, so that the two lanes never resume the same selection or calibration run at once.
if [ "${CLEAN:-1}" = 1 ]; then
  paired "$EVAL/clean" --init "$EVAL_INITS" --stress none
  "$H/rcrm-harness" check "$EVAL/clean" --non-regression || true
fi
# Every built-in family (`rcrm-harness list`), each in its own run (`--stress a,b` would stack a and b into one
# condition). The lang-* families do not reach a policy that reads no instruction (ACT): such a run only repeats the
# clean episodes, so leave them out of FAMILIES for it.
FAMILIES="${FAMILIES:-action action-noise action-burst gripper-flip action-bias action-drop action-delay action-scale \
obs-noise obs-blur obs-brightness obs-fog proprio-noise visual-patch lang-suffix lang-paraphrase lang-blank \
sim-camera sim-light sim-joints sim-objects}"
for f in $FAMILIES; do paired "$EVAL/s3/$f" --init "$STRESS_INITS" --stress "$f" --severity 3; done
# Severity sweeps (severity 3 is in s3/): SWEEP_SEVERITIES, e.g. 1-5, or 1,5 beside s3/. The default (1,2,4,5) goes
# to sweep/, any other setting to sweep-SEVERITIES/ (1,5 -> sweep-1_5/): paired() skips a run whose summary exists,
# so a folder shared by two settings would silently keep the first one's severities.
SWEEP_DIR="$EVAL/sweep${SWEEP_SEVERITIES:+-$(slug "$SWEEP_SEVERITIES")}"
for f in ${SWEEP_FAMILIES:-obs-noise visual-patch sim-camera action}; do
  paired "$SWEEP_DIR/$f" --init "$SWEEP_INITS" --stress "$f" --severity "${SWEEP_SEVERITIES:-1,2,4,5}"
done
shopt -s nullglob  # FAMILIES=" " runs no stress stage: its globs then match nothing instead of themselves
"$H/python" scripts/stress_table.py "$EVAL/clean" "$EVAL"/s3/* "$EVAL"/sweep*/*
