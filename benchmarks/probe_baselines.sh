#!/usr/bin/env bash
# The baselines' step against LeRobot's loader: 100 lerobot-train steps of GCBC and GCIQL at batch 256, for each
# --policy.batch_multiplier in $KS (default "1 4") and --policy.use_amp in $AMPS (default "false"), 1 torch thread;
# prints LeRobot's updt_s / data_s log (data_s: loader + preprocessor).
# Usage (lerobot-train on PATH, e.g. .venv/bin): [KS="4"] [AMPS="true false"] bash benchmarks/probe_baselines.sh <repo_id> <root> [out dir]
set -eu
repo_id=$1; root=$2; out=${3:-/tmp/probe_baselines}
cd "$(dirname "$0")/.."
mkdir -p "$out"
for m in gcbc gciql; do for k in ${KS:-1 4}; do for amp in ${AMPS:-false}; do
  name=${m}_k${k}_amp$amp
  OMP_NUM_THREADS=1 lerobot-train --config_path=configs/${m}_cube_single_play.json \
    --dataset.repo_id="$repo_id" --dataset.root="$root" --policy.device=cpu --steps=100 --batch_size=256 \
    --log_freq=20 --save_checkpoint=false --output_dir="$out/$name" --policy.batch_multiplier=$k \
    --policy.use_amp=$amp > "$out/$name.log" 2>&1
  echo "$m batch_multiplier=$k use_amp=$amp"; grep -a -o "updt_s:[0-9.]* data_s:[0-9.]*" "$out/$name.log"
done; done; done
