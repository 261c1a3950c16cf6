"""Trial samplers for the fixtures: ground-truth (known handle + joint axis) and random policies.

Both are pure jnp and batched; they use ``mjx.kinematics`` for link and joint frames at each
trial's initial joint values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from crayon_jax import geometry
from crayon_jax.sim.fixtures import HandleInfo
from crayon_jax.sim.plan import target_index
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Pose, Trial


def sample_object_qpos(key: jax.Array, scene: Scene, task_sign: jax.Array) -> jax.Array:
    """Initial object joint values (PROTOCOL.md §1): target uniform in [lo, lo + 0.5 range].

    Push trials start at least 0.2 of the range open (a closed joint cannot be closed further);
    all other joints stay at their lower limit.

    Args:
      key: PRNG key; scene: the scene; task_sign: +1 pull / -1 push ``[]``.

    Returns:
      object qpos ``[n_obj_q]``.
    """
    return draw_object_qpos(key, task_sign, *qpos_bounds(scene))


def qpos_bounds(scene: Scene) -> tuple[np.ndarray, int, float, float]:
    """What ``draw_object_qpos`` needs of a scene (host numpy, no scene in the jitted program).

    Returns:
      (lower limits ``[n_obj_q]``, index of the target joint in them, its lower limit, its
      range).
    """
    m = scene.mj_model
    lo = np.array([m.jnt_range[joint_id(scene, a)][0] for a in scene.obj_qadr])
    lo_t, hi_t = scene.target_range
    ti = target_index(scene)
    return lo, ti, float(lo_t), float(hi_t - lo_t)


def draw_object_qpos(key: jax.Array, task_sign: jax.Array, lo: jax.Array, ti: jax.Array,
                     lo_t: jax.Array, span: jax.Array) -> jax.Array:
    """``sample_object_qpos`` from ``qpos_bounds`` values (all may be traced).

    Returns:
      object qpos ``[n_obj_q]``: ``lo`` with entry ``ti`` set to ``lo_t + u * span``,
      u ~ U(0, 0.5) for a pull and U(0.2, 0.5) for a push.
    """
    start = jnp.where(task_sign > 0, 0.0, 0.2)
    u = jax.random.uniform(key, (), minval=start, maxval=0.5)
    return jnp.asarray(lo).at[ti].set(lo_t + u * span)


def joint_id(scene: Scene, qadr: int) -> int:
    """The id of the joint whose qpos address is ``qadr`` (host)."""
    return int(np.nonzero(scene.mj_model.jnt_qposadr == qadr)[0][0])


def kinematics(scene: Scene, object_qpos: jax.Array) -> mjx.Data:
    """``mjx.kinematics`` of the scene at object joint values ``[n_obj_q]`` (the rest at
    ``qpos0``): link frames (``xpos``, ``xmat``) and joint frames (``xaxis``, ``xanchor``)."""
    m = scene.mjx_model
    d = mjx.make_data(m)
    qpos = jnp.asarray(scene.mj_model.qpos0).at[scene.obj_qadr].set(object_qpos)
    return mjx.kinematics(m, d.replace(qpos=qpos))


def _random_perp(key: jax.Array, z: jax.Array) -> jax.Array:
    return geometry.perpendicular(jax.random.normal(key, (3,)), z)


def joint_move_dir(scene: Scene, d: mjx.Data, point: jax.Array, task_sign) -> jax.Array:
    """Unit displacement direction of ``point`` on the target link when the joint opens (x sign).

    Prismatic: the joint axis; revolute: the arc tangent axis x (point - anchor).
    """
    jid = joint_id(scene, scene.target_qadr)
    return geometry.move_direction(d.xaxis[jid], d.xanchor[jid], point,
                                   scene.target_type == "slide", task_sign)


def gt_trial(key: jax.Array, scene: Scene, handle: HandleInfo, task_sign: float,
             approach_noise: float = 0.05, along_bar: float = 0.6) -> Trial:
    """One ground-truth trial: grasp the handle bar, move along the joint's opening direction.

    Args:
      key: PRNG key.
      scene: scene whose target joint is ``handle.joint``.
      handle: ground-truth grasp metadata (scale 1, link frame).
      task_sign: +1 pull, -1 push.
      approach_noise: z = -normal + U(-n, n)^3, normalised (PROTOCOL.md §4).
      along_bar: contact point drawn uniformly within this fraction of the bar's half length.

    Returns:
      Trial (unbatched).
    """
    kq, kc, kz, ky, ks, kcam = jax.random.split(key, 6)
    task_sign = jnp.asarray(task_sign, jnp.float32)
    qpos = sample_object_qpos(kq, scene, task_sign)
    d = kinematics(scene, qpos)
    s = scene.scale
    b = scene.target_body
    rot, pos = d.xmat[b], d.xpos[b]
    u = jax.random.uniform(kc, (), minval=-along_bar, maxval=along_bar) * handle.half_length
    local = (jnp.asarray(handle.center) + u * jnp.asarray(handle.bar_axis)) * s
    contact = pos + rot @ local
    normal = rot @ jnp.asarray(handle.normal)
    z = geometry.approach_axis(normal, jax.random.uniform(kz, (3,), minval=-approach_noise,
                                                          maxval=approach_noise))
    bar = rot @ jnp.asarray(handle.bar_axis)
    y = geometry.normalize(jnp.cross(z, bar))
    y = jnp.where(jax.random.bernoulli(ky), y, -y)
    mdir = joint_move_dir(scene, d, contact, task_sign)
    cam = geometry.sample_camera(kcam, s)
    return Trial(object_qpos=qpos, pose=Pose(contact=contact, up=z, forward=y, move_dir=mdir),
                 task_sign=task_sign, camera=cam, valid=jnp.array(True))


def suction_trial(key: jax.Array, scene: Scene, handle: HandleInfo, task_sign: float) -> Trial:
    """Ground-truth suction trial on the link's flat face (no handle needed)."""
    kq, kz, ky, kcam = jax.random.split(key, 4)
    task_sign = jnp.asarray(task_sign, jnp.float32)
    qpos = sample_object_qpos(kq, scene, task_sign)
    d = kinematics(scene, qpos)
    b = scene.target_body
    rot, pos = d.xmat[b], d.xpos[b]
    contact = pos + rot @ (jnp.asarray(handle.face_center) * scene.scale)
    normal = rot @ jnp.asarray(handle.face_normal)
    z = geometry.approach_axis(normal, jax.random.uniform(kz, (3,), minval=-0.05, maxval=0.05))
    y = _random_perp(ky, z)
    mdir = joint_move_dir(scene, d, contact, task_sign)
    cam = geometry.sample_camera(kcam, scene.scale)
    return Trial(object_qpos=qpos, pose=Pose(contact=contact, up=z, forward=y, move_dir=mdir),
                 task_sign=task_sign, camera=cam, valid=jnp.array(True))


