#!/usr/bin/env bash
# The dataset of run_seed.sh: the cpu data config with twice the rounds and target (run from
# the repository root; resumable; 2026-12-24 on cpu-2core, code 6837cf3, log gen_data.log).
set -euo pipefail
.venv/bin/python -m experiments.gen_data --config cpu --assets mjcf_assets --out runs/data_cpu_x2 \
    --target 6000 --set rounds=4 --no-progress --log-jobs
