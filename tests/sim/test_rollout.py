"""Batched MJX trials: agreement with native MuJoCo, protocol success, bad input, compile once."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sim_helpers import N, _compile, take

from crayon_jax.constants import REASON_ID, REASONS
from crayon_jax.sim import config, fixtures, native, rollout, samplers
from crayon_jax.sim import scene as scene_lib


def _reasons(out):
    return [REASONS[int(r)] for r in np.asarray(out.reason)]


# Agreement bounds per scene: (final joint position tolerance in m or rad, minimum fraction of
# trials within it and with the same reason code). Drawer and door: 5e-3 (about 2.5% of a
# 0.2 rad door swing) on every trial; the engines differ in float32 vs float64 and solver
# details. Lid: the pull lifts the lid on an arc while the hand moves straight, so the grip
# slips, and where it slips is sensitive to round-off: measured differences reach 0.074 rad on
# a 0.16 rad lift, and 1 trial in 12 ended with another failure code; hence 0.08 and 11/12.
_TOL = {"drawer": (5e-3, 1.0), "door": (5e-3, 1.0), "lid": (0.08, 11 / 12)}


@pytest.mark.parametrize("name", ["drawer", "door", "lid"])
def test_mjx_matches_native_mujoco(grasp_scenes, gt_results, name):
    """The same trials stepped by mujoco.mj_step agree with the MJX rollout (see _TOL)."""
    c = grasp_scenes[name]
    trials, mjx_out = gt_results[name]
    idx = np.arange(12)
    nat = native.make_native_rollout_fn(c.scene, config.get_preset("strict"))(take(trials, idx))
    mjx_sub = take(mjx_out, idx)
    tol, frac = _TOL[name]
    close = np.abs(np.asarray(nat.joint_delta) - np.asarray(mjx_sub.joint_delta)) <= tol
    same = np.asarray(nat.reason) == np.asarray(mjx_sub.reason)
    assert close.mean() >= frac, (nat.joint_delta, mjx_sub.joint_delta)
    assert same.mean() >= frac, (_reasons(nat), _reasons(mjx_sub))
    assert (np.asarray(nat.success) == np.asarray(mjx_sub.success)).mean() >= frac
    np.testing.assert_array_equal(nat.first_contact_body, mjx_sub.first_contact_body)


def test_ground_truth_policy_strict_success(gt_results):
    """GT policy: strict success >= 0.95 over 3 x 96 = 288 randomised trials (seeded)."""
    succ = np.concatenate([np.asarray(out.success) for _, out in gt_results.values()])
    assert succ.shape[0] >= 256
    reasons = {}
    for k, (_, out) in gt_results.items():
        reasons[k] = {r: _reasons(out).count(r) for r in set(_reasons(out))}
    assert succ.mean() >= 0.95, reasons


def test_random_policy_fails(grasp_scenes):
    succ = []
    for i, c in enumerate(grasp_scenes.values()):
        trials = samplers.batch(samplers.random_trial, jax.random.PRNGKey(200 + i), N, c.scene,
                                c.fixture.collision_geoms, task="mixed")
        out = c.fn(trials)
        succ.append(np.asarray(out.success))
    rate = np.concatenate(succ).mean()
    assert rate <= 0.2


def test_second_call_does_not_recompile(grasp_scenes, gt_results):
    c = grasp_scenes["drawer"]
    trials, _ = gt_results["drawer"]
    before = c.fn.jitted._cache_size()
    shifted = trials.replace(object_qpos=trials.object_qpos * 0.5)
    c.fn(shifted)
    assert c.fn.jitted._cache_size() == before == 1


def test_suction_opens_flat_drawer():
    """Suction mode: a contact-activated weld opens a drawer with no handle."""
    c = _compile("cabinet", "drawer_slide", suction=True, handles=False)
    trials = samplers.batch(samplers.suction_trial, jax.random.PRNGKey(5), 8, c.scene,
                            c.fixture.handles["drawer_slide"], task="pull")
    out = c.fn(trials)
    assert float(out.success.mean()) >= 0.875, _reasons(out)
    assert np.all(np.asarray(out.joint_delta) > 0.05)
    # and the weld engaged on the drawer, i.e. a real contact came first
    np.testing.assert_array_equal(out.first_contact_body, c.scene.target_body)
    nat = native.make_native_rollout_fn(c.scene, config.get_preset("strict"))(take(trials,
                                                                                 [0, 1, 2]))
    np.testing.assert_allclose(nat.joint_delta, out.joint_delta[:3], atol=2e-3)


def test_bad_inputs_get_reason_codes(grasp_scenes, gt_results):
    """NaN pose, degenerate rotation, hand inside the object: reason codes, batch survives."""
    c = grasp_scenes["drawer"]
    trials, good = gt_results["drawer"]
    pose = trials.pose
    contact = pose.contact.at[0].set(jnp.nan)
    up = pose.up.at[1].set(pose.forward[1])  # y parallel to z
    # hand origin placed inside the drawer's front panel (x = -0.32 - q, z = 0.295): the palm
    # starts in collision with the target link
    inside = jnp.array([-0.32 - trials.object_qpos[2, 0], 0.0, 0.295])
    contact = contact.at[2].set(inside + 0.15 * pose.up[2])
    bad = trials.replace(pose=pose.replace(contact=contact, up=up))
    out = c.fn(bad)
    r = _reasons(out)
    assert r[0] == "unparsed" and r[1] == "unparsed"
    assert r[2] == "start_in_collision"
    np.testing.assert_array_equal(out.success[3:], good.success[3:])
    assert np.all(np.isfinite(np.asarray(out.joint_delta)))


def test_wrong_shapes_raise_clear_error(grasp_scenes, gt_results):
    c = grasp_scenes["drawer"]
    trials, _ = gt_results["drawer"]
    bad = trials.replace(object_qpos=trials.object_qpos[:, :1])
    with pytest.raises(ValueError, match="object_qpos"):
        c.fn(bad)


def test_unknown_joint_and_preset_raise():
    fx = fixtures.make_fixture("cabinet")
    with pytest.raises(KeyError, match="movable joints"):
        scene_lib.build_scene(fx.spec, "drawer_slid", collision_geoms=fx.collision_geoms)
    with pytest.raises(KeyError, match="did you mean 'strict'"):
        config.get_preset("strikt")
    with pytest.raises(KeyError, match="known fixtures"):
        fixtures.make_fixture("fridge")


def test_preset_with_sim_replaces_only_the_named_sim_fields():
    base = config.get_preset("strict_clear")
    p = base.with_sim(hull_buckets=0, iterations=8)
    assert (p.sim.hull_buckets, p.sim.iterations) == (0, 8)
    assert p.sim.pre_clearance == base.sim.pre_clearance == 0.08  # the rest is the preset's
    assert p.name == "strict_clear" and p.success is base.success
    assert base.sim.hull_buckets == 1 and base.sim.iterations == 4  # the preset is untouched


def test_reason_codes_are_the_protocol_list():
    """constants.REASONS is PROTOCOL.md §3's list, in its order (ids are stored in shards)."""
    import re
    from pathlib import Path

    protocol = Path(__file__).resolve().parents[3] / "shared" / "PROTOCOL.md"
    if not protocol.is_file():
        pytest.skip(f"{protocol} not found")
    text = " ".join(protocol.read_text().split())
    listed = text.split("exactly one reason code:", 1)[1].split(".", 1)[0]
    assert tuple(re.findall(r"`([a-z_]+)`", listed)) == REASONS
    assert [REASON_ID[r] for r in REASONS] == list(range(len(REASONS)))


