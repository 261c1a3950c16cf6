"""Answer accuracy of prompt-only predictors: how much of the 3D answer the question's 2D
directions give, and what the image must add (stroke length, surface).

  crayon-jax answer-baselines --data runs/data_cpu   # (python -m experiments.answer_baselines)

For each held-out validation sample (``loader.val_objects``, level d) it scores, with the
training metrics (contact within 5 px, each direction within 15 deg):

- ``copy_2d``: contact copied from the question; each 3D direction = the stroke's 2D unit
  direction (sign of the stroke: -z, -y, +M) lifted with the out-of-plane share and sign that
  are best on the training samples (one constant per direction);
- ``true_len``: the same with the TRUE out-of-plane component (what a perfect reading of
  stroke length and surface would add): the ceiling of reading 2D directions + length.
"""

from __future__ import annotations

import json

import numpy as np

from experiments import _cli


def _lift(u2: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``[n, 3]``: unit 2D directions ``u2 [n, 2]`` (x, y) scaled to ``sqrt(1 - c^2)``, z=c."""
    s = np.sqrt(np.clip(1 - c**2, 0, 1))[:, None]
    return np.concatenate([u2 * s, c[:, None]], 1)


def _unit2(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def collect(stream) -> dict:
    """GT directions, 2D stroke directions (x=dcol, y=drow) and contacts of a stream's
    samples, read from the shards without decoding images."""
    out = {k: [] for k in ("gt", "u2", "contact", "pixel")}
    for s in np.unique(stream.idx[:, 0]):
        rows = stream.idx[stream.idx[:, 0] == s, 1]
        with np.load(stream.ds.shards[s]) as f:
            b = {k: f[k][rows] for k in ("pose_cam", "up_px", "forward_px", "move_px",
                                         "contact_px", "pixel")}
        out["gt"].append(b["pose_cam"][:, 1:4])
        # Strokes: red toward -z, green toward -y, yellow toward +M; offsets are (drow, dcol).
        st = np.stack([b["up_px"], b["forward_px"], b["move_px"]], 1)[..., ::-1]
        out["u2"].append(_unit2(st) * np.array([-1, -1, 1])[None, :, None])
        out["contact"].append(b["contact_px"])
        out["pixel"].append(b["pixel"])
    return {k: np.concatenate(x).astype(np.float64) for k, x in out.items()}


def main(argv=None) -> None:
    p = _cli.Parser(description=__doc__.splitlines()[0].rstrip(":") + ".")
    p.add_argument("--data", required=True, help="dataset folder of PartNet objects (crayon-jax "
                   "gen-data --config cpu output)")
    a = p.parse_args(argv)
    _cli.check_dir(a.data, "--data", "make one with crayon-jax gen-data --config cpu "
                   f"--out {a.data}")
    from crayon_jax.data import loader
    from crayon_jax.train.answers import DIR_TOL_DEG, DIRECTIONS, _angle_deg

    val_ids = loader.val_objects()
    tr = collect(loader.ShardStream(a.data, 64, split="train", exclude=val_ids,
                                    shuffle=False, drop_remainder=False))
    va = collect(loader.ShardStream(a.data, 64, split="train", include=val_ids,
                                    shuffle=False, drop_remainder=False))
    res = {"train_samples": len(tr["gt"]), "val_samples": len(va["gt"])}
    # Contact copied from the question: integer pixel + 0.5 against the continuous contact.
    res["copy_contact_err_px_max"] = float(np.max(np.linalg.norm(
        va["pixel"] + 0.5 - va["contact"], axis=-1)))
    for name in ("copy_2d", "true_len"):
        ok_all = np.ones(len(va["gt"]), bool)
        for i, d in enumerate(DIRECTIONS):
            if name == "true_len":
                c = va["gt"][:, i, 2]
            else:  # best constant |c| and sign on the training samples
                cands = np.linspace(-0.99, 0.99, 199)
                acc = [np.mean(_angle_deg(_lift(tr["u2"][:, i], np.full(len(tr["gt"]), c)),
                                          tr["gt"][:, i]) <= DIR_TOL_DEG) for c in cands]
                c = np.full(len(va["gt"]), cands[int(np.argmax(acc))])
                res[f"{name}_{d}_const"] = float(c[0])
            ok = _angle_deg(_lift(va["u2"][:, i], c), va["gt"][:, i]) <= DIR_TOL_DEG
            res[f"{name}_{d}_acc"] = float(ok.mean())
            ok_all &= ok
        res[f"{name}_all_acc"] = float(ok_all.mean())
    for i, d in enumerate(DIRECTIONS):
        res[f"gt_{d}_abs_z_median"] = float(np.median(np.abs(va["gt"][:, i, 2])))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
