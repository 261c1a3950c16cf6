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
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from crayon_jax.sim import mjx_hulls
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
        con = mjx_hulls.contacts(d)
        body, is_finger = contact_bodies(scene, con.geom)
        k = weld_of_body[body]
        hit = (con.dist < 0) & is_finger & (k >= 0)
        window = (t >= ta) & (t < tm) & ~jnp.any(d.eq_active)
        i = jnp.argmin(jnp.where(hit, con.dist, jnp.inf))
        do = window & jnp.any(hit)
        b = body[i]
        h = scene.hand_body
        row = trial_plan.weld_data(d.xpos[h], d.xmat[h], d.xquat[h], d.xpos[b], d.xmat[b],
                                   d.xquat[b], con.pos[i])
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
        con = mjx_hulls.contacts(d)
        body, _ = contact_bodies(scene, con.geom)
        active = con.dist < 0
        deepest = jnp.argmin(jnp.where(active, con.dist, jnp.inf))
        new = (carry.first_body < 0) & jnp.any(active)
        bad = ~jnp.all(jnp.isfinite(d.qpos)) | jnp.any(jnp.abs(d.qvel) > sim.blowup_vel)
        vel = jnp.max(jnp.abs(d.qvel[obj_dadr])) if scene.n_obj_q else jnp.zeros(())
        # mjx.step runs forward() on the state it was given and integrates afterwards, so the
        # contacts and link pose it returns at t = 0 are those of the initial state: no second
        # forward pipeline (a separate mjx.forward doubled the compiled program).
        first = t == 0
        dist0 = jnp.min(con.dist) if con.dist.shape[0] else jnp.inf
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
