#!/usr/bin/env bash
# The "w/o v." row for the copy-head recipe: cpu_copy_d (2,000 steps, seed SEED) trained on
# clean images (visual_prompt=false: the question's text keeps every number of the prompt), then
# the level study of that seed again with --no-prompt (its VLA and geometric rows are reused
# from the folder; only the no-prompt row is swept). Run from the repository root:
#   bash benchmarks/raw/level_mixed_more_seeds_cpu_2026-12-24/no_prompt_seed.sh SEED
set -euo pipefail
SEED=${1:?seed}
PY=.venv/bin/python
HERE=$(dirname "$0")/s${SEED}_no_prompt
mkdir -p "$HERE"
s=$(date +%s)
$PY -m experiments.train --config cpu_copy_d --data runs/data_cpu --out runs/train_copy_d_no_prompt_s$SEED \
    --set visual_prompt=false --set seed=$SEED --no-progress
t1=$(date +%s); echo "cpu_copy_d visual_prompt=false s$SEED: $((t1 - s)) s"
$PY -m experiments.studies level --policy vla:runs/train_cpu_copy_mixed_more_s$SEED \
    --no-prompt runs/train_copy_d_no_prompt_s$SEED --trialset large --trialset-dir .trialset_large \
    --out runs/eval_large_copy_d_more_s2 --backend native --extract-workers 2 --unseen-first --no-progress
t2=$(date +%s); echo "level study with the no-prompt row: $((t2 - t1)) s"
cp runs/eval_large_copy_d_more_s2/study_level.{md,json,png} "$HERE/"
cp runs/train_copy_d_no_prompt_s$SEED/summary.json "$HERE/summary_no_prompt.json"
cp runs/train_copy_d_no_prompt_s$SEED/metrics.jsonl "$HERE/metrics_no_prompt.jsonl"
