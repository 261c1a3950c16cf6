POL="oracle,oracle~1,oracle~2,oracle~3,oracle~5,geometric,random"
for round in 1; do
for tree in /tmp/wt_base /work/main; do
  tag=$(basename $tree)
  rm -rf /tmp/ab3_$tag
  (cd $tree && MUJOCO_GL=egl /usr/bin/time -f "$tag wall %e user %U sys %S" /work/main/.venv/bin/python -m experiments.eval --trialset xl --trialset-dir /work/main/.trialset_xl --assets /work/main/mjcf_assets --split seen,unseen --only-ids 100432,7236,102155 --policy "$POL" --level a,b,c,d --preset strict_clear --backend native --batch 512 --extract-workers 2 --no-media --no-progress --out /tmp/ab3_$tag) > /tmp/ab3_$tag.log 2>&1
  tail -1 /tmp/ab3_$tag.log
  /work/main/.venv/bin/python -m experiments.eval_report /tmp/ab3_$tag 2>&1 | grep -A1 "^timings"
done
done
/work/main/.venv/bin/python - <<'PY'
import glob, numpy as np, os
a = sorted(glob.glob('/tmp/ab3_wt_base/records/**/*.npz', recursive=True))
b = [p.replace('/tmp/ab3_wt_base/', '/tmp/ab3_main/') for p in a]
bad = 0
for x, y in zip(a, b):
    fx, fy = np.load(x), np.load(y)
    if set(fx.files) != set(fy.files) or any(not np.array_equal(fx[k], fy[k], equal_nan=fx[k].dtype.kind == 'f') for k in fx.files):
        bad += 1
print(f"{len(a)} record files of the two runs compared field by field (np.array_equal, NaN equal): {bad} differ")
PY
