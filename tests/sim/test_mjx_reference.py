"""MJX against reference MuJoCo (STYLE.md §8, MJX's own ``*_test.py`` habit): the same steps
of a real trial stepped by ``mujoco.mj_step`` (float64) and ``mjx.step`` (float32, jitted),
compared field by field after every step under one tolerance."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from crayon_jax.sim import config, fixtures, plan, rollout, samplers

# Fields of the state and of what the step computed from it, compared after every step.
FIELDS = ("qpos", "qvel", "qacc", "xpos", "xquat", "qfrc_actuator", "qfrc_bias", "act")
STEPS = 40  # the settle phase: hand servoing at pre-contact, drawer under gravity
# One tolerance, relative to each field's scale: |mjx - mj| <= TOL * (1 + max |mj|). Float32
# vs float64: a position servo multiplies the float32 rounding of its target (~1e-7 m) by its
# gain, and MJX's 4 solver iterations are not MuJoCo's converged solve: measured worst over 40
# steps 4e-7 (qpos), 7e-5 (qvel), 3.4e-3 (qacc), 5e-4 (qfrc_actuator) of their scale.
TOL = 5e-3


@pytest.mark.slow  # one mjx.step compile, ~1.5 min on 2 busy CPU cores
def test_mjx_step_matches_mj_step_field_by_field():
    fx = fixtures.make_fixture("cabinet")
    scene = fx.make_scene("drawer_slide", scale=1.0)
    sim = config.get_preset("strict").sim
    trial = samplers.gt_trial(jax.random.PRNGKey(3), scene, fx.handles["drawer_slide"], 1.0)
    p = plan.make_plan(scene, sim, trial)
    ctrl = np.asarray(plan.control_sequence(scene, sim, p), np.float64)
    q0 = np.asarray(plan.initial_qpos(scene, p), np.float64)

    m = scene.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    with rollout.simulation_context(sim):
        mx = scene.mjx_model
        dx = mjx.make_data(mx).replace(qpos=jnp.asarray(q0, jnp.float32))
        step = jax.jit(mjx.step)
        worst = dict.fromkeys(FIELDS, 0.0)
        for t in range(STEPS):
            d.ctrl[:] = ctrl[t]
            mujoco.mj_step(m, d)
            dx = step(mx, dx.replace(ctrl=jnp.asarray(ctrl[t], jnp.float32)))
            for f in FIELDS:
                ref, got = np.asarray(getattr(d, f)), np.asarray(getattr(dx, f))
                assert got.shape == ref.shape, (f, got.shape, ref.shape)
                err = float(np.max(np.abs(got - ref), initial=0.0))
                err /= 1.0 + float(np.max(np.abs(ref), initial=0.0))
                worst[f] = max(worst[f], err)
                assert err <= TOL, (f"step {t}: {f} differs by {err:.2e} of its scale", worst)
    assert d.ncon == 0  # the hand has not reached the drawer yet: contact-free dynamics
    assert np.abs(d.qvel).max() > 1e-3  # the state moved (not two frozen states compared)
    print({f: f"{e:.1e}" for f, e in worst.items()})
