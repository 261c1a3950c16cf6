"""Answer errors before and after projecting each predicted direction onto the plane its drawn
stroke back-projects to (camera centre, GT contact, GT direction): how much of an error lies
in the image (the part the 2D prompt gives) and how much in depth. One-off analysis, session 23.

Usage: python stroke_plane.py SWEEP_DIR TRIALSET_DIR RECORDS_SLUG   (level d records)
"""

import glob
import sys

import numpy as np


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((unit(a) * unit(b)).sum(-1), -1, 1)))


def main(sweep: str, trialset: str, slug: str) -> None:
    out = {}
    for f in sorted(glob.glob(f"{sweep}/records/{slug}/d/group_*.npz")):
        r = np.load(f)
        if not int(r["n"]):
            continue
        g = np.load(f"{trialset}/group_{f[-9:-4]}.npz", allow_pickle=True)
        centre, gt = g["world_from_cam"][:, :3, 3], g["pose_world"]
        pred = r["pred_pose"].astype(np.float64)
        assert np.allclose(gt, r["gt_pose"], atol=1e-4), f
        for j, name in ((1, "z"), (2, "y"), (3, "M")):
            normal = unit(np.cross(gt[:, 0] - centre, gt[:, j]))
            m = pred[:, j]
            in_plane = unit(m - (m * normal).sum(-1, keepdims=True) * normal)
            d = out.setdefault((str(r["split"]), name), ([], []))
            d[0].append(angle_deg(m, gt[:, j]))
            d[1].append(angle_deg(in_plane, gt[:, j]))
    for (split, name), (a, b) in sorted(out.items()):
        a, b = np.concatenate(a), np.concatenate(b)
        ok = np.isfinite(a)
        print(f"{split} {name} n {ok.sum()} median before {np.median(a[ok]):.1f} after "
              f"{np.median(b[ok]):.1f}  >45: {(a[ok] > 45).mean():.2f} -> "
              f"{(b[ok] > 45).mean():.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
