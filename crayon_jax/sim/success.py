"""Scoring: rollout measurements -> Outcome with one reason code (PROTOCOL.md §3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from crayon_jax.constants import REASON_ID
from crayon_jax.sim.config import SimConfig, SuccessConfig
from crayon_jax.types import Outcome, Trial


@struct.dataclass
class Measure:
    """What a backend measured during one trial (shapes per trial).

    Attributes:
      q0, q_final: target joint value at t=0 and at the end ``[]``.
      link_pos0, link_mat0, link_pos, link_mat: target link pose at t=0 and at the end
        (``[3]``, ``[3, 3]``).
      first_body: body id of the first hand-object contact (-1: none) ``[]``.
      first_step: its step index ``[]``.
      start_dist: smallest hand-object signed distance at t=0 ``[]`` (m).
      settle_vel: max |object joint velocity| at the end of the settle phase ``[]``.
      unstable: NaN or velocity blow-up seen ``[]`` bool.
    """

    q0: jax.Array
    q_final: jax.Array
    link_pos0: jax.Array
    link_mat0: jax.Array
    link_pos: jax.Array
    link_mat: jax.Array
    first_body: jax.Array
    first_step: jax.Array
    start_dist: jax.Array
    settle_vel: jax.Array
    unstable: jax.Array


def touched_displacement(contact, link_pos0, link_mat0, link_pos, link_mat):
    """World displacement of the point rigidly attached to the link at ``contact`` at t=0.

    Args:
      contact: P ``[3]``; link poses at t=0 and at the end (``[3]``, ``[3, 3]``).

    Returns:
      displacement ``[3]``.
    """
    local = link_mat0.T @ (contact - link_pos0)
    return link_pos + link_mat @ local - contact


def score(scene, sim: SimConfig, rule: SuccessConfig, trial: Trial, plan, meas: Measure
          ) -> Outcome:
    """Applies the success rule and assigns exactly one reason code.

    Priority: unparsed > unstable > start_in_collision > not_settled > no_contact > wrong_link >
    no_motion > wrong_direction > ok. Checks disabled by the rule are skipped.

    Args:
      scene: the Scene (static ids and joint range).
      sim: settings (tolerances).
      rule: success rule of the preset.
      trial: the trial (unbatched).
      plan: its Plan (sanitized inputs, scored move direction).
      meas: backend measurements.

    Returns:
      Outcome (unbatched).
    """
    dq = meas.q_final - meas.q0
    rng = float(np.diff(scene.target_range)[0])
    moved = (jnp.abs(dq) > rule.min_delta) | (jnp.abs(dq) > rule.min_range_frac * rng)
    sign_ok = (dq * trial.task_sign > 0) if rule.require_sign else jnp.array(True)
    disp = touched_displacement(plan.contact, meas.link_pos0, meas.link_mat0, meas.link_pos,
                                meas.link_mat)
    norm = jnp.linalg.norm(disp)
    cos = jnp.where(norm > 1e-9, disp @ plan.move_dir / jnp.maximum(norm, 1e-9), 0.0)
    start_coll = meas.start_dist < -sim.start_penetration_tol
    settled = meas.settle_vel < sim.settle_vel_tol
    checks = [
        ("unparsed", ~plan.inputs_ok),
        ("unstable", meas.unstable | ~jnp.isfinite(dq)),
    ]
    if rule.abort_on_start_collision:
        checks.append(("start_in_collision", start_coll))
    checks.append(("not_settled", ~settled))
    if rule.require_target_link:
        checks.append(("no_contact", meas.first_body < 0))
        on_target = jnp.any(meas.first_body == jnp.asarray(scene.target_bodies))
        checks.append(("wrong_link", ~on_target))
    checks.append(("no_motion", ~moved))
    checks.append(("wrong_direction", ~sign_ok | ~(cos > rule.min_cos)))
    reason = jnp.array(REASON_ID["ok"], jnp.int32)
    for name, failed in reversed(checks):
        reason = jnp.where(failed, REASON_ID[name], reason)
    return Outcome(
        success=reason == REASON_ID["ok"],
        reason=reason,
        joint_delta=dq,
        joint_init=meas.q0,
        touched_disp=disp,
        disp_cos=cos,
        first_contact_body=meas.first_body,
        first_contact_step=meas.first_step,
        start_in_collision=start_coll,
        unstable=meas.unstable,
        settled=settled,
        valid=jnp.asarray(trial.valid, bool),
    )
