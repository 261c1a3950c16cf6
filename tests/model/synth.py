"""Synthetic samples as a ``data.loader.Batch`` (no simulator, no renderer), checked against the
shard schema (``data.shards``), so they cannot drift from what the loader yields."""

from __future__ import annotations

import jax
import numpy as np

from crayon_jax import geometry
from crayon_jax.data import shards
from crayon_jax.data.loader import Batch
from crayon_jax.prompts import draw, text
from crayon_jax.types import Camera, Pose


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def synth_samples(n: int, seed: int = 0, level: str = "d") -> Batch:
    """n samples with camera = world frame: random plain-colour images, drawn prompts, texts.

    Returns:
      a ``data.loader.Batch`` of n samples (what ``train.step.batch_from_loader`` reads); the
      fields stored in shards have the dtypes of ``shards.SCHEMA``.
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(geometry.intrinsics(), np.float64)
    cam = Camera(K=K, world_from_cam=np.eye(4))
    out = {k: [] for k in ("image", "question", "answer", "pose_cam", "prompts")}
    while len(out["image"]) < n:
        p = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(2.0, 3.0)])
        z = _unit(rng.normal(size=3) + np.array([0, 0, 1.5]))
        y = _unit(np.cross(z, rng.normal(size=3)))
        m = _unit(rng.normal(size=3))
        pose = Pose(contact=p, up=z, forward=y, move_dir=m)
        prompt = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(pose, cam))
        if not np.all(prompt.valid):
            continue
        bg = np.broadcast_to(rng.integers(0, 256, 3, dtype=np.uint8), (336, 336, 3))
        out["image"].append(draw.draw_prompt(bg, prompt, level))
        out["question"].append(text.question_for(prompt, level))
        out["answer"].append(text.answer_for(prompt, pose, cam))
        out["pose_cam"].append(np.stack([p, z, y, m]))
        out["prompts"].append(prompt)
    pr = out.pop("prompts")
    stored = dict(answer=np.array(out["answer"]),
                  K=np.broadcast_to(K, (n, 3, 3)).astype(np.float32),
                  pose_cam=np.stack(out["pose_cam"]).astype(np.float32),
                  contact_px=np.stack([q.contact_px for q in pr]).astype(np.float32),
                  up_px=np.stack([q.up_px for q in pr]).astype(np.float32),
                  forward_px=np.stack([q.forward_px for q in pr]).astype(np.float32),
                  move_px=np.stack([q.move_px for q in pr]).astype(np.float32),
                  prompt_valid=np.stack([q.valid for q in pr]).astype(bool),
                  object_id=np.array(["synth"] * n), category=np.array(["Synthetic"] * n))
    stored["pixel"] = np.floor(stored["contact_px"]).astype(np.int32)
    shards.check_fields(stored, n)
    return Batch(image=np.stack(out["image"]), question=np.array(out["question"]),
                 level=np.array([level] * n), valid=np.ones(n, bool),
                 index=np.stack([np.zeros(n, np.int64), np.arange(n)], 1), **stored)