def test_native_rollout_path_equals_step_loop(grasp_scenes, gt_results):
    """mujoco.rollout + contact sensors measure exactly what the mj_step loop measures."""
    c = grasp_scenes["door"]
    trials, _ = gt_results["door"]
    sub = take(trials, np.arange(16))
    proto = config.get_preset("strict")
    a = native.make_native_rollout_fn(c.scene, proto, mode="rollout")(sub)
    b = native.make_native_rollout_fn(c.scene, proto, mode="step")(sub)
    np.testing.assert_array_equal(a.reason, b.reason)
    np.testing.assert_array_equal(a.first_contact_body, b.first_contact_body)
    np.testing.assert_array_equal(a.first_contact_step, b.first_contact_step)
    np.testing.assert_allclose(a.joint_delta, b.joint_delta, atol=1e-9)
    with pytest.raises(ValueError, match="suction needs mode='step'"):
        sc = fixtures.make_fixture("cabinet").make_scene("drawer_slide", suction=True)
        native.make_native_rollout_fn(sc, proto, mode="rollout")


def test_native_padding_rows_are_not_simulated(grasp_scenes, gt_results, monkeypatch):
    """A batch padded to a fixed size (valid False) simulates only its real rows, and those
    come out bit for bit as when every row is simulated."""
    from crayon_jax.padded import pad_trials

    c = grasp_scenes["door"]
    trials, _ = gt_results["door"]
    padded = pad_trials(take(trials, np.arange(5)), 8)
    simulated = []
    real = native._measure_all
    monkeypatch.setattr(native, "_measure_all", lambda *a, **k: simulated.append(
        len(a[4])) or real(*a, **k))
    fn = native.make_native_rollout_fn(c.scene, config.get_preset("strict"), mode="rollout")
    a = fn(padded)
    b = fn(padded.replace(valid=np.ones(8, bool)))
    assert simulated == [5, 8]
    for name in ("reason", "joint_delta", "touched_disp", "disp_cos", "first_contact_step",
                 "start_in_collision"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_array_equal(x[:5], y[:5], err_msg=name)
    assert np.asarray(a.valid).tolist() == [True] * 5 + [False] * 3


def test_pre_clearance_starts_fingertips_at_the_stated_distance():
    from crayon_jax.sim.plan import make_plan

    sc = fixtures.make_fixture("cabinet").make_scene("drawer_slide")
    trial = samplers.gt_trial(jax.random.PRNGKey(0), sc, fixtures.make_fixture("cabinet").handles[
        "drawer_slide"], 1.0)
    z = np.asarray(trial.pose.up) / np.linalg.norm(trial.pose.up)
    p = np.asarray(trial.pose.contact)
    proto = config.get_preset("strict_clear").sim
    plan = make_plan(sc, proto, trial)
    # hand origin -> fingertips is tip_offset along z, so the tips start 0.08 m before P
    np.testing.assert_allclose(np.asarray(plan.pre) + sc.tip_offset * z, p - 0.08 * z,
                               atol=1e-5)
    default = make_plan(sc, config.get_preset("strict").sim, trial)
    np.testing.assert_allclose(np.asarray(default.pre), p - 0.15 * z, atol=1e-5)
    assert 0.1 < sc.tip_offset < 0.15  # Panda hand at scale 1.2 (~0.126 m)


# The scan body's pieces (sim/rollout.py), each on hand-worked values.


def test_first_contact_records_the_deepest_penetration_once():
    body = jnp.array([3, 5, 7])
    fb, fs = jnp.array(-1, jnp.int32), jnp.array(-1, jnp.int32)
    # no contact penetrates (dist >= 0): nothing recorded
    fb, fs = rollout.first_contact(body, jnp.array([0.01, 0.0, 0.2]), fb, fs, jnp.array(4))
    assert (int(fb), int(fs)) == (-1, -1)
    # contacts 1 and 2 penetrate; 2 is deeper (-0.005 < -0.002): body 7 at step 6
    fb, fs = rollout.first_contact(body, jnp.array([0.01, -0.002, -0.005]), fb, fs,
                                   jnp.array(6))
    assert (int(fb), int(fs)) == (7, 6)
    # a later, deeper contact on body 3 does not overwrite the first one
    fb, fs = rollout.first_contact(body, jnp.array([-0.1, 0.0, 0.0]), fb, fs, jnp.array(9))
    assert (int(fb), int(fs)) == (7, 6)


def test_record_snapshots_takes_q_at_the_step_and_the_link_pose_one_step_later():
    # snapshots after steps 2 and 5; K = 2 slots, zero-initialised
    snap_at = jnp.array([2, 5], jnp.int32)
    snaps = rollout.Snapshots(q=jnp.zeros(2), link_pos=jnp.zeros((2, 3)),
                              link_mat=jnp.zeros((2, 3, 3)), unstable=jnp.zeros(2, bool))
    for t in range(8):
        # step t reports q = 10 t, link position (t, t, t), link matrix t I; unstable from t = 5
        snaps = rollout.record_snapshots(snaps, snap_at, jnp.array(t), jnp.array(10.0 * t),
                                         jnp.array(t >= 5), jnp.full(3, float(t)),
                                         t * jnp.eye(3))
    np.testing.assert_array_equal(snaps.q, [20.0, 50.0])  # q of steps 2 and 5
    np.testing.assert_array_equal(snaps.unstable, [False, True])
    np.testing.assert_array_equal(snaps.link_pos, [[3.0] * 3, [6.0] * 3])  # steps 3 and 6
    np.testing.assert_array_equal(snaps.link_mat, [3 * np.eye(3), 6 * np.eye(3)])


def test_blown_up_flags_nan_or_fast_joints():
    qpos, qvel = jnp.zeros(3), jnp.array([1.0, -2.0])
    assert not bool(rollout.blown_up(qpos, qvel, 2.0))  # |-2| is not above the bound 2
    assert bool(rollout.blown_up(qpos, qvel, 1.5))
    assert bool(rollout.blown_up(qpos.at[1].set(jnp.nan), qvel, 2.0))
    assert bool(rollout.blown_up(qpos.at[0].set(jnp.inf), qvel, 2.0))


def test_snapshot_steps_must_leave_a_step_for_the_link_pose():
    rollout.check_snap_steps((0, 8), 10)
    rollout.check_snap_steps((), 1)
    for bad in ((9,), (-1,), (3, 10)):
        with pytest.raises(ValueError, match="snapshot steps"):
            rollout.check_snap_steps(bad, 10)


def test_weld_rows_map_each_welded_body_to_its_equality():
    fx = fixtures.make_fixture("cabinet")
    sc = fx.make_scene("drawer_slide", suction=True)
    rows = rollout.weld_rows(sc)
    assert rows.shape == (sc.mj_model.nbody,) and rows.dtype == np.int32
    assert len(sc.weld_body) > 0
    np.testing.assert_array_equal(rows[sc.weld_body], np.arange(len(sc.weld_body)))
    assert np.all(np.delete(rows, sc.weld_body) == -1)
    # each weld row is an equality whose second body is the welded object body
    for k, b in enumerate(sc.weld_body):
        assert sc.mj_model.eq_obj2id[k] == b or sc.mj_model.eq_obj1id[k] == b
