"""Rows of a sweep whose rollout repeats another row's (same trial, bit-identical pose), as
``harness.first_repeats`` finds them, counted over a sweep's records.

  python benchmarks/raw/rollout_repeats_2026-12-25/count_repeats.py RECORDS_DIR
"""
import collections
import glob
import os
import sys

import numpy as np

root = sys.argv[1]
by_group = collections.defaultdict(dict)
for f in glob.glob(f"{root}/**/group_*.npz", recursive=True):
    with np.load(f) as z:
        by_group[os.path.basename(f)][(str(z["policy"]), str(z["level"]))] = z["pred_pose"]
rows = unique = 0
pairs = collections.Counter()
for poses in by_group.values():
    n = len(next(iter(poses.values())))
    for i in range(n):
        seen = {}
        for key, p in poses.items():
            if not len(p):
                continue
            b = np.nan_to_num(p[i].astype(np.float32), nan=0.0).tobytes()  # as safe_pose
            rows += 1
            if b in seen:
                pairs[(seen[b], key)] += 1
            else:
                seen[b] = key
                unique += 1
print(f"{len(by_group)} groups, {rows} trial rows, {unique} distinct (trial, pose): "
      f"{rows - unique} rollouts not needed ({(rows - unique) / max(rows, 1):.1%})")
for (a, b), v in pairs.most_common(10):
    print(f"  {b[0]}@{b[1]} repeats {a[0]}@{a[1]}: {v}")
