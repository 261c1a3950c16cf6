"""Synthetic samples shaped like a ``data.loader`` batch (no simulator, no renderer)."""

from __future__ import annotations

import jax
import numpy as np

from crayon_jax import geometry
from crayon_jax.prompts import draw, text
from crayon_jax.types import Camera, Pose


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def synth_samples(n: int, seed: int = 0, level: str = "d") -> dict:
    """n samples with camera = world frame: random plain-colour images, drawn prompts, texts.

    Returns:
      a dict with the keys ``crayon_jax.train.step.batch_from_loader`` reads, as
      ``data.loader.iterate_batches`` yields them: image [n,336,336,3] uint8, question,
      answer, level (str arrays), valid [n], K [n,3,3], pose_cam [n,4,3], contact_px, up_px,
      forward_px, move_px [n,2], prompt_valid [n,4].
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
    return dict(image=np.stack(out["image"]), question=np.array(out["question"]),
                answer=np.array(out["answer"]), level=np.array([level] * n),
                valid=np.ones(n, bool), K=np.broadcast_to(K, (n, 3, 3)).astype(np.float32),
                pose_cam=np.stack(out["pose_cam"]).astype(np.float32),
                contact_px=np.stack([q.contact_px for q in pr]).astype(np.float32),
                up_px=np.stack([q.up_px for q in pr]).astype(np.float32),
                forward_px=np.stack([q.forward_px for q in pr]).astype(np.float32),
                move_px=np.stack([q.move_px for q in pr]).astype(np.float32),
                prompt_valid=np.stack([q.valid for q in pr]))
