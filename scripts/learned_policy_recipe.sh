#!/usr/bin/env bash
# A learned visuomotor policy trained here, from the harness's own demonstrations, then measured with the harness:
#   demos (scripted expert, fresh placements) -> lerobot-train (ACT from scratch) -> calibrate (fresh placements)
#   -> paired evaluation on the official init states (which the policy never saw in training).
#
#   SUITE=spatial TASK=0 SIZE=64 STEPS=10000 scripts/learned_policy_recipe.sh
#
# CPU cost on this 2-core machine (idle), from measured step times: one ACT training step (17M parameters, batch 16,
# two cameras) is 0.36 s at 64x64 and 0.77 s at 128x128, so STEPS=10000 is about 1 h at 64 and 2.1 h at 128.
# Collection renders both cameras at every step (what a dataset needs), a few seconds per episode more than an
# evaluation episode. No pretrained weights are used (none can be downloaded here): the ResNet-18 is trained from
# scratch. Checkpoints stay out of git: this script reproduces them.
set -euo pipefail
cd "$(dirname "$0")/.."
H=.venv/bin
SUITE="${SUITE:-spatial}"; TASK="${TASK:-0}"; SIZE="${SIZE:-64}"; DEMOS="${DEMOS:-50}"; STEPS="${STEPS:-10000}"
CHUNK="${CHUNK:-20}"; EXECUTE="${EXECUTE:-10}"; EVAL_INITS="${EVAL_INITS:-0-49}"
OUT="${OUT:-results/learned/${SUITE}-t${TASK}-${SIZE}px}"
MODEL="$OUT/train/checkpoints/last/pretrained_model"
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1  # everything is local: a hub lookup would fail here anyway

if [ ! -f "$OUT/demos/meta/info.json" ]; then
  "$H/rcrm-harness" demos --suite "$SUITE" --tasks "$TASK" --init "fresh:$DEMOS" --resize "$SIZE" --out "$OUT/demos" \
    $( [ -d "$OUT/demos.run" ] && echo --resume )
fi
if [ ! -f "$MODEL/model.safetensors" ]; then
  /usr/bin/time -v "$H/lerobot-train" --dataset.repo_id="rcrm-harness/${SUITE}-t${TASK}" --dataset.root="$OUT/demos" \
    --policy.type=act --policy.device=cpu --policy.push_to_hub=false --policy.pretrained_backbone_weights=null \
    --policy.chunk_size="$CHUNK" --policy.n_action_steps="$EXECUTE" --steps="$STEPS" --batch_size=16 \
    --save_freq="$STEPS" --log_freq=100 --num_workers=1 --wandb.enable=false --eval_freq=0 \
    --output_dir="$OUT/train" 2> >(tee "$OUT/train.log" >&2)
fi
POLICY=(--backbone lerobot --backbone-opt "path=$MODEL" --backbone-opt "resize=$SIZE")
[ -f "$OUT/calibration.json" ] || "$H/rcrm-harness" calibrate --suite "$SUITE" --tasks "$TASK" "${POLICY[@]}" \
  --out "$OUT/calibration.json"
"$H/rcrm-harness" --suite "$SUITE" --tasks "$TASK" --init "$EVAL_INITS" "${POLICY[@]}" --stress none --guard on \
  --calibration "$OUT/calibration.json" --out "$OUT/eval-clean" $( [ -d "$OUT/eval-clean" ] && echo --resume )
"$H/rcrm-harness" check "$OUT/eval-clean" --non-regression || true
