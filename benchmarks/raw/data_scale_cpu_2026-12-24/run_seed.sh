#!/usr/bin/env bash
# Data scale for the Table 1 recipe (issue 17: "say what limits it: data, model size, steps"):
# cpu_copy_d then cpu_copy_d_more (3,000 steps of stage 1, level d), the same commands as the
# three seeds on runs/data_cpu (RESULTS "A third seed of the cpu recipe"), but on
# runs/data_cpu_x2: the cpu data config with rounds=4 and target 6,000 (about twice the
# samples, made by gen_data.sh beside this file). Same steps and batch, so the model sees each
# sample about half as often. Then closed loop on the large trial set at level d, native.
# Summaries, metrics, the eval log and the table are copied into s$SEED/ here. Run from the
# repository root:
#   bash benchmarks/raw/data_scale_cpu_2026-12-24/run_seed.sh SEED
set -euo pipefail
SEED=${1:?seed}
PY=.venv/bin/python
HERE=$(dirname "$0")/s$SEED
mkdir -p "$HERE"
s=$(date +%s)
$PY -m experiments.train --config cpu_copy_d --data runs/data_cpu_x2 \
    --out runs/train_cpu_copy_d_x2_s$SEED --set seed=$SEED --no-progress
t1=$(date +%s); echo "cpu_copy_d x2 s$SEED: $((t1 - s)) s"
$PY -m experiments.train --config cpu_copy_d_more --data runs/data_cpu_x2 \
    --out runs/train_cpu_copy_d_more_x2_s$SEED --set init_from=runs/train_cpu_copy_d_x2_s$SEED \
    --set seed=$SEED --no-progress
t2=$(date +%s); echo "cpu_copy_d_more x2 s$SEED: $((t2 - t1)) s"
$PY -m experiments.eval --trialset large --trialset-dir .trialset_large --split seen,unseen \
    --policy vla:runs/train_cpu_copy_d_more_x2_s$SEED --level d --preset strict_clear \
    --backend native --batch 64 --out runs/eval_large_data_x2 --no-media --no-progress \
    | tee "$HERE/eval.log"
t3=$(date +%s); echo "eval: $((t3 - t2)) s"
for r in cpu_copy_d_x2 cpu_copy_d_more_x2; do
  cp runs/train_${r}_s$SEED/summary.json "$HERE/summary_$r.json"
  cp runs/train_${r}_s$SEED/metrics.jsonl "$HERE/metrics_$r.jsonl"
done
