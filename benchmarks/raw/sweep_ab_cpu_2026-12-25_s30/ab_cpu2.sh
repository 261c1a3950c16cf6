POL="oracle,oracle~1,oracle~2,oracle~3,oracle~5,geometric,random"
for round in 1; do
for tree in /tmp/wt_base /work/main; do
  tag=$(basename $tree)
  rm -rf /tmp/ab2_$tag
  (cd $tree && MUJOCO_GL=egl /usr/bin/time -f "$tag wall %e user %U sys %S" /work/main/.venv/bin/python -m experiments.eval --trialset xl --trialset-dir /work/main/.trialset_xl --assets /work/main/mjcf_assets --split seen,unseen --only-ids 100432,7236,102155 --policy "$POL" --level a,b,c,d --preset strict_clear --backend native --batch 512 --extract-workers 2 --no-media --no-progress --out /tmp/ab2_$tag) > /tmp/ab2_$tag.log 2>&1
  tail -1 /tmp/ab2_$tag.log
  /work/main/.venv/bin/python -m experiments.eval_report /tmp/ab2_$tag 2>&1 | grep -A1 "^timings"
done
done
