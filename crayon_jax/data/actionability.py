"""Actionability maps: GT-primitive success rate at every k-th pixel of the movable link."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from crayon_jax.data import candidates
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Camera, Outcome, Pose, Trial


@dataclasses.dataclass(frozen=True)
class ActionabilityMap:
    """Per-pixel success of the GT primitive on one view.

    Attributes:
      rate ``[H, W]`` float: success rate at sampled pixels, NaN elsewhere.
      pixels ``[P, 2]`` int: the sampled pixels (row, col); success ``[P, S]`` bool per sample.
      reason ``[P, S]`` int: reason codes (``constants.REASONS``).
      stride: pixel spacing k.
    """

    rate: np.ndarray
    pixels: np.ndarray
    success: np.ndarray
    reason: np.ndarray
    stride: int


def actionability_map(rollout_fn, scene: Scene, object_qpos: np.ndarray, camera: Camera,
                      depth: np.ndarray, seg: np.ndarray, *, stride: int = 4, samples: int = 4,
                      task_sign: float = 1.0, approach_noise: float = 0.05, seed: int = 0,
                      batch: int = 1024) -> ActionabilityMap:
    """Runs ``samples`` GT trials (noise and finger axis redrawn) at every ``stride``-th pixel.

    Args:
      rollout_fn: batched trial function of the scene (``rollout.make_rollout_fn`` or
        ``native.make_native_rollout_fn``); trials are sent in padded batches of ``batch``.
      scene, object_qpos ``[n_obj_q]`` (settled), camera (unbatched), depth ``[H, W]``,
      seg ``[H, W]``: the view.

    Returns:
      ActionabilityMap.

    Raises:
      ValueError: the target link is not visible in this view.
    """
    good = candidates.target_pixels(scene, depth, seg)
    if not good.any():
        raise ValueError(f"scene {scene.name}: the target link is not visible from this camera")
    K = np.asarray(camera.K, np.float64)
    W = np.asarray(camera.world_from_cam, np.float64)
    pts, normals, ok = candidates.surface(depth, good, K, W)
    grid = np.zeros_like(good)
    grid[stride // 2::stride, stride // 2::stride] = True
    pixels = np.argwhere(good & grid)
    if len(pixels) == 0:
        pixels = np.argwhere(good)[:1]
    rng = np.random.default_rng(seed)
    rep = np.repeat(pixels, samples, axis=0)
    cd = candidates.candidates_at(rng, scene, object_qpos, pts, normals, ok, rep, W, task_sign,
                              approach_noise)
    n = len(rep)
    outs = []
    for start in range(0, n, batch):
        idx = np.arange(start, start + batch).clip(max=n - 1)
        f32 = lambda x, idx=idx: jnp.asarray(x[idx], jnp.float32)
        trials = Trial(
            object_qpos=jnp.asarray(np.broadcast_to(object_qpos, (batch, len(object_qpos))),
                                    jnp.float32),
            pose=Pose(contact=f32(cd.contact), up=f32(cd.up), forward=f32(cd.forward),
                      move_dir=f32(cd.move)),
            task_sign=jnp.full((batch,), task_sign, jnp.float32),
            camera=Camera(K=jnp.broadcast_to(jnp.asarray(K, jnp.float32), (batch, 3, 3)),
                          world_from_cam=jnp.broadcast_to(jnp.asarray(W, jnp.float32),
                                                          (batch, 4, 4))),
            valid=jnp.asarray(np.arange(start, start + batch) < n),
        )
        out: Outcome = rollout_fn(trials)
        k = min(batch, n - start)
        outs.append((np.asarray(out.success)[:k], np.asarray(out.reason)[:k]))
    success = np.concatenate([o[0] for o in outs]).reshape(len(pixels), samples)
    reason = np.concatenate([o[1] for o in outs]).reshape(len(pixels), samples)
    rate = np.full(depth.shape, np.nan)
    rate[pixels[:, 0], pixels[:, 1]] = success.mean(1)
    return ActionabilityMap(rate=rate, pixels=pixels, success=success, reason=reason,
                            stride=stride)


def overlay(rgb: np.ndarray, amap: ActionabilityMap, alpha: float = 0.75) -> np.ndarray:
    """The map drawn over the render: each sampled pixel's k x k cell coloured by its rate
    (viridis-like ramp from dark blue, 0, to yellow, 1). Returns ``[H, W, 3]`` uint8."""
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    img = rgb.astype(np.float64).copy()
    k = amap.stride
    for (r, c), v in zip(amap.pixels, amap.success.mean(1), strict=True):
        r0, c0 = max(r - k // 2, 0), max(c - k // 2, 0)
        col = np.array(cmap(float(v))[:3]) * 255
        img[r0:r0 + k, c0:c0 + k] = (1 - alpha) * img[r0:r0 + k, c0:c0 + k] + alpha * col
    return img.clip(0, 255).astype(np.uint8)
