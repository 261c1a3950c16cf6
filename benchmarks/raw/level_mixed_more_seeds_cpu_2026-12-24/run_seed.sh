#!/usr/bin/env bash
# One seed of the one-model-for-every-level recipe (RESULTS "One model for every level, from
# the copy-head base"): cpu_copy_d (runs/train_cpu_copy_d_s$SEED, trained in session 20) ->
# cpu_copy_d_more -> cpu_copy_mixed_more, then the level study on the large trial set (native),
# into the seed-2 study's folder so the geometric rows are reused; the table, the log and the
# training summaries are copied into s$SEED/ here. Run from the repository root:
#   bash benchmarks/raw/level_mixed_more_seeds_cpu_2026-12-24/run_seed.sh SEED
set -euo pipefail
SEED=${1:?seed}
PY=.venv/bin/python
HERE=$(dirname "$0")/s$SEED
mkdir -p "$HERE"
s=$(date +%s)
$PY -m experiments.train --config cpu_copy_d_more --data runs/data_cpu \
    --out runs/train_cpu_copy_d_more_s$SEED --set init_from=runs/train_cpu_copy_d_s$SEED \
    --set seed=$SEED --no-progress
t1=$(date +%s); echo "cpu_copy_d_more s$SEED: $((t1 - s)) s"
$PY -m experiments.train --config cpu_copy_mixed_more --data runs/data_cpu \
    --out runs/train_cpu_copy_mixed_more_s$SEED --set init_from=runs/train_cpu_copy_d_more_s$SEED \
    --set seed=$SEED --no-progress
t2=$(date +%s); echo "cpu_copy_mixed_more s$SEED: $((t2 - t1)) s"
$PY -m experiments.studies level --policy vla:runs/train_cpu_copy_mixed_more_s$SEED --trialset large \
    --trialset-dir .trialset_large --out runs/eval_large_copy_d_more_s2 --backend native \
    --extract-workers 2 --unseen-first --no-progress
t3=$(date +%s); echo "level study: $((t3 - t2)) s"
cp runs/eval_large_copy_d_more_s2/study_level.{md,json,png} "$HERE/"
cp runs/train_cpu_copy_d_more_s$SEED/summary.json "$HERE/summary_cpu_copy_d_more.json"
cp runs/train_cpu_copy_mixed_more_s$SEED/summary.json "$HERE/summary_cpu_copy_mixed_more.json"
cp runs/train_cpu_copy_mixed_more_s$SEED/metrics.jsonl "$HERE/metrics_cpu_copy_mixed_more.jsonl"
