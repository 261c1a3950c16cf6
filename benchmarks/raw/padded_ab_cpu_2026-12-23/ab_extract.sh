#!/bin/bash
# geometric in-process vs in 2 worker processes: same groups as ab.sh, native backend
ARGS='--trialset large --trialset-dir /work/main/.trialset_large --assets /work/main/mjcf_assets --split seen,unseen --policy geometric --level d --preset strict_clear --backend native --compile-workers 0 --no-media --no-progress --only-ids 103030,100441,3763,102155,100664,101681,45146'
for w in 0 2; do
  rm -rf /tmp/ab_ex_$w
  /usr/bin/time -f "extract-workers $w: wall %e s" .venv/bin/python -m experiments.eval $ARGS --extract-workers $w --out /tmp/ab_ex_$w 2>&1 | grep -v -i "warp\|face_norm\|RuntimeWarning" | tail -2
done
