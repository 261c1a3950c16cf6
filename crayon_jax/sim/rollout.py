"""One manipulation trial as a pure function, batched with jit(lax.scan(vmap(mjx.step))).

A trial (PROTOCOL.md §2) is fully described by an open-loop control sequence for the hand's
position servos plus, in suction mode, a weld that is switched on at the first finger contact.
``make_plan`` and ``control_sequence`` are shared with the native MuJoCo backend
(``sim/native.py``), and ``success.score`` turns the measurements of either backend into an
``Outcome``, so both engines run the same trial and score it the same way.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from crayon_jax import geometry
from crayon_jax.sim import hand as hand_lib
from crayon_jax.sim import mjx_hulls
from crayon_jax.sim.config import Protocol, SimConfig
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.success import Measure, score
from crayon_jax.types import Outcome, Trial

PARK = np.array([-3.0, 0.0, 2.0])  # where the hand waits when a trial's pose is unusable


@struct.dataclass
class Plan:
    """Host-independent trial plan derived from a Trial.

    Attributes:
      rot: gripper rotation ``[3, 3]``; euler: hand hinge targets ``[3]``.
      contact: contact point P used ``[3]``.
      pre, grasp: hand origin at pre-contact and at contact depth ``[3]``.
      move: Cartesian move vector ``[3]`` (m); move_dir: its unit direction (scored).
      object_qpos: sanitized initial object joint values ``[n_obj_q]``.
      inputs_ok: False if the pose or joint values were non-finite or degenerate.
    """

    rot: jax.Array
    euler: jax.Array
    contact: jax.Array
    pre: jax.Array
    grasp: jax.Array
    move: jax.Array
    move_dir: jax.Array
    object_qpos: jax.Array
    inputs_ok: jax.Array


def make_plan(scene: Scene, sim: SimConfig, trial: Trial) -> Plan:
    """Derives hand targets from one (unbatched) trial.

    Args:
      scene: the compiled scene.
      sim: timing/geometry settings.
      trial: one trial (no batch axis).

    Returns:
      Plan.
    """
    pose = trial.pose
    rot, rot_ok = geometry.gripper_rotation(pose.up, pose.forward)
    m_raw = pose.move_dir
    m_ok = jnp.all(jnp.isfinite(m_raw)) & (jnp.linalg.norm(jnp.nan_to_num(m_raw)) > 1e-6)
    p_ok = jnp.all(jnp.isfinite(pose.contact))
    q_ok = jnp.all(jnp.isfinite(trial.object_qpos))
    ok = rot_ok & m_ok & p_ok & q_ok
    park = jnp.asarray(PARK) * scene.scale
    contact = jnp.where(ok, jnp.nan_to_num(pose.contact), park)
    move_dir = geometry.normalize(jnp.where(ok, jnp.nan_to_num(m_raw), jnp.array([0, 0, 1.0])))
    if sim.move_mode == "nearest_negative_axis":
        axes = -rot.T  # rows: -x, -y, -z of the gripper
        move_dir = axes[jnp.argmax(axes @ move_dir)]
    elif sim.move_mode != "direction":
        raise ValueError(f"unknown move_mode {sim.move_mode!r}; use 'direction' or "
                         "'nearest_negative_axis'")
    z = rot[:, 2]
    depth = scene.tip_offset - sim.suction_press if scene.suction else scene.grasp_offset
    q0 = jnp.asarray(scene.mj_model.qpos0)[scene.obj_qadr]
    return Plan(
        rot=rot,
        euler=hand_lib.euler_from_rot(rot),
        contact=contact,
        pre=contact - (sim.pre_contact if sim.pre_clearance is None
                       else scene.tip_offset + sim.pre_clearance) * z,
        grasp=contact - depth * z,
        move=sim.move_distance * scene.scale * move_dir,
        move_dir=move_dir,
        object_qpos=jnp.where(q_ok, jnp.nan_to_num(trial.object_qpos), q0),
        inputs_ok=ok,
    )


def smooth_step(t: jax.Array, start, steps: int) -> jax.Array:
    """Smooth-step ramp: 0 up to ``start``, ``u^2 (3 - 2u)`` with ``u = (t - start) / steps``,
    1 from ``start + steps`` on.

    Args:
      t: step indices ``[T]`` (float).
      start: first step of the ramp; steps: its length (> 0).

    Returns:
      ramp ``[T]`` in [0, 1] (e.g. t = start + steps / 2 gives 0.5).
    """
    u = jnp.clip((t - start) / steps, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def control_sequence(scene: Scene, sim: SimConfig, plan: Plan) -> jax.Array:
    """Open-loop actuator targets for every step of the trial.

    Phases: settle (hold at pre-contact), approach (linear to contact depth), grasp (fingers
    close over the first half), move (smooth-step along ``plan.move``), hold.

    Returns:
      ctrl ``[T, nu]``.
    """
    t = jnp.arange(sim.total_steps, dtype=jnp.float32)
    ta = sim.settle_steps
    tg = ta + sim.approach_steps
    tm = tg + sim.grasp_steps
    a_app = jnp.clip((t - ta) / sim.approach_steps, 0.0, 1.0)
    a_mov = smooth_step(t, tm, sim.move_steps)
    pos = plan.pre + a_app[:, None] * (plan.grasp - plan.pre) + a_mov[:, None] * plan.move
    if scene.suction:
        finger = jnp.zeros_like(t)
    else:
        close = jnp.clip((t - tg) / max(sim.grasp_steps // 2, 1), 0.0, 1.0)
        finger = scene.finger_open * (1.0 - close)
    nu = scene.mj_model.nu
    ctrl = jnp.zeros((sim.total_steps, nu))
    ctrl = ctrl.at[:, scene.hand_act[:3]].set(pos)
    ctrl = ctrl.at[:, scene.hand_act[3:]].set(jnp.broadcast_to(plan.euler, (t.shape[0], 3)))
    ctrl = ctrl.at[:, scene.finger_act].set(finger[:, None])
    return ctrl


def initial_qpos(scene: Scene, plan: Plan) -> jax.Array:
    """Full qpos at t=0: object joints from the trial, hand at pre-contact, fingers open."""
    qpos = jnp.asarray(scene.mj_model.qpos0)
    qpos = qpos.at[scene.obj_qadr].set(plan.object_qpos)
    qpos = qpos.at[scene.hand_qadr[:3]].set(plan.pre)
    qpos = qpos.at[scene.hand_qadr[3:]].set(plan.euler)
    finger = 0.0 if scene.suction else scene.finger_open
    return qpos.at[scene.finger_qadr].set(finger)


def _quat_mul(a, b):
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    return jnp.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def weld_data(hand_pos, hand_mat, hand_quat, body_pos, body_mat, body_quat, point):
    """Weld eq_data that holds hand and body in their current relative pose, anchored at point.

    Args:
      hand_pos/body_pos ``[3]``, hand_mat/body_mat ``[3, 3]``, hand_quat/body_quat ``[4]``:
        current poses of the hand (eq body1) and the object body (eq body2).
      point: world anchor ``[3]`` (the contact point).

    Returns:
      eq_data row ``[12]`` (MuJoCo 4 layout: anchor in body2, anchor in body1, relquat,
      torquescale, 1).
    """
    a2 = body_mat.T @ (point - body_pos)
    a1 = hand_mat.T @ (point - hand_pos)
    inv_h = hand_quat * jnp.array([1.0, -1.0, -1.0, -1.0])
    rel = _quat_mul(inv_h, body_quat)
    return jnp.concatenate([a2, a1, rel, jnp.ones(2)])


def contact_bodies(scene: Scene, geom: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For contacts ``geom [ncon, 2]``: (object body id, is-finger-contact) per contact."""
    is_hand = jnp.asarray(scene.geom_is_hand)
    body = jnp.asarray(scene.geom_body)
    g0, g1 = geom[:, 0], geom[:, 1]
    obj_geom = jnp.where(is_hand[g0], g1, g0)
    hand_geom = jnp.where(is_hand[g0], g0, g1)
    finger_bodies = jnp.asarray(
        [scene.mj_model.body(f"finger_{s}").id for s in ("left", "right")]
    )
    is_finger = jnp.isin(body[hand_geom], finger_bodies)
    return body[obj_geom], is_finger


