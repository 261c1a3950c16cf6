set -u
cd "$(git rev-parse --show-toplevel)"  # a checkout with runs/data_cpu (python -m experiments.gen_data --config cpu)
PY=.venv/bin/python
t0=$SECONDS
$PY -m experiments.train --config cpu_copy_d --data runs/data_cpu --out runs/train_lt_d_s1 --set seed=1 \
  --set 'model_overrides=[["lora_rank",0],["adapter_len",0],["w_text",1.0],["w_proj",0.0],["w_ortho",0.0],["copy_head",true]]' --no-progress > runs/train_lt_d_s1.log 2>&1
echo "lt done $((SECONDS-t0))"
$PY -m experiments.train --config cpu_copy_d --data runs/data_cpu --out runs/train_lt_lo_d_s1 --set seed=1 \
  --set 'model_overrides=[["lora_rank",0],["adapter_len",0],["w_text",1.0],["w_proj",0.0],["w_ortho",0.1],["copy_head",true]]' --no-progress > runs/train_lt_lo_d_s1.log 2>&1
echo "lt_lo done $((SECONDS-t0))"
$PY -m experiments.train --config cpu_copy_d --data runs/data_cpu --out runs/train_cpu_copy_d_s1 --set seed=1 --no-progress > runs/train_cpu_copy_d_s1.log 2>&1
echo "copy_d done $((SECONDS-t0))"
$PY -m experiments.studies losses --lt runs/train_lt_d_s1 --lt-lo runs/train_lt_lo_d_s1 --lt-lo-lp runs/train_cpu_copy_d_s1 \
  --trialset large --trialset-dir .trialset_large --out runs/eval_large_losses_s1 --backend native --unseen-first --no-progress > runs/study_losses_d_s1.log 2>&1
echo "study done $((SECONDS-t0))"
