# Session 18, 2026-12-23, cpu-2core, code 33b0b26 (gen + stage 1) / 33b0b26 (more, evals).
# Wall times per step in chain_walls.log (gen 419 s, stage 1 943 s, eval 242 s, +1,000 steps 433 s, eval 224 s).
nice -n 5 python -m experiments.gen_data --config cpu --assets mjcf_assets --out runs/data_cpu --no-progress
nice -n 2 python -m experiments.train --config cpu_copy_d --data runs/data_cpu --out runs/train_cpu_copy_d_s2 --set seed=2 --no-progress
python -m experiments.eval --trialset large --trialset-dir .trialset_large --split seen,unseen --policy vla:runs/train_cpu_copy_d_s2 --level d --preset strict_clear --backend native --batch 64 --out runs/eval_large_copy_d_s2 --no-media --no-progress
nice -n 2 python -m experiments.train --config cpu_copy_d_more --data runs/data_cpu --out runs/train_cpu_copy_d_more_s2 --set init_from=runs/train_cpu_copy_d_s2 seed=2 --no-progress
python -m experiments.eval --trialset large --trialset-dir .trialset_large --split seen,unseen --policy vla:runs/train_cpu_copy_d_more_s2 --level d --preset strict_clear --backend native --batch 64 --out runs/eval_large_copy_d_more_s2 --no-media --no-progress
