cd /work/main
IDS=7236,100432,45146,9748,10040,20453
for v in old new; do
  if [ $v = old ]; then PP=/work/wt_old; else PP=/work/main; fi
  rm -rf /tmp/ab_$v
  ( cd $PP && MUJOCO_GL=egl PYTHONPATH=$PP /work/main/.venv/bin/python -m experiments.eval --trialset large --trialset-dir /work/main/.trialset_large --assets /work/main/mjcf_assets --split seen,unseen --only-ids $IDS --policy geometric --level a,b,c,d --preset strict_clear --backend native --batch 512 --no-media --no-progress --out /tmp/ab_$v ) > /tmp/ab_$v.log 2>&1
  echo "$v rc=$?" >> /tmp/ab_e2e.done
done
