"""The dataset shard format (``shard_*.npz``): its schema and version, numpy only.

The one home of the data -> train seam: ``data.generate`` writes shards of this schema and
``data.loader`` (so ``train/``) reads them, without importing the generator or the simulator.
"""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 1
MAX_OBJ_Q = 16  # object joint values are NaN-padded to this width
SCHEMA = {
    "rgb": ("[N, 336, 336, 3]", "uint8", "render, no prompt drawn"),
    "depth": ("[N, 336, 336]", "float32", "metric camera-frame z (m); far plane where empty"),
    "seg": ("[N, 336, 336]", "int16", "MuJoCo body id per pixel, -1 background"),
    "target_mask": ("[N, 336, 336]", "bool", "pixels of the target link (joint child subtree)"),
    "K": ("[N, 3, 3]", "float32", "intrinsics"),
    "world_from_cam": ("[N, 4, 4]", "float32", "camera pose, OpenCV axes"),
    "pose_world": ("[N, 4, 3]", "float32", "rows: contact P, z (up), y (forward), M"),
    "pose_cam": ("[N, 4, 3]", "float32", "the same in the camera frame"),
    "pixel": ("[N, 2]", "int32", "contact pixel (row, col)"),
    "contact_px": ("[N, 2]", "float32", "Prompt.contact_px (continuous row, col)"),
    "up_px": ("[N, 2]", "float32", "Prompt.up_px: red stroke offset (drow, dcol)"),
    "forward_px": ("[N, 2]", "float32", "Prompt.forward_px: green stroke offset"),
    "move_px": ("[N, 2]", "float32", "Prompt.move_px: yellow stroke offset"),
    "prompt_valid": ("[N, 4]", "bool", "Prompt.valid"),
    "question_a": ("[N]", "str", "question for level (a)"),
    "question_b": ("[N]", "str", "level (b)"),
    "question_c": ("[N]", "str", "level (c)"),
    "question_d": ("[N]", "str", "level (d)"),
    "answer": ("[N]", "str", "ground-truth answer"),
    "task_sign": ("[N]", "int8", "+1 pull, -1 push"),
    "object_qpos": (f"[N, {MAX_OBJ_Q}]", "float32", "settled object joint values, NaN-padded"),
    "target_q": ("[N]", "float32", "initial target joint value"),
    "joint_delta": ("[N]", "float32", "target joint change in the validating trial"),
    "scale": ("[N]", "float32", "object scale s"),
    "object_id": ("[N]", "str", ""),
    "category": ("[N]", "str", ""),
    "joint": ("[N]", "str", "target joint name"),
    "split": ("[N]", "str", "train | test_seen | test_unseen"),
    "view": ("[N]", "int16", "view index within the job"),
}
LOG_FIELDS = ("view_reason [V] int8 (candidates.VIEW_REASONS)", "att_view [A] int16",
              "att_pixel [A, 2] int32", "att_reason [A] int8 (constants.REASONS)",
              "att_success [A] bool", "att_kept [A] bool")


def check_fields(arrays: dict, n: int | None = None) -> None:
    """Checks sample arrays against ``SCHEMA``: known names, dtypes, and leading size ``n``.

    Args:
      arrays: field name -> array ``[N, ...]`` (a subset of ``SCHEMA`` is fine).
      n: the expected number of samples (default: the first array's).

    Raises:
      KeyError: a name not in ``SCHEMA``; ValueError: a wrong dtype or number of samples.
    """
    unknown = sorted(set(arrays) - set(SCHEMA))
    if unknown:
        raise KeyError(f"unknown dataset fields {unknown}; known: {sorted(SCHEMA)}")
    for k, a in arrays.items():
        a = np.asarray(a)
        n = a.shape[0] if n is None else n
        want = SCHEMA[k][1]
        ok = a.dtype.kind == "U" if want == "str" else a.dtype == np.dtype(want)
        if not ok or a.shape[0] != n:
            raise ValueError(f"field {k!r}: {a.dtype} {a.shape}, schema says {want} "
                             f"{SCHEMA[k][0]} with N = {n}")
