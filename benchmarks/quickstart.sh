#!/usr/bin/env bash
# A newcomer's first run: set up .venv; evaluate the shipped NEaR play checkpoint on OGBench's five
# cube-single tasks (per-task success, and one video with the goal beside the live view); then the whole
# chain on a small scale: collect play data with OGBench's oracle, train NEaR briefly with lerobot-train,
# evaluate it with lerobot-eval. Everything lands in outputs/quickstart/ (override with OUT=...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash .ci/setup
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 WANDB_MODE=disabled
OUT=${OUT:-outputs/quickstart}
EVAL_EPISODES=${EVAL_EPISODES:-4}  # per task, shipped checkpoint
STEPS=${STEPS:-200}
EPISODES=${EPISODES:-10}
BIN=.venv/bin
AMP=$($BIN/python -m lerobot_near.hardware --use_amp)  # bf16 only where the CPU has it natively
rm -rf "$OUT/pretrained_eval" "$OUT/pretrained_video" "$OUT/train" "$OUT/eval"

summary() {
  $BIN/python - "$1" "$2" <<'PY'
import json, sys
info = json.load(open(sys.argv[1]))
print(f"== {sys.argv[2]}")
for t in info["per_task"]:
    s = t["metrics"]["successes"]
    print(f"task {t['task_group']}/{t['task_id']}: {100 * sum(s) / len(s):.0f}% of {len(s)} episodes")
print(f"overall: {info['overall']['pc_success']:.1f}% success over {info['overall']['n_episodes']} episodes")
PY
}

echo "== 1/2: the shipped checkpoint pretrained/near-cube-single-play"
$BIN/lerobot-eval --policy.path=pretrained/near-cube-single-play --policy.device=cpu --policy.use_amp="$AMP" \
  --env.type=ogbench --env.task=cube-single-v0 --env.video=false \
  --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --output_dir="$OUT/pretrained_eval"
$BIN/lerobot-eval --policy.path=pretrained/near-cube-single-play --policy.device=cpu --policy.use_amp="$AMP" \
  --env.type=ogbench --env.task=cube-single-v0 --env.task_ids='[1]' --env.render_goal=true \
  --eval.n_episodes=1 --eval.batch_size=1 --output_dir="$OUT/pretrained_video"

echo "== 2/2: collect -> train -> evaluate, small"
$BIN/lerobot-near-collect --dataset_type=play --num_episodes="$EPISODES" --num_val_episodes=0 \
  --save_path="$OUT/data/cube-single-play-v0.npz" --overwrite=true \
  --convert=true --repo_id=local/quickstart-play --root="$OUT/data/lerobot/cube-single-play"
$BIN/lerobot-train --config_path=configs/near_cube_single_play.json \
  --dataset.repo_id=local/quickstart-play --dataset.root="$OUT/data/lerobot/cube-single-play" \
  --policy.device=cpu --policy.use_amp="$AMP" --steps="$STEPS" --batch_size=64 --save_freq="$STEPS" --log_freq=50 \
  --output_dir="$OUT/train"
$BIN/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
  --env.type=ogbench --env.task=cube-single-v0 --env.video=false \
  --eval.n_episodes=1 --eval.batch_size=1 --output_dir="$OUT/eval"

summary "$OUT/pretrained_eval/eval_info.json" "shipped NEaR play checkpoint ($EVAL_EPISODES episodes per task)"
echo "video (goal on the right): $(find "$OUT/pretrained_video" -name '*.mp4' | head -1)"
summary "$OUT/eval/eval_info.json" "NEaR trained here for $STEPS steps on $EPISODES episodes (too brief to succeed: it shows the chain)"