def random_trial(key: jax.Array, scene: Scene, collision_geoms: tuple[str, ...],
                 task_sign: float) -> Trial:
    """Random policy: contact on a random object box surface, uniform random z, y and M.

    Args:
      key: PRNG key; scene: scene; collision_geoms: object box geoms to sample the point on;
      task_sign: +1 pull / -1 push.

    Returns:
      Trial (unbatched).
    """
    m = scene.mj_model
    ids = np.array([m.geom(g).id for g in collision_geoms])
    if not np.all(m.geom_type[ids] == 6):  # mjGEOM_BOX
        raise ValueError("random_trial samples surface points on box geoms only")
    kq, kg, kf, kp, kz, ky, km, kcam = jax.random.split(key, 8)
    task_sign = jnp.asarray(task_sign, jnp.float32)
    qpos = sample_object_qpos(kq, scene, task_sign)
    d = kinematics(scene, qpos)
    size = jnp.asarray(m.geom_size[ids])
    a, b, c = size[:, 0], size[:, 1], size[:, 2]
    area = 8.0 * (a * b + b * c + c * a)  # surface area of each box
    gi = jax.random.choice(kg, ids.shape[0], p=area / area.sum())
    half = size[gi]
    axis = jax.random.randint(kf, (), 0, 3)
    side = jnp.where(jax.random.bernoulli(kf), 1.0, -1.0)
    local = jax.random.uniform(kp, (3,), minval=-1.0, maxval=1.0) * half
    local = local.at[axis].set(side * half[axis])
    g = jnp.asarray(ids)[gi]
    contact = d.geom_xpos[g] + d.geom_xmat[g] @ local
    z = geometry.normalize(jax.random.normal(kz, (3,)))
    y = _random_perp(ky, z)
    mdir = geometry.normalize(jax.random.normal(km, (3,)))
    cam = geometry.sample_camera(kcam, scene.scale)
    return Trial(object_qpos=qpos, pose=Pose(contact=contact, up=z, forward=y, move_dir=mdir),
                 task_sign=task_sign, camera=cam, valid=jnp.array(True))


def task_signs(task: str, n: int) -> jax.Array:
    """Task signs ``[n]``: all +1 (``pull``), all -1 (``push``) or alternating (``mixed``).

    Raises:
      ValueError: unknown task name.
    """
    if task not in ("pull", "push", "mixed"):
        raise ValueError(f"unknown task {task!r}; use pull, push or mixed")
    signs = {"pull": np.ones(n), "push": -np.ones(n),
             "mixed": np.where(np.arange(n) % 2 == 0, 1.0, -1.0)}[task]
    return jnp.asarray(signs, jnp.float32)


def batch(fn, key: jax.Array, n: int, *args, task: str = "mixed") -> Trial:
    """Samples ``n`` trials with ``fn(key, *args, task_sign)``; ``task`` pull/push/mixed.

    Returns:
      Trial with leading axis ``[n]``.
    """
    keys = jax.random.split(key, n)
    return jax.jit(jax.vmap(lambda k, sgn: fn(k, *args, sgn)))(keys, task_signs(task, n))
