"""Per-level answer errors and failure reasons of one policy's eval records.

Usage: python benchmarks/level_errors.py RECORDS_DIR  (e.g. runs/eval_large_cpu/records/
vla_runs_train_cpu_copy, with one folder per prompt level holding ``group_*.npz``).
Prints, per level: trials, median contact error (px) and z / y / M errors (deg), the share of
contacts within 5 px, and the three most common strict_clear reason codes.
"""

import collections
import glob
import sys

import numpy as np

from crayon_jax.constants import LEVELS, REASONS

ERRORS = ("contact_err_px", "z_err_deg", "y_err_deg", "m_err_deg")


def main(root: str) -> None:
    for level in LEVELS:
        files = sorted(glob.glob(f"{root}/{level}/group_*.npz"))
        if not files:
            continue
        cols, reasons = collections.defaultdict(list), collections.Counter()
        for f in files:
            z = np.load(f)
            for k in ERRORS:
                cols[k].append(z[k])
            reasons.update(REASONS[int(r)] for r in z["reason_strict_clear"])
        c = {k: np.concatenate(v) for k, v in cols.items()}
        med = {k: round(float(np.nanmedian(v)), 1) for k, v in c.items()}
        print(level, len(c["contact_err_px"]), med, "within5px",
              round(float(np.mean(c["contact_err_px"] <= 5)), 3), reasons.most_common(3))


if __name__ == "__main__":
    main(sys.argv[1])
