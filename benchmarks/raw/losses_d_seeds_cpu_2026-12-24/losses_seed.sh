# The level-(d) losses study at one seed: bash losses_seed.sh SEED (session 20 ran SEED=0, then 1)
# L_T and L_T + L_O are cpu_copy_d with L_P / L_O switched off; the study rolls the three out.
set -u
S=${1:?seed}
cd "$(git rev-parse --show-toplevel)"  # a checkout with runs/data_cpu (python -m experiments.gen_data --config cpu)
PY=.venv/bin/python
OFF='["lora_rank",0],["adapter_len",0],["w_text",1.0],["w_proj",0.0]'
t0=$SECONDS
train() {  # train OUT [model_overrides]
  $PY -m experiments.train --config cpu_copy_d --data runs/data_cpu --out "runs/train_$1_s$S" \
    --set seed="$S" ${2:+--set "model_overrides=[$2]"} --no-progress > "runs/train_$1_s$S.log" 2>&1
}
train lt_d "$OFF"',["w_ortho",0.0],["copy_head",true]'; echo "lt done $((SECONDS-t0))"
train lt_lo_d "$OFF"',["w_ortho",0.1],["copy_head",true]'; echo "lt_lo done $((SECONDS-t0))"
train cpu_copy_d; echo "copy_d done $((SECONDS-t0))"
$PY -m experiments.studies losses --lt "runs/train_lt_d_s$S" --lt-lo "runs/train_lt_lo_d_s$S" \
  --lt-lo-lp "runs/train_cpu_copy_d_s$S" --trialset large --trialset-dir .trialset_large \
  --out "runs/eval_large_losses_s$S" --backend native --unseen-first --no-progress \
  > "runs/study_losses_d_s$S.log" 2>&1
echo "study done $((SECONDS-t0))"