@struct.dataclass
class Snapshots:
    """Target-joint state recorded after given steps of a rollout (task stage boundaries).

    Shapes per trial, K = number of snapshot steps (batches add a leading axis).

    Attributes:
      q: target joint value ``[K]``.
      link_pos, link_mat: target link pose ``[K, 3]``, ``[K, 3, 3]``.
      unstable: NaN or blow-up seen up to and including that step ``[K]`` bool.
    """

    q: jax.Array
    link_pos: jax.Array
    link_mat: jax.Array
    unstable: jax.Array


@struct.dataclass
class _Carry:
    data: mjx.Data
    eq_data: jax.Array
    first_body: jax.Array
    first_step: jax.Array
    unstable: jax.Array
    settle_vel: jax.Array
    start_dist: jax.Array
    link_pos0: jax.Array
    link_mat0: jax.Array
    snaps: Snapshots | None = None  # only in programs built with snapshot steps


def make_simulate(scene: Scene, sim: SimConfig, snap_steps: tuple[int, ...] = ()
                  ) -> Callable[[jax.Array, jax.Array], tuple[Measure, Snapshots | None]]:
    """Builds the traced MJX simulation shared by every trial program of a scene.

    Call the returned function inside a traced function that is entered under
    ``simulation_context(sim)`` (the hull kernels are chosen at trace time).

    Args:
      scene: compiled scene.
      sim: settings (timing, suction attach window, tolerances).
      snap_steps: static step indices after which the target joint state is recorded
        (empty: no snapshot is carried, so the primitive program holds no extra state).

    Returns:
      ``simulate(qpos0 [B, nq], ctrl [B, T, nu], q0 [B]) -> (Measure, Snapshots | None)``:
      ``lax.scan`` over the T steps of a vmapped ``mjx.step``; ``q0`` is the target joint's
      initial value the Measure reports; Snapshots have leaves ``[B, K, ...]``.
    """
    m = scene.mjx_model
    weld_of_body = np.full(scene.mj_model.nbody, -1, dtype=np.int32)
    weld_of_body[scene.weld_body] = np.arange(len(scene.weld_body))
    weld_of_body = jnp.asarray(weld_of_body)
    ta = sim.settle_steps
    tm = ta + sim.approach_steps + sim.grasp_steps
    obj_dadr = jnp.asarray(scene.obj_dadr)
    tb = scene.target_body
    snap_at = jnp.asarray(snap_steps, jnp.int32)

    def attach(carry: _Carry, t) -> _Carry:
        d = carry.data
        body, is_finger = contact_bodies(scene, d._impl.contact.geom)
        k = weld_of_body[body]
        hit = (d._impl.contact.dist < 0) & is_finger & (k >= 0)
        window = (t >= ta) & (t < tm) & ~jnp.any(d.eq_active)
        i = jnp.argmin(jnp.where(hit, d._impl.contact.dist, jnp.inf))
        do = window & jnp.any(hit)
        b = body[i]
        h = scene.hand_body
        row = weld_data(d.xpos[h], d.xmat[h], d.xquat[h], d.xpos[b], d.xmat[b], d.xquat[b],
                        d._impl.contact.pos[i])
        eq_data = carry.eq_data.at[k[i]].set(jnp.where(do, row, carry.eq_data[k[i]]))
        eq_active = d.eq_active.at[k[i]].set(d.eq_active[k[i]] | do)
        return carry.replace(data=d.replace(eq_active=eq_active), eq_data=eq_data)

    def step(carry: _Carry, xs):
        t, u = xs
        carry = carry.replace(data=carry.data.replace(ctrl=u))
        if scene.suction:
            carry = attach(carry, t)
            model = m.replace(eq_data=carry.eq_data)
        else:
            model = m
        d = mjx.step(model, carry.data)
        body, _ = contact_bodies(scene, d._impl.contact.geom)
        active = d._impl.contact.dist < 0
        deepest = jnp.argmin(jnp.where(active, d._impl.contact.dist, jnp.inf))
        new = (carry.first_body < 0) & jnp.any(active)
        bad = ~jnp.all(jnp.isfinite(d.qpos)) | jnp.any(jnp.abs(d.qvel) > sim.blowup_vel)
        vel = jnp.max(jnp.abs(d.qvel[obj_dadr])) if scene.n_obj_q else jnp.zeros(())
        # mjx.step runs forward() on the state it was given and integrates afterwards, so the
        # contacts and link pose it returns at t = 0 are those of the initial state: no second
        # forward pipeline (a separate mjx.forward doubled the compiled program).
        first = t == 0
        dist0 = jnp.min(d._impl.contact.dist) if d._impl.contact.dist.shape[0] else jnp.inf
        snaps = carry.snaps
        if snaps is not None:
            # The state after step s has its joint values in this step's d.qpos, and its link
            # pose in the next step's d.xpos (forward() of the state it was given, see above).
            def sel(when, value, old):
                return jnp.where(when.reshape((-1,) + (1,) * (old.ndim - 1)), value, old)

            now, after = t == snap_at, t == snap_at + 1
            snaps = snaps.replace(
                q=sel(now, d.qpos[scene.target_qadr], snaps.q),
                unstable=sel(now, carry.unstable | bad, snaps.unstable),
                link_pos=sel(after, d.xpos[tb], snaps.link_pos),
                link_mat=sel(after, d.xmat[tb], snaps.link_mat),
            )
        return carry.replace(
            data=d,
            first_body=jnp.where(new, body[deepest], carry.first_body),
            first_step=jnp.where(new, t, carry.first_step),
            unstable=carry.unstable | bad,
            settle_vel=jnp.where(t == ta - 1, vel, carry.settle_vel),
            start_dist=jnp.where(first, dist0, carry.start_dist),
            link_pos0=jnp.where(first, d.xpos[tb], carry.link_pos0),
            link_mat0=jnp.where(first, d.xmat[tb], carry.link_mat0),
            snaps=snaps,
        ), None

    def init(qpos0: jax.Array, u0: jax.Array) -> _Carry:
        d = mjx.make_data(m)
        d = d.replace(qpos=qpos0, ctrl=u0)
        k = len(snap_steps)
        snaps = None if not k else Snapshots(
            q=jnp.zeros(k, d.qpos.dtype), link_pos=jnp.zeros((k, 3), d.xpos.dtype),
            link_mat=jnp.zeros((k, 3, 3), d.xmat.dtype), unstable=jnp.zeros(k, bool))
        return _Carry(data=d, eq_data=m.eq_data, first_body=jnp.array(-1, jnp.int32),
                      first_step=jnp.array(-1, jnp.int32), unstable=jnp.array(False),
                      settle_vel=jnp.zeros(()), start_dist=jnp.array(jnp.inf, jnp.float32),
                      link_pos0=jnp.zeros(3, d.xpos.dtype),
                      link_mat0=jnp.zeros((3, 3), d.xmat.dtype), snaps=snaps)

    def measure(q0: jax.Array, carry: _Carry) -> Measure:
        d = carry.data
        return Measure(
            q0=q0, q_final=d.qpos[scene.target_qadr],
            link_pos0=carry.link_pos0, link_mat0=carry.link_mat0, link_pos=d.xpos[tb],
            link_mat=d.xmat[tb], first_body=carry.first_body, first_step=carry.first_step,
            start_dist=carry.start_dist, settle_vel=carry.settle_vel, unstable=carry.unstable,
        )

    # The scan runs over a vmapped step (lax.scan(vmap(step))), not vmap(lax.scan(step)):
    # every leaf of the initial carry is batched by vmap(init), so the step is batched in one
    # tracing pass. Under vmap(scan), JAX re-batches the body until the carry's batched-ness
    # settles (three passes for this carry, seen with cProfile): tracing took 3.1 s instead of
    # 2.1 s on 7221 (CPU). Both forms give bitwise-equal Outcomes (checked on 7221 and 8877).
    batched_step = jax.vmap(step, in_axes=(0, (None, 0)))  # t shared, ctrl per trial

    def simulate(qpos0: jax.Array, ctrl: jax.Array, q0: jax.Array
                 ) -> tuple[Measure, Snapshots | None]:
        if snap_steps and not all(0 <= s < ctrl.shape[1] - 1 for s in snap_steps):
            raise ValueError(f"snapshot steps {snap_steps} must lie in [0, T - 1) for "
                             f"T = {ctrl.shape[1]} steps")
        carry = jax.vmap(init)(qpos0, ctrl[:, 0])
        steps = jnp.arange(ctrl.shape[1], dtype=jnp.int32)
        carry, _ = jax.lax.scan(batched_step, carry, (steps, jnp.swapaxes(ctrl, 0, 1)))
        return jax.vmap(measure)(q0, carry), carry.snaps

    return simulate


