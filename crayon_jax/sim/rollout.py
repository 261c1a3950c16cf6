"""One manipulation trial as a pure function, batched with jit(lax.scan(vmap(mjx.step))).

A trial (PROTOCOL.md §2) is fully described by an open-loop control sequence for the hand's
position servos plus, in suction mode, a weld that is switched on at the first finger contact.
The plan (``sim/plan.py``: ``make_plan``, ``control_sequence``, ``initial_qpos``) is shared
with the native MuJoCo backend (``sim/native.py``), and ``success.score`` turns the
measurements of either backend into an ``Outcome``, so both engines run the same trial and
score it the same way.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from crayon_jax.sim import mjx_patch
from crayon_jax.sim import plan as trial_plan
from crayon_jax.sim.config import Preset, SimConfig
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.success import Measure, score
from crayon_jax.types import Outcome, Trial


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
class StepCarry:
    """What the scan over a trial's steps carries (shapes per trial; batches add ``[B]``).

    Attributes:
      data: MJX state after the last step (``ctrl`` holds that step's servo targets).
      eq_data: the model's equality data ``[neq, 11]``; suction writes a weld's row at attach.
      first_body, first_step: body id and step of the first hand-object contact, -1 until one
        is seen ``[]`` int32.
      unstable: NaN or velocity blow-up seen so far ``[]`` bool.
      settle_vel: max |object joint velocity| at the last settle step ``[]``.
      start_dist: smallest contact signed distance at t = 0 ``[]`` float32 (inf: no contact).
      link_pos0, link_mat0: target link pose at t = 0 ``[3]``, ``[3, 3]``.
      snaps: snapshots (leaves ``[K, ...]``), None in programs built without snapshot steps.
    """

    data: mjx.Data
    eq_data: jax.Array
    first_body: jax.Array
    first_step: jax.Array
    unstable: jax.Array
    settle_vel: jax.Array
    start_dist: jax.Array
    link_pos0: jax.Array
    link_mat0: jax.Array
    snaps: Snapshots | None = None


def weld_rows(scene: Scene) -> np.ndarray:
    """Suction weld (equality) id of each body ``[nbody]`` int32; -1 where a body has none."""
    rows = np.full(scene.mj_model.nbody, -1, dtype=np.int32)
    rows[scene.weld_body] = np.arange(len(scene.weld_body))
    return rows


def attach_suction(scene: Scene, sim: SimConfig, d: mjx.Data, eq_data: jax.Array,
                   t: jax.Array) -> tuple[mjx.Data, jax.Array]:
    """Switches on the suction weld of the deepest finger contact, once, in the attach window.

    The window is the approach and grasp phases (``settle_steps <= t < settle_steps +
    approach_steps + grasp_steps``) while no weld is on yet; the weld row freezes the hand's
    pose relative to the touched body at the contact point (``plan.weld_data``).

    Args:
      scene: suction scene; sim: phase lengths; d: state before step ``t`` (one trial);
      eq_data: equality data ``[neq, 11]``; t: step index ``[]``.

    Returns:
      ``(d, eq_data)`` with the chosen weld active and its row written (unchanged if none).
    """
    ta = sim.settle_steps
    tm = ta + sim.approach_steps + sim.grasp_steps
    con = mjx_patch.contacts(d)
    body, is_finger = contact_bodies(scene, con.geom)
    k = jnp.asarray(weld_rows(scene))[body]
    hit = (con.dist < 0) & is_finger & (k >= 0)
    window = (t >= ta) & (t < tm) & ~jnp.any(d.eq_active)
    i = jnp.argmin(jnp.where(hit, con.dist, jnp.inf))
    do = window & jnp.any(hit)
    b = body[i]
    h = scene.hand_body
    row = trial_plan.weld_data(d.xpos[h], d.xmat[h], d.xquat[h], d.xpos[b], d.xmat[b],
                               d.xquat[b], con.pos[i])
    eq_data = eq_data.at[k[i]].set(jnp.where(do, row, eq_data[k[i]]))
    eq_active = d.eq_active.at[k[i]].set(d.eq_active[k[i]] | do)
    return d.replace(eq_active=eq_active), eq_data


def first_contact(body: jax.Array, dist: jax.Array, first_body: jax.Array,
                  first_step: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Records the first step with a penetrating contact and the body of its deepest one.

    Args:
      body: object body id per contact ``[ncon]``; dist: signed distance per contact ``[ncon]``
        (< 0: penetrating); first_body, first_step: recorded so far ``[]`` (-1: none yet);
      t: this step's index ``[]``.

    Returns:
      ``(first_body, first_step)``, unchanged once set or while no contact penetrates.
    """
    active = dist < 0
    deepest = jnp.argmin(jnp.where(active, dist, jnp.inf))
    new = (first_body < 0) & jnp.any(active)
    return jnp.where(new, body[deepest], first_body), jnp.where(new, t, first_step)


def blown_up(qpos: jax.Array, qvel: jax.Array, max_vel: float) -> jax.Array:
    """True if ``qpos [nq]`` has a NaN/inf or any ``|qvel [nv]|`` exceeds ``max_vel`` ``[]``."""
    return ~jnp.all(jnp.isfinite(qpos)) | jnp.any(jnp.abs(qvel) > max_vel)


def record_snapshots(snaps: Snapshots, snap_at: jax.Array, t: jax.Array, q: jax.Array,
                     unstable: jax.Array, link_pos: jax.Array, link_mat: jax.Array
                     ) -> Snapshots:
    """Writes step ``t``'s values into the snapshot slots they belong to (one trial).

    The state after step s has its joint values in step s's ``qpos``, but its link pose in step
    s + 1's ``xpos`` (``mjx.step`` runs forward() on the state it was given, then integrates):
    so ``q`` and ``unstable`` go to slot j when ``t == snap_at[j]``, the link pose when
    ``t == snap_at[j] + 1``.

    Args:
      snaps: leaves ``[K, ...]``; snap_at: snapshot steps ``[K]`` int32; t: step index ``[]``;
      q: target joint value after step t ``[]``; unstable: blow-up seen up to step t ``[]``;
      link_pos, link_mat: target link pose at step t's forward() ``[3]``, ``[3, 3]``.

    Returns:
      the updated Snapshots.
    """
    def sel(when, value, old):
        return jnp.where(when.reshape((-1,) + (1,) * (old.ndim - 1)), value, old)

    now, after = t == snap_at, t == snap_at + 1
    return snaps.replace(
        q=sel(now, q, snaps.q),
        unstable=sel(now, unstable, snaps.unstable),
        link_pos=sel(after, link_pos, snaps.link_pos),
        link_mat=sel(after, link_mat, snaps.link_mat),
    )


def init_carry(scene: Scene, qpos0: jax.Array, u0: jax.Array, n_snaps: int = 0) -> StepCarry:
    """The carry before step 0 of one trial.

    Args:
      scene: compiled scene; qpos0: initial state ``[nq]``; u0: first servo targets ``[nu]``;
      n_snaps: number K of snapshot steps (0: no Snapshots carried).

    Returns:
      StepCarry with nothing recorded yet (first contact -1, start_dist inf, zero snapshots).
    """
    m = scene.mjx_model
    d = mjx.make_data(m)
    d = d.replace(qpos=qpos0, ctrl=u0)
    k = n_snaps
    snaps = None if not k else Snapshots(
        q=jnp.zeros(k, d.qpos.dtype), link_pos=jnp.zeros((k, 3), d.xpos.dtype),
        link_mat=jnp.zeros((k, 3, 3), d.xmat.dtype), unstable=jnp.zeros(k, bool))
    return StepCarry(data=d, eq_data=m.eq_data, first_body=jnp.array(-1, jnp.int32),
                     first_step=jnp.array(-1, jnp.int32), unstable=jnp.array(False),
                     settle_vel=jnp.zeros(()), start_dist=jnp.array(jnp.inf, jnp.float32),
                     link_pos0=jnp.zeros(3, d.xpos.dtype),
                     link_mat0=jnp.zeros((3, 3), d.xmat.dtype), snaps=snaps)


def sim_step(scene: Scene, sim: SimConfig, snap_at: jax.Array, carry: StepCarry,
             xs: tuple[jax.Array, jax.Array]) -> tuple[StepCarry, None]:
    """One step of one trial, the scan body: servo targets, suction attach, ``mjx.step``, then
    the bookkeeping (first contact, blow-up, settle velocity, t = 0 values, snapshots).

    Args:
      scene, sim: as ``make_simulate``; snap_at: snapshot steps ``[K]`` int32 (used only when
        ``carry.snaps`` is set); carry: state before the step; xs: ``(t [], ctrl [nu])``.

    Returns:
      ``(carry after the step, None)``.
    """
    t, u = xs
    carry = carry.replace(data=carry.data.replace(ctrl=u))
    model = scene.mjx_model
    if scene.suction:
        d, eq_data = attach_suction(scene, sim, carry.data, carry.eq_data, t)
        carry = carry.replace(data=d, eq_data=eq_data)
        model = model.replace(eq_data=eq_data)
    d = mjx.step(model, carry.data)
    con = mjx_patch.contacts(d)
    body, _ = contact_bodies(scene, con.geom)
    first_body, first_step = first_contact(body, con.dist, carry.first_body, carry.first_step,
                                           t)
    bad = blown_up(d.qpos, d.qvel, sim.blowup_vel)
    obj_dadr = jnp.asarray(scene.obj_dadr)
    vel = jnp.max(jnp.abs(d.qvel[obj_dadr])) if scene.n_obj_q else jnp.zeros(())
    # mjx.step runs forward() on the state it was given and integrates afterwards, so the
    # contacts and link pose it returns at t = 0 are those of the initial state: no second
    # forward pipeline (a separate mjx.forward doubled the compiled program).
    first = t == 0
    dist0 = jnp.min(con.dist) if con.dist.shape[0] else jnp.inf
    tb = scene.target_body
    snaps = carry.snaps
    if snaps is not None:
        snaps = record_snapshots(snaps, snap_at, t, d.qpos[scene.target_qadr],
                                 carry.unstable | bad, d.xpos[tb], d.xmat[tb])
    return carry.replace(
        data=d,
        first_body=first_body,
        first_step=first_step,
        unstable=carry.unstable | bad,
        settle_vel=jnp.where(t == sim.settle_steps - 1, vel, carry.settle_vel),
        start_dist=jnp.where(first, dist0, carry.start_dist),
        link_pos0=jnp.where(first, d.xpos[tb], carry.link_pos0),
        link_mat0=jnp.where(first, d.xmat[tb], carry.link_mat0),
        snaps=snaps,
    ), None


def collect_measure(scene: Scene, q0: jax.Array, carry: StepCarry) -> Measure:
    """The Measure of one trial from its final carry; ``q0 []`` is the target joint's start."""
    d = carry.data
    tb = scene.target_body
    return Measure(
        q0=q0, q_final=d.qpos[scene.target_qadr],
        link_pos0=carry.link_pos0, link_mat0=carry.link_mat0, link_pos=d.xpos[tb],
        link_mat=d.xmat[tb], first_body=carry.first_body, first_step=carry.first_step,
        start_dist=carry.start_dist, settle_vel=carry.settle_vel, unstable=carry.unstable,
    )


def check_snap_steps(snap_steps: tuple[int, ...], n_steps: int) -> None:
    """Raises ValueError unless every snapshot step lies in ``[0, n_steps - 1)`` (a snapshot's
    link pose is read one step later, ``record_snapshots``)."""
    if snap_steps and not all(0 <= s < n_steps - 1 for s in snap_steps):
        raise ValueError(f"snapshot steps {snap_steps} must lie in [0, T - 1) for "
                         f"T = {n_steps} steps")


def simulate(scene: Scene, sim: SimConfig, snap_steps: tuple[int, ...], qpos0: jax.Array,
             ctrl: jax.Array, q0: jax.Array) -> tuple[Measure, Snapshots | None]:
    """Runs a batch of trials of one scene: ``lax.scan`` of a vmapped ``sim_step``.

    Trace it under ``simulation_context(sim)`` (the hull kernels are chosen at trace time).

    Args:
      scene, sim: as ``make_simulate``; snap_steps: static snapshot steps (may be empty);
      qpos0: initial states ``[B, nq]``; ctrl: servo targets ``[B, T, nu]``; q0: the target
        joint's initial value the Measure reports ``[B]``.

    Returns:
      ``(Measure [B], Snapshots [B, K, ...] or None)``.

    Raises:
      ValueError: a snapshot step outside ``[0, T - 1)``.
    """
    check_snap_steps(snap_steps, ctrl.shape[1])
    snap_at = jnp.asarray(snap_steps, jnp.int32)
    # The scan runs over a vmapped step (lax.scan(vmap(step))), not vmap(lax.scan(step)):
    # every leaf of the initial carry is batched by vmap(init), so the step is batched in one
    # tracing pass. Under vmap(scan), JAX re-batches the body until the carry's batched-ness
    # settles (three passes for this carry, seen with cProfile): tracing took 3.1 s instead of
    # 2.1 s on 7221 (CPU). Both forms give bitwise-equal Outcomes (checked on 7221 and 8877).
    batched_step = jax.vmap(functools.partial(sim_step, scene, sim, snap_at),
                            in_axes=(0, (None, 0)))  # t shared, ctrl per trial
    carry = jax.vmap(lambda q, u: init_carry(scene, q, u, len(snap_steps)))(qpos0, ctrl[:, 0])
    steps = jnp.arange(ctrl.shape[1], dtype=jnp.int32)
    carry, _ = jax.lax.scan(batched_step, carry, (steps, jnp.swapaxes(ctrl, 0, 1)))
    return jax.vmap(functools.partial(collect_measure, scene))(q0, carry), carry.snaps


def make_simulate(scene: Scene, sim: SimConfig, snap_steps: tuple[int, ...] = ()
                  ) -> Callable[[jax.Array, jax.Array, jax.Array],
                                tuple[Measure, Snapshots | None]]:
    """Binds ``simulate`` to a scene: the traced MJX simulation every trial program shares.

    Call the returned function inside a traced function that is entered under
    ``simulation_context(sim)`` (the hull kernels are chosen at trace time).

    Args:
      scene: compiled scene.
      sim: settings (timing, suction attach window, tolerances).
      snap_steps: static step indices after which the target joint state is recorded
        (empty: no snapshot is carried, so the primitive program holds no extra state).

    Returns:
      ``simulate(qpos0 [B, nq], ctrl [B, T, nu], q0 [B]) -> (Measure, Snapshots | None)``
      (see ``simulate``); Snapshots have leaves ``[B, K, ...]``.
    """
    return functools.partial(simulate, scene, sim, tuple(snap_steps))


def simulation_context(sim: SimConfig):
    """Context to trace ``make_simulate``'s function in (MJX hull kernels per ``sim``).

    Raises:
      ValueError: ``sim.hull_buckets`` < 0.
    """
    if sim.hull_buckets < 0:
        raise ValueError(f"hull_buckets must be >= 0 (0 = MJX's per-hull kernels), got "
                         f"{sim.hull_buckets}")
    return mjx_patch.shared_hull_kernels(sim.hull_buckets > 0, max(sim.hull_buckets, 1),
                                         line_contacts=sim.mjx_line_contacts)


@dataclasses.dataclass(frozen=True, eq=False)  # identity hash: a Scene holds arrays
class CompiledRollout:
    """A scene's batched trial program: ``program(trials)`` checks shapes on the host, then runs
    the jitted function (compiled at the first call per batch size).

    Attributes:
      scene: the scene it simulates.
      jitted: the ``jax.jit`` function (``program.jitted.lower(trials).compile()`` compiles
        ahead of time, e.g. in worker threads; compile-count checks read it too).
      validate: ``validate(scene, trials)``, the host-side shape check (raises ValueError).
    """

    scene: Scene
    jitted: Callable
    validate: Callable

    def __call__(self, trials):
        self.validate(self.scene, trials)
        return self.jitted(trials)


def make_rollout_fn(scene: Scene, protocol: Preset) -> CompiledRollout:
    """Builds the batched trial function for one scene (the primitive: pull or push).

    The multi-key-frame tasks (rotate, pull then push) are separate programs:
    ``sim/tasks.py: make_task_rollout_fn``.

    Args:
      scene: compiled scene (one object, scale, target joint, mode).
      protocol: preset with sim settings and success rule.

    Returns:
      ``rollout(trials) -> Outcome``, a ``CompiledRollout`` (set-up and scoring vmapped per
      trial, ``lax.scan`` over ``sim.total_steps`` of a vmapped step): every leaf of
      ``trials`` has a leading batch axis ``[B, ...]``; compiles once per batch size.
    """
    sim, rule = protocol.sim, protocol.success
    simulate = make_simulate(scene, sim)
    ti = trial_plan.target_index(scene) if scene.n_obj_q else None

    def prepare(trial: Trial):
        plan = trial_plan.make_plan(scene, sim, trial)
        return (plan, trial_plan.control_sequence(scene, sim, plan),
                trial_plan.initial_qpos(scene, plan))

    def traced(trials: Trial) -> Outcome:
        with simulation_context(sim):
            plan, ctrl, qpos0 = jax.vmap(prepare)(trials)
            q0 = plan.object_qpos[:, ti] if ti is not None else jnp.zeros(qpos0.shape[0])
            meas, _ = simulate(qpos0, ctrl, q0)
            return jax.vmap(lambda t, p, me: score(scene, sim, rule, t, p, me))(
                trials, plan, meas)

    simulation_context(sim)  # bad settings fail here, not at the first call
    return CompiledRollout(scene=scene, jitted=jax.jit(traced), validate=trial_plan.validate_trials)
