#!/bin/bash
# A/B of per-group policy time: old tree (a33cfb9) vs working tree, same groups, native backend
ARGS='--trialset large --trialset-dir /work/main/.trialset_large --assets /work/main/mjcf_assets --split seen,unseen --policy oracle,oracle~1,oracle~3,random,geometric --level d --preset strict_clear --backend native --compile-workers 0 --no-media --no-progress --only-ids 103030,100441,3763,102155,100664,101681,45146'
for side in ${SIDES:-old new}; do
  if [ $side = old ]; then cd /tmp/ab_old; else cd /work/main; fi
  rm -rf /tmp/ab_${side}_out
  echo "== $side $(git rev-parse --short HEAD) $(git status --short | wc -l) changed files"
  /usr/bin/time -f "wall %e s" /work/main/.venv/bin/python -m experiments.eval $ARGS --out /tmp/ab_${side}_out 2>&1 | grep -v -i "warp\|face_norm\|RuntimeWarning" | tail -3
done