def simulation_context(sim: SimConfig):
    """Context to trace ``make_simulate``'s function in (MJX hull kernels per ``sim``).

    Raises:
      ValueError: ``sim.hull_buckets`` < 0.
    """
    if sim.hull_buckets < 0:
        raise ValueError(f"hull_buckets must be >= 0 (0 = MJX's per-hull kernels), got "
                         f"{sim.hull_buckets}")
    return mjx_hulls.shared_hull_kernels(sim.hull_buckets > 0, max(sim.hull_buckets, 1))


def make_rollout_fn(scene: Scene, protocol: Protocol) -> Callable[[Trial], Outcome]:
    """Builds the batched trial function for one scene (the primitive: pull or push).

    The multi-key-frame tasks (rotate, pull then push) are separate programs:
    ``sim/tasks.py: make_task_rollout_fn``.

    Args:
      scene: compiled scene (one object, scale, target joint, mode).
      protocol: preset with sim settings and success rule.

    Returns:
      ``rollout(trials) -> Outcome``, jit-compiled (set-up and scoring vmapped per trial,
      ``lax.scan`` over ``sim.total_steps`` of a vmapped step): every leaf of ``trials`` has
      a leading batch axis ``[B, ...]``; compiles once per batch size.
    """
    sim, rule = protocol.sim, protocol.success
    simulate = make_simulate(scene, sim)
    ti = _target_index(scene) if scene.n_obj_q else None

    def prepare(trial: Trial):
        plan = make_plan(scene, sim, trial)
        return plan, control_sequence(scene, sim, plan), initial_qpos(scene, plan)

    def traced(trials: Trial) -> Outcome:
        with simulation_context(sim):
            plan, ctrl, qpos0 = jax.vmap(prepare)(trials)
            q0 = plan.object_qpos[:, ti] if ti is not None else jnp.zeros(qpos0.shape[0])
            meas, _ = simulate(qpos0, ctrl, q0)
            return jax.vmap(lambda t, p, me: score(scene, sim, rule, t, p, me))(
                trials, plan, meas)

    simulation_context(sim)  # bad settings fail here, not at the first call
    jitted = jax.jit(traced)

    def run(trials: Trial) -> Outcome:
        validate_trials(scene, trials)
        return jitted(trials)

    run.jitted = jitted  # for .lower(...).compile() in benchmarks and compile-count checks
    return run


