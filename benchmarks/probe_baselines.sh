#!/usr/bin/env bash
# The baselines' step against LeRobot's loader: 100 lerobot-train steps of GCBC and GCIQL at batch 256, with
# --policy.batch_multiplier 1 and 4, 1 torch thread; prints LeRobot's updt_s / data_s log (data_s: loader +
# preprocessor). Usage: bash benchmarks/probe_baselines.sh <dataset repo_id> <dataset root> [out dir]
set -eu
repo_id=$1; root=$2; out=${3:-/tmp/probe_baselines}
cd "$(dirname "$0")/.."
mkdir -p "$out"
for m in gcbc gciql; do for k in 1 4; do
  OMP_NUM_THREADS=1 lerobot-train --config_path=configs/${m}_cube_single_play.json \
    --dataset.repo_id="$repo_id" --dataset.root="$root" --policy.device=cpu --steps=100 --batch_size=256 \
    --log_freq=20 --save_checkpoint=false --output_dir="$out/${m}_k$k" --policy.batch_multiplier=$k \
    > "$out/${m}_k$k.log" 2>&1
  echo "$m batch_multiplier=$k"; grep -a -o "updt_s:[0-9.]* data_s:[0-9.]*" "$out/${m}_k$k.log"
done; done
