#!/usr/bin/env bash
# A newcomer's first run: set up .venv; evaluate the shipped NEaR play checkpoint on OGBench's five
# cube-single tasks (per-task success, and one video with the goal beside the live view); then the whole
# chain on a small scale: collect play data with OGBench's oracle, train NEaR briefly with lerobot-train,
# evaluate it with lerobot-eval. Everything lands in outputs/quickstart/ (override with OUT=...).
#
# One line per stage; each command's full output goes to $OUT/logs/<stage>.log (shown live as well when stdout
# is a terminal, LeRobot's progress bars included), and a failing stage prints its log's path and tail.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 WANDB_MODE=disabled
OUT=${OUT:-outputs/quickstart}
EVAL_EPISODES=${EVAL_EPISODES:-4}  # per task, shipped checkpoint
STEPS=${STEPS:-200}
EPISODES=${EPISODES:-10}
BIN=.venv/bin
LOGS="$OUT/logs"
mkdir -p "$LOGS"
rm -rf "$OUT/pretrained_eval" "$OUT/pretrained_video" "$OUT/train" "$OUT/eval" "$LOGS"/*.log
STAGES=6
stage_no=0

stage() {  # stage <name> <description> <command...>: one line, the command's output in its log
  local name=$1 what=$2 log="$LOGS/$1.log" start=$SECONDS rc=0
  shift 2
  stage_no=$((stage_no + 1))
  printf '[%d/%d] %s ... ' "$stage_no" "$STAGES" "$what"
  if [ -t 1 ]; then
    echo; "$@" 2>&1 | tee "$log" || rc=${PIPESTATUS[0]}
  else
    "$@" >"$log" 2>&1 || rc=$?
  fi
  if [ "$rc" -ne 0 ]; then
    echo "failed (exit $rc) after $((SECONDS - start)) s; full log: $log"
    tail -n 15 "$log" | sed 's/^/    /'
    exit "$rc"
  fi
  echo "done in $((SECONDS - start)) s (log: $log)"
}

summary() {
  $BIN/python - "$1" "$2" <<'PY'
import json, sys
info = json.load(open(sys.argv[1]))
print(f"== {sys.argv[2]}")
for t in info["per_task"]:
    s = t["metrics"]["successes"]
    print(f"  task {t['task_group']}/{t['task_id']}: {100 * sum(s) / len(s):.0f}% of {len(s)} episodes")
print(f"  overall: {info['overall']['pc_success']:.1f}% success over {info['overall']['n_episodes']} episodes")
PY
}

stage setup "set up .venv (Python >= 3.12, LeRobot, OGBench, this plugin)" bash .ci/setup
AMP=$($BIN/python -m lerobot_near.hardware --use_amp)  # bf16 only where the CPU has it natively
stage pretrained_eval "evaluate the shipped checkpoint pretrained/near-cube-single-play ($EVAL_EPISODES episodes per task)" \
  $BIN/lerobot-eval --policy.path=pretrained/near-cube-single-play --policy.device=cpu --policy.use_amp="$AMP" \
  --env.type=ogbench --env.task=cube-single-v0 --env.video=false \
  --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --output_dir="$OUT/pretrained_eval"
stage pretrained_video "record one episode of task 1 with the goal beside the live view" \
  $BIN/lerobot-eval --policy.path=pretrained/near-cube-single-play --policy.device=cpu --policy.use_amp="$AMP" \
  --env.type=ogbench --env.task=cube-single-v0 --env.task_ids='[1]' --env.render_goal=true \
  --eval.n_episodes=1 --eval.batch_size=1 --output_dir="$OUT/pretrained_video"
stage collect "collect $EPISODES play episodes with OGBench's scripted oracle" \
  $BIN/lerobot-near-collect --dataset_type=play --num_episodes="$EPISODES" --num_val_episodes=0 \
  --save_path="$OUT/data/cube-single-play-v0.npz" --overwrite=true \
  --convert=true --repo_id=local/quickstart-play --root="$OUT/data/lerobot/cube-single-play"
stage train "train NEaR for $STEPS steps with lerobot-train" \
  $BIN/lerobot-train --config_path=configs/near_cube_single_play.json \
  --dataset.repo_id=local/quickstart-play --dataset.root="$OUT/data/lerobot/cube-single-play" \
  --policy.device=cpu --policy.use_amp="$AMP" --steps="$STEPS" --batch_size=64 --save_freq="$STEPS" --log_freq=50 \
  --output_dir="$OUT/train"
stage eval "evaluate it with lerobot-eval (1 episode per task)" \
  $BIN/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --policy.device=cpu \
  --env.type=ogbench --env.task=cube-single-v0 --env.video=false \
  --eval.n_episodes=1 --eval.batch_size=1 --output_dir="$OUT/eval"

echo
summary "$OUT/eval/eval_info.json" "NEaR trained here for $STEPS steps on $EPISODES episodes (too brief to succeed: it shows the chain)"
echo "video of the shipped checkpoint (goal on the right): $(find "$OUT/pretrained_video" -name '*.mp4' | head -1)"
summary "$OUT/pretrained_eval/eval_info.json" "the shipped NEaR play checkpoint, $EVAL_EPISODES episodes per task"