def validate_trials(scene: Scene, trials: Trial) -> int:
    """Checks a batched Trial's shapes on the host before it reaches jit.

    Args:
      scene: the scene the trials are for.
      trials: batched Trial.

    Returns:
      The batch size B.

    Raises:
      ValueError: a field has the wrong shape; the message names the field, the expected and
        the actual shape.
    """
    b = np.shape(trials.task_sign)
    if len(b) != 1:
        raise ValueError(f"Trial.task_sign must have shape [B], got {b}")
    n = b[0]
    expect = {
        "object_qpos": (trials.object_qpos, (n, scene.n_obj_q)),
        "pose.contact": (trials.pose.contact, (n, 3)),
        "pose.up": (trials.pose.up, (n, 3)),
        "pose.forward": (trials.pose.forward, (n, 3)),
        "pose.move_dir": (trials.pose.move_dir, (n, 3)),
        "valid": (trials.valid, (n,)),
        "camera.K": (trials.camera.K, (n, 3, 3)),
        "camera.world_from_cam": (trials.camera.world_from_cam, (n, 4, 4)),
    }
    for name, (value, shape) in expect.items():
        if tuple(np.shape(value)) != shape:
            raise ValueError(
                f"Trial.{name} has shape {tuple(np.shape(value))}, expected {shape} for scene "
                f"{scene.name} (batch {n}, {scene.n_obj_q} object joints "
                f"{scene.object_joint_names()})"
            )
    return n


def _target_index(scene: Scene) -> int:
    return int(np.nonzero(scene.obj_qadr == scene.target_qadr)[0][0])
