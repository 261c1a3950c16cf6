#!/usr/bin/env bash
# Rebuilds the eval-tasks folder of session 12's long-horizon run from its raw records (no
# trial rerun) and rescores it at --margin 0 and 1.0 (crayon-jax eval-tasks --report-only).
set -euo pipefail
R=benchmarks/raw; T=${1:-/tmp/tm}
rm -rf "$T"; mkdir -p "$T/task_records/pull_regrasp_push/search-16" "$T/task_gt/pull_regrasp_push/search-16"
cp -r $R/eval_tasks_regrasp_search_large_cpu_2026-12-18/records/* "$T/task_records/pull_regrasp_push/search-16/"
cp -r $R/eval_tasks_random_large_cpu_2026-12-18/records_regrasp/random "$T/task_records/pull_regrasp_push/search-16/"
cp -r $R/eval_tasks_feasible_large_cpu_2026-12-18/s16/task_gt/pull_regrasp_push/search-16/d "$T/task_gt/pull_regrasp_push/search-16/"
for m in 0 1.0; do
  crayon-jax eval-tasks --trialset-dir .trialset_large --assets mjcf_assets \
    --policy oracle,geometric,vla:runs/train_cpu_copy_d,random --out "$T" --report-only --margin $m
done
