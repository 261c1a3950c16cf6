"""Typed pytrees passed between modules (no imports from crayon_jax)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Camera:
    """A pinhole camera in the OpenCV convention (x right, y down, z forward).

    Attributes:
      K: intrinsics ``[..., 3, 3]``.
      world_from_cam: camera pose ``[..., 4, 4]``; columns of the rotation block are the camera
        x/y/z axes in world coordinates.
      height, width: image size in pixels (static).
    """

    K: jax.Array
    world_from_cam: jax.Array
    height: int = struct.field(pytree_node=False, default=336)
    width: int = struct.field(pytree_node=False, default=336)


@struct.dataclass
class Pose:
    """A contact pose in the world frame.

    Attributes:
      contact: contact point P ``[..., 3]``.
      up: gripper z (approach, pointing into the surface) ``[..., 3]``.
      forward: gripper y (finger axis, "left" in the paper) ``[..., 3]``.
      move_dir: unit moving direction M ``[..., 3]``.
    """

    contact: jax.Array
    up: jax.Array
    forward: jax.Array
    move_dir: jax.Array


@struct.dataclass
class Prompt:
    """A 2D crayon prompt on the image (PROTOCOL.md §6). Pixel coordinates are continuous
    (row, col): pixel (r, c) spans [r, r+1) x [c, c+1).

    Attributes:
      contact_px: contact point (row, col) ``[..., 2]``.
      up_px: red stroke (gripper z, drawn toward -z) as offset (drow, dcol) from the contact to
        its end ``[..., 2]``.
      forward_px: green stroke (gripper y, drawn toward -y) offset ``[..., 2]``.
      move_px: yellow stroke (moving direction, toward +M) offset ``[..., 2]``.
      valid: which of (contact, up, forward, move) are present ``[..., 4]`` bool.
    """

    contact_px: jax.Array
    up_px: jax.Array
    forward_px: jax.Array
    move_px: jax.Array
    valid: jax.Array


@struct.dataclass
class Trial:
    """Inputs of one manipulation trial on a fixed scene (batch with a leading axis).

    Attributes:
      object_qpos: initial joint values of the object ``[..., n_obj_q]``.
      pose: the contact pose to execute (world frame).
      task_sign: +1 pull (open), -1 push (close) ``[...]``.
      camera: camera the trial was observed with (not used by physics).
      valid: False for padding entries ``[...]`` (bool).
    """

    object_qpos: jax.Array
    pose: Pose
    task_sign: jax.Array
    camera: Camera
    valid: jax.Array


@struct.dataclass
class Outcome:
    """Result of a trial (PROTOCOL.md §3). Shapes are per trial; batches add a leading axis.

    Attributes:
      success: strict/preset success ``[]`` bool.
      reason: index into ``constants.REASONS`` ``[]`` int32.
      joint_delta: final - initial target joint value ``[]``.
      joint_init: initial target joint value ``[]``.
      touched_disp: world displacement of the touched point ``[3]``.
      disp_cos: cosine of touched_disp with the scored move direction ``[]``.
      first_contact_body: MuJoCo body id of the first hand-object contact, -1 if none ``[]``.
      first_contact_step: step index of that contact, -1 if none ``[]``.
      start_in_collision, unstable, settled: flags ``[]`` bool.
      valid: copy of Trial.valid ``[]`` bool.
    """

    success: jax.Array
    reason: jax.Array
    joint_delta: jax.Array
    joint_init: jax.Array
    touched_disp: jax.Array
    disp_cos: jax.Array
    first_contact_body: jax.Array
    first_contact_step: jax.Array
    start_in_collision: jax.Array
    unstable: jax.Array
    settled: jax.Array
    valid: jax.Array


@struct.dataclass
class RotationKeyFrame:
    """The rotate task's second key-frame: the held hand turned rigidly about a world axis.

    The hand's pose at the second key-frame is ``R (x - pivot) + pivot`` for every hand point
    ``x`` of the first (grasp) key-frame, with ``R`` the right-handed rotation by ``angle``
    about ``axis`` (``sim/tasks.py``).

    Attributes:
      axis: rotation axis ``[..., 3]`` (world; normalised by the program).
      pivot: a point on the axis ``[..., 3]`` (world).
      angle: rotation angle ``[...]`` (rad, right-handed about ``axis``).
    """

    axis: jax.Array
    pivot: jax.Array
    angle: jax.Array


@struct.dataclass
class TaskTrial:
    """Inputs of one multi-key-frame task trial (rotate, or pull then push; ``sim/tasks.py``).

    Attributes:
      trial: the first key-frame as a primitive Trial (contact pose, object state, task sign
        of the first stage, camera, valid).
      rotation: the rotate task's second key-frame (ignored by pull then push).
      push_dir: moving direction M of the second stage of pull then push ``[..., 3]``
        (ignored by the other tasks).
      second: the second key-frame's contact pose of pull, re-grasp, push (``pull_regrasp_push``:
        where the hand grasps again after letting go, and the push direction as its M;
        ignored by the other tasks).
    """

    trial: Trial
    rotation: RotationKeyFrame
    push_dir: jax.Array
    second: Pose


@struct.dataclass
class TaskOutcome:
    """Result of a task trial: overall success plus every stage's own Outcome.

    Attributes:
      success: every stage succeeded ``[]`` bool.
      reason: the first failed stage's reason code, ``ok`` if none ``[]`` int32.
      failed_stage: index of that stage, -1 if none ``[]`` int32.
      stages: Outcome of each stage, leaves with a stage axis ``[S, ...]`` (rotate S = 1,
        pull then push S = 2); batches add a leading axis ``[B, S, ...]``.
    """

    success: jax.Array
    reason: jax.Array
    failed_stage: jax.Array
    stages: Outcome


@struct.dataclass
class Observation:
    """What the policy reads (batch with a leading axis B).

    Attributes:
      image: RGB render with the crayon prompt drawn ``[B, 336, 336, 3]`` uint8.
      tokens: prompt token ids (BOS + wrapped question), LEFT-padded so every prompt ends at
        the last column ``[B, L]`` int32.
      token_mask: True at real tokens, False at padding ``[B, L]`` bool.
    """

    image: jax.Array
    tokens: jax.Array
    token_mask: jax.Array


@struct.dataclass
class PosePrediction:
    """A decoded policy answer (camera frame, OpenCV axes; batch with a leading axis B).

    Attributes:
      contact_px: predicted contact pixel as continuous (row, col): integer pixel + 0.5,
        ``[B, 2]`` float32.
      up: gripper z (approach) unit vector from the bin centres ``[B, 3]``.
      forward: gripper y (finger axis, "left") unit vector ``[B, 3]``.
      move_dir: moving direction unit vector ``[B, 3]``.
      ok: the answer tokens follow the answer grammar (always True for constrained decoding)
        ``[B]`` bool.
      answer_tokens: raw answer token ids, EOS last ``[B, N]`` int32 (text via the tokenizer).
      bins: the 9 direction bins (z xyz, y xyz, moving xyz) ``[B, 9]`` int32.
    """

    contact_px: jax.Array
    up: jax.Array
    forward: jax.Array
    move_dir: jax.Array
    ok: jax.Array
    answer_tokens: jax.Array
    bins: jax.Array


def tree_index(tree, i):
    """Returns the i-th element along the leading axis of every leaf."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def tree_stack(trees):
    """Stacks a list of identical pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)
