#!/usr/bin/env bash
# A newcomer's first run: set up .venv, collect a small cube-single play dataset with OGBench's oracle,
# train NEaR briefly with lerobot-train and evaluate it with lerobot-eval on the five OGBench tasks.
# Everything lands in outputs/quickstart/ (override with OUT=...). About 10 minutes on 2 CPU cores.
set -euo pipefail
cd "$(dirname "$0")/.."
bash .ci/setup
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 WANDB_MODE=disabled
OUT=${OUT:-outputs/quickstart}
STEPS=${STEPS:-300}
EPISODES=${EPISODES:-20}
BIN=.venv/bin

$BIN/lerobot-near-collect --dataset_type=play --num_episodes="$EPISODES" --num_val_episodes=2 \
  --save_path="$OUT/data/cube-single-play-v0.npz" --overwrite=true \
  --convert=true --repo_id=local/quickstart-play --root="$OUT/data/lerobot/cube-single-play"

rm -rf "$OUT/train" "$OUT/eval"
$BIN/lerobot-train --config_path=configs/near_cube_single_play.json \
  --dataset.repo_id=local/quickstart-play --dataset.root="$OUT/data/lerobot/cube-single-play" \
  --policy.device=cpu --steps="$STEPS" --batch_size=64 --save_freq="$STEPS" --log_freq=50 \
  --output_dir="$OUT/train"

$BIN/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
  --env.type=ogbench --env.task=cube-single-v0 --env.render_goal=false \
  --eval.n_episodes=2 --eval.batch_size=1 --output_dir="$OUT/eval"

$BIN/python - "$OUT/eval/eval_info.json" <<'PY'
import json, sys
info = json.load(open(sys.argv[1]))
for t in info["per_task"]:
    s = t["metrics"]["successes"]
    print(f"task {t['task_group']}/{t['task_id']}: {100 * sum(s) / len(s):.0f}% of {len(s)} episodes")
print(f"overall: {info['overall']['pc_success']:.1f}% success over {info['overall']['n_episodes']} episodes")
print(f"results: {sys.argv[1]}")
PY
