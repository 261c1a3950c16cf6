"""Rotate and pull_push task programs: controls, GT key-frames, scoring, MJX vs native."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from sim_helpers import take

from crayon_jax.constants import REASON_ID, REASONS
from crayon_jax.sim import config, fixtures, hand, native, samplers, task_gt, tasks
from crayon_jax.sim import plan as trial_plan
from crayon_jax.types import Outcome, Pose

PROTO = config.get_preset("strict")
SIM = PROTO.sim
TM = SIM.settle_steps + SIM.approach_steps + SIM.grasp_steps  # first step of the move phase


@functools.cache
def _scene(fixture, joint):
    fx = fixtures.make_fixture(fixture)
    return fx, fx.make_scene(joint)


@functools.cache
def _trials(fixture, joint, n, seed, kind):
    fx, sc = _scene(fixture, joint)
    return sc, samplers.batch(samplers.gt_trial, jax.random.PRNGKey(seed), n, sc,
                              fx.handles[joint], task=kind)


@functools.cache
def _first_delta(fixture, joint, n, seed, kind):
    """The joint change of ``_trials`` up to pull_regrasp_push's stage boundary."""
    sc, trials = _trials(fixture, joint, n, seed, kind)
    run = native.make_native_task_rollout_fn(sc, PROTO, "pull_regrasp_push")
    return np.asarray(task_gt.boundary_delta(run, trials))


@functools.cache
def _gt(fixture, joint, task, n, seed, kind):
    sc, trials = _trials(fixture, joint, n, seed, kind)
    first = (_first_delta(fixture, joint, n, seed, kind) if task == "pull_regrasp_push"
             else None)
    return sc, task_gt.task_trials(sc, SIM, trials, task, first)


def _reasons(codes):
    return [REASONS[int(r)] for r in np.asarray(codes).ravel()]


def test_chord_hand_worked():
    # P = (1, 0, 0) turned 90 deg about z through the origin lands on (0, 1, 0)
    d = tasks.chord(jnp.array([1.0, 0, 0]), jnp.array([0, 0, 1.0]), jnp.zeros(3),
                    jnp.array(np.pi / 2))
    np.testing.assert_allclose(d, [-1.0, 1.0, 0.0], atol=1e-6)
    # P = (2, 0, 0) turned 180 deg about a z axis through (1, 0, 0) lands on (0, 0, 0);
    # an axis of any length is normalised
    d = tasks.chord(jnp.array([2.0, 0, 0]), jnp.array([0, 0, 3.0]), jnp.array([1.0, 0, 0]),
                    jnp.array(np.pi))
    np.testing.assert_allclose(d, [-2.0, 0.0, 0.0], atol=1e-6)


def test_rotate_controls_turn_the_hand_rigidly_about_the_axis():
    """Before the move phase the controls are the primitive's with no move; at the end the
    hand origin is R (grasp - pivot) + pivot and its hinge targets give R rot."""
    sc, tt = _gt("cabinet", "door_hinge", "rotate", 4, 0, "mixed")
    t1 = take(tt, [1])
    one = jax.tree_util.tree_map(lambda x: x[0], t1)
    (plan,), ctrl, qpos0 = tasks.prepare(sc, SIM, "rotate", one)
    prim = trial_plan.control_sequence(sc, SIM, plan.replace(move=jnp.zeros(3)))
    assert ctrl.shape == (SIM.total_steps, sc.mj_model.nu) == prim.shape
    np.testing.assert_array_equal(ctrl[:TM + 1], prim[:TM + 1])
    rk = one.rotation
    r = mujoco_rot(np.asarray(rk.axis, np.float64), float(rk.angle))
    pos_end = r @ (np.asarray(plan.grasp) - np.asarray(rk.pivot)) + np.asarray(rk.pivot)
    np.testing.assert_allclose(ctrl[-1, sc.hand_act[:3]], pos_end, atol=1e-5)
    rot_end = hand.rot_from_euler(ctrl[-1, sc.hand_act[3:]])
    np.testing.assert_allclose(rot_end, r @ np.asarray(plan.rot), atol=1e-5)
    # the hinge targets change smoothly (no +-2 pi wrap): the largest step is the turn's rate
    assert float(jnp.max(jnp.abs(jnp.diff(ctrl[:, sc.hand_act[3:]], axis=0)))) < 0.02
    # scored direction: the chord of P, here the door's opening or closing tangent
    d = tasks.chord(plan.contact, rk.axis, rk.pivot, rk.angle)
    np.testing.assert_allclose(plan.move_dir, d / jnp.linalg.norm(d), atol=1e-6)
    np.testing.assert_array_equal(qpos0, trial_plan.initial_qpos(sc, plan))


def mujoco_rot(axis, angle):
    """Rotation matrix by MuJoCo's own axis-angle quaternion (an independent reference)."""
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), angle)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def test_pull_push_controls_append_a_move_and_hold():
    sc, tt = _gt("cabinet", "drawer_slide", "pull_push", 2, 0, "pull")
    one = jax.tree_util.tree_map(lambda x: x[0], tt)
    (first, second), ctrl, _ = tasks.prepare(sc, SIM, "pull_push", one)
    assert ctrl.shape[0] == tasks.total_steps(SIM, "pull_push") == SIM.total_steps + 140
    np.testing.assert_array_equal(ctrl[:SIM.total_steps], trial_plan.control_sequence(sc, SIM,
                                                                                   first))
    # drawer: M = -x (opening) then +x (closing), 0.15 m each: the hand ends at the grasp
    np.testing.assert_allclose(first.move, [-0.15, 0, 0], atol=1e-6)
    np.testing.assert_allclose(second.move, [0.15, 0, 0], atol=1e-6)
    np.testing.assert_allclose(ctrl[-1, sc.hand_act[:3]], first.grasp, atol=1e-6)
    assert tasks.snap_steps(SIM, "pull_push") == (SIM.total_steps - 1,)
    assert tasks.snap_steps(SIM, "rotate") == ()


DOOR_REGRASP = ("cabinet", "door_hinge", "pull_regrasp_push", 32, 11, "pull")


def test_regrasp_controls_let_go_back_off_and_grasp_again():
    """pull_regrasp_push: the primitive's controls, then release (fingers open), retreat by
    the approach length along -z1, transit to the second pre-contact point with the second
    rotation, approach, close and move along M2."""
    sc, tt = _gt(*DOOR_REGRASP)  # shared with the GT tests below (one boundary run)
    one = jax.tree_util.tree_map(lambda x: x[0], tt)
    (first, second), ctrl, _ = tasks.prepare(sc, SIM, "pull_regrasp_push", one)
    t1 = SIM.total_steps
    assert ctrl.shape[0] == tasks.total_steps(SIM, "pull_regrasp_push") == t1 + 400
    np.testing.assert_array_equal(ctrl[:t1], trial_plan.control_sequence(sc, SIM, first))
    pos, fing = ctrl[:, sc.hand_act[:3]], ctrl[:, sc.finger_act[0]]
    g, a, m = SIM.grasp_steps, SIM.approach_steps, SIM.move_steps
    end1 = first.grasp + first.move
    np.testing.assert_allclose(pos[t1 + g - 1], end1, atol=1e-6)  # still while letting go
    assert float(fing[t1 - 1]) == 0.0
    np.testing.assert_allclose(fing[t1 + g - 1], sc.finger_open, rtol=1e-6)
    # each ramp ends on the first step of the next phase
    np.testing.assert_allclose(pos[t1 + g + a], end1 + first.pre - first.grasp, atol=1e-6)
    assert tasks.snap_steps(SIM, "pull_regrasp_push") == (t1 + g + a,)  # hand backed off
    k = t1 + g + a + m  # end of the transit
    np.testing.assert_allclose(pos[k], second.pre, atol=1e-6)
    np.testing.assert_allclose(hand.rot_from_euler(ctrl[k, sc.hand_act[3:]]), second.rot,
                               atol=1e-5)
    np.testing.assert_allclose(pos[k + a], second.grasp, atol=1e-6)
    np.testing.assert_allclose(pos[-1], second.grasp + second.move, atol=1e-6)
    assert float(fing[-1]) == 0.0
    # no jump in any target: the largest per-step change of the hinge targets is small
    assert float(jnp.max(jnp.abs(jnp.diff(ctrl[:, sc.hand_act[3:]], axis=0)))) < 0.05


def test_gt_regrasp_pose_is_the_grasp_carried_by_the_part():
    """Door about +z: P2 is P turned by the boundary's dq about the hinge line, z and y turn
    with it, M2 is the closing tangent at P2; drawer: P2 = P shifted along the slide. The
    boundary state does not depend on the second key-frame (GT or placeholder)."""
    sc, tt = _gt(*DOOR_REGRASP)
    dq = _first_delta("cabinet", "door_hinge", *DOOR_REGRASP[3:])
    pivot = np.asarray(task_gt.task_trials(sc, SIM, tt.trial, "rotate").rotation.pivot)
    for i in range(3):
        r = mujoco_rot(np.array([0, 0, 1.0]), float(dq[i]))
        p = np.asarray(tt.trial.pose.contact[i])
        np.testing.assert_allclose(tt.second.contact[i], r @ (p - pivot[i]) + pivot[i],
                                   atol=1e-5)
        np.testing.assert_allclose(tt.second.up[i], r @ np.asarray(tt.trial.pose.up[i]),
                                   atol=1e-5)
        radial = np.asarray(tt.second.contact[i]) - pivot[i]
        want = -np.cross([0, 0, 1.0], radial)
        want[2] = 0
        np.testing.assert_allclose(tt.second.move_dir[i], want / np.linalg.norm(want),
                                   atol=1e-5)
    sc, tt = _gt("cabinet", "drawer_slide", "pull_regrasp_push", 3, 0, "pull")
    dq = _first_delta("cabinet", "drawer_slide", 3, 0, "pull")
    shift = np.asarray(tt.second.contact - tt.trial.pose.contact)
    # the drawer opens along -x (M = -x): P2 = P - dq x, same gripper frame, M2 = +x
    np.testing.assert_allclose(shift, -dq[:, None] * np.array([[1.0, 0, 0]]), atol=1e-5)
    np.testing.assert_allclose(tt.second.forward, tt.trial.pose.forward, atol=1e-6)
    np.testing.assert_allclose(tt.second.move_dir, np.tile([1.0, 0, 0], (3, 1)), atol=1e-6)
    again = native.make_native_task_rollout_fn(sc, PROTO, "pull_regrasp_push")(tt)
    np.testing.assert_allclose(again.stages.joint_delta[:, 0], dq, atol=1e-9)
    with pytest.raises(ValueError, match="first_delta"):
        task_gt.task_trials(sc, SIM, tt.trial, "pull_regrasp_push")


@pytest.mark.slow
def test_gt_rotation_is_the_hinge_in_the_task_sign():
    """Door hinge about +z: axis (0, 0, 1), pivot on the hinge line (native MuJoCo's anchor),
    angle +-0.4 rad, or 0.8 of the room left to the limit when that is less."""
    fx, sc = _scene("cabinet", "door_hinge")
    tr = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(1), 4, sc,
                        fx.handles["door_hinge"], task="mixed")
    hi = float(sc.target_range[1])
    ti = int(np.nonzero(sc.obj_qadr == sc.target_qadr)[0][0])
    # signs +, -, +, - (mixed); range [0, pi/2]. Rooms: pull at 0.1 -> pi/2 - 0.1 = 1.47
    # (angle 0.4); push at 1.0 -> 1.0 (-0.4); pull 0.1 rad below the upper limit -> 0.1
    # (0.8 * 0.1 = 0.08); push at 0.25 -> 0.25 (-0.2)
    np.testing.assert_array_equal(tr.task_sign, [1, -1, 1, -1])
    tr = tr.replace(object_qpos=tr.object_qpos.at[:, ti].set(
        jnp.array([0.1, 1.0, hi - 0.1, 0.25])))
    rk = jax.jit(jax.vmap(lambda t: task_gt.rotate_keyframe(sc, t)))(tr)
    np.testing.assert_allclose(rk.axis, np.tile([0, 0, 1.0], (4, 1)), atol=1e-6)
    np.testing.assert_allclose(rk.angle, [0.4, -0.4, 0.08, -0.2], atol=1e-6)
    d = mujoco.MjData(sc.mj_model)
    mujoco.mj_kinematics(sc.mj_model, d)
    jid = int(np.nonzero(sc.mj_model.jnt_qposadr == sc.target_qadr)[0][0])
    off = np.asarray(rk.pivot) - d.xanchor[jid]
    np.testing.assert_allclose(off[:, :2], 0.0, atol=1e-6)  # same vertical line
    with pytest.raises(ValueError, match="revolute"):
        _, drawer = _scene("cabinet", "drawer_slide")
        task_gt.rotate_keyframe(drawer, jax.tree_util.tree_map(lambda x: x[0], tr))


@pytest.mark.slow
def test_gt_push_dir_reverses_the_joint():
    _, tt = _gt("cabinet", "drawer_slide", "pull_push", 3, 0, "pull")
    np.testing.assert_allclose(tt.push_dir, np.tile([1.0, 0, 0], (3, 1)), atol=1e-6)
    sc, tt = _gt("cabinet", "door_hinge", "pull_push", 3, 0, "pull")
    rk = task_gt.task_trials(sc, SIM, tt.trial, "rotate").rotation
    p1 = tt.trial.pose.contact + 0.15 * tt.trial.pose.move_dir
    radial = np.array(p1 - rk.pivot)
    radial[:, 2] = 0
    # tangent of the arc through P' (perpendicular to the radius and the axis), closing (-z x r)
    want = -np.cross([0, 0, 1.0], radial)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    np.testing.assert_allclose(tt.push_dir, want, atol=1e-5)


def _stage(success, reason):
    z = jnp.zeros(())
    return Outcome(success=jnp.array(success), reason=jnp.array(REASON_ID[reason], jnp.int32),
                   joint_delta=z, joint_init=z, touched_disp=jnp.zeros(3), disp_cos=z,
                   first_contact_body=jnp.array(1), first_contact_step=jnp.array(3),
                   start_in_collision=jnp.array(False), unstable=jnp.array(False),
                   settled=jnp.array(True), valid=jnp.array(True))


def test_held_grasp_hand_worked():
    """unit(z) . M <= 0.5 holds: behind the part (z = M) no, pulled back (z = -M) or
    sideways yes; z need not be unit; cos 0.49 kept, 0.51 not."""
    z = np.array([[0, 0, 2], [0, 0, -1], [1, 0, 0], [1, 1, 0],
                  [0.49, np.sqrt(1 - 0.49 ** 2), 0], [0.51, np.sqrt(1 - 0.51 ** 2), 0]])
    m = np.array([[0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]], float)
    pose = Pose(contact=np.zeros((6, 3)), up=z, forward=np.zeros((6, 3)), move_dir=m)
    np.testing.assert_array_equal(task_gt.held_grasp(pose),
                                  [False, True, True, False, True, False])
    np.testing.assert_array_equal(task_gt.held_grasp(pose, max_cos=1.0), [True] * 6)


def test_clears_margin_hand_worked():
    """Robust task GT: success and every stage's |dq| >= (1 + margin) * min_delta. With
    min_delta 0.03 and margin 0.5 the bar is 0.045: a pull_push of (0.05, -0.046) clears it,
    (0.05, -0.040) does not (stage 2 short), a failed task never does; margin 0 keeps every
    success whose stages reach 0.03 (not (0.05, 0.02), which fails the threshold)."""
    import types

    dq = np.array([[0.05, -0.046], [0.05, -0.040], [0.09, -0.09], [0.05, 0.02]])
    succ = np.array([True, True, False, True])
    out = types.SimpleNamespace(success=succ, stages=types.SimpleNamespace(joint_delta=dq))
    np.testing.assert_array_equal(task_gt.clears_margin(out, 0.03, 0.5),
                                  [True, False, False, False])
    np.testing.assert_array_equal(task_gt.clears_margin(out, 0.03, 0.0),
                                  [True, True, False, False])
    with pytest.raises(ValueError, match="margin"):
        task_gt.clears_margin(out, 0.03, -0.1)


def test_combine_stages_reports_the_first_failure():
    ok, bad1, bad2 = _stage(True, "ok"), _stage(False, "no_motion"), _stage(False,
                                                                           "wrong_direction")
    out = tasks.combine_stages([ok, ok])
    assert bool(out.success) and int(out.failed_stage) == -1 and int(out.reason) == 0
    out = tasks.combine_stages([ok, bad2])
    assert not bool(out.success) and int(out.failed_stage) == 1
    assert _reasons(out.reason) == ["wrong_direction"]
    out = tasks.combine_stages([bad1, bad2])
    assert int(out.failed_stage) == 0 and _reasons(out.reason) == ["no_motion"]
    assert _reasons(out.stages.reason) == ["no_motion", "wrong_direction"]


def test_unknown_task_and_bad_shapes_raise():
    with pytest.raises(ValueError, match="did you mean 'rotate'"):
        tasks.check_task("rotat")
    sc, tt = _gt("cabinet", "door_hinge", "rotate", 2, 0, "mixed")
    fn = native.make_native_task_rollout_fn(sc, PROTO, "rotate")
    with pytest.raises(ValueError, match="rotation.angle"):
        fn(tt.replace(rotation=tt.rotation.replace(angle=tt.rotation.angle[:, None])))


@pytest.mark.parametrize("fixture,joint,task,kind", [
    pytest.param("cabinet", "door_hinge", "rotate", "mixed", marks=pytest.mark.slow),
    pytest.param("chest", "lid_hinge", "rotate", "mixed", marks=pytest.mark.slow),
    ("cabinet", "drawer_slide", "pull_push", "pull"),
    pytest.param("cabinet", "door_hinge", "pull_push", "pull", marks=pytest.mark.slow),
    ("cabinet", "door_hinge", "pull_regrasp_push", "pull"),
    pytest.param("cabinet", "drawer_slide", "pull_regrasp_push", "pull",
                 marks=pytest.mark.slow)])
def test_native_gt_task_success(fixture, joint, task, kind):
    """GT key-frames on handle grasps: strict task success >= 0.9 of 32 trials (native)."""
    sc, tt = _gt(fixture, joint, task, 32, 11, kind)
    out = native.make_native_task_rollout_fn(sc, PROTO, task)(tt)
    assert out.stages.success.shape == (32, tasks.N_STAGES[task])
    assert float(np.mean(out.success)) >= 0.9, _reasons(out.stages.reason)
    sign = np.asarray(tt.trial.task_sign)[:, None] * (1.0 if task == "rotate" else
                                                       np.array([[1.0, -1.0]]))
    ok = np.asarray(out.success)
    assert np.all(np.asarray(out.stages.joint_delta)[ok] * sign[ok] > 0.03)


def test_native_bad_key_frames_are_unparsed():
    sc, tt = _gt("cabinet", "drawer_slide", "pull_push", 3, 0, "pull")
    bad = tt.replace(push_dir=tt.push_dir.at[0].set(jnp.nan).at[1].set(0.0))
    out = native.make_native_task_rollout_fn(sc, PROTO, "pull_push")(bad)
    assert _reasons(out.stages.reason[:2]) == ["unparsed"] * 4
    assert bool(out.success[2])
    sc, tt = _gt("cabinet", "door_hinge", "rotate", 2, 0, "mixed")
    bad = tt.replace(rotation=tt.rotation.replace(axis=tt.rotation.axis.at[0].set(0.0)))
    out = native.make_native_task_rollout_fn(sc, PROTO, "rotate")(bad)
    assert _reasons(out.reason) == ["unparsed", "ok"]
    sc, tt = _gt("cabinet", "drawer_slide", "pull_regrasp_push", 3, 0, "pull")
    bad = tt.replace(second=tt.second.replace(up=tt.second.up.at[0].set(jnp.nan)))
    out = native.make_native_task_rollout_fn(sc, PROTO, "pull_regrasp_push")(bad)
    assert _reasons(out.stages.reason[0]) == ["unparsed"] * 2 and bool(out.success[1])


def _agree(nat, mjx_out, tol):
    s_n, s_m = np.asarray(nat.success), np.asarray(mjx_out.success)
    dq = np.abs(np.asarray(nat.stages.joint_delta) - np.asarray(mjx_out.stages.joint_delta))
    return (s_n == s_m), np.all(np.asarray(nat.stages.reason)
                                == np.asarray(mjx_out.stages.reason), axis=1), dq <= tol


@pytest.mark.slow
@pytest.mark.parametrize("fixture,joint,task,kind", [
    ("cabinet", "door_hinge", "rotate", "mixed"),
    ("cabinet", "drawer_slide", "pull_push", "pull"),
    ("cabinet", "door_hinge", "pull_regrasp_push", "pull")])
def test_mjx_task_matches_native(fixture, joint, task, kind):
    """The same 16 GT task trials on MJX and native MuJoCo: success and every stage's reason
    agree on all; dq within 5e-3 (the primitive's fixture bound) on >= 15 of 16 and within
    0.05 on all (measured: door turns of 0.35-0.39 rad, 15 within 3.4e-3, one 0.031 apart,
    both engines scoring it a success); one compile per kind."""
    sc, tt = _gt(fixture, joint, task, 16, 21, kind)
    nat = native.make_native_task_rollout_fn(sc, PROTO, task)(tt)
    fn = tasks.make_task_rollout_fn(sc, PROTO, task)
    out = fn(tt)
    succ, reason, close = _agree(nat, out, 5e-3)
    assert succ.all() and reason.all(), (_reasons(nat.stages.reason),
                                         _reasons(out.stages.reason))
    diff = np.abs(np.asarray(nat.stages.joint_delta) - np.asarray(out.stages.joint_delta))
    assert close.mean() >= 15 / 16 and np.all(diff <= 0.05), np.sort(diff.ravel())
    assert float(np.mean(out.success)) >= 0.9
    fn(tt.replace(trial=tt.trial.replace(object_qpos=tt.trial.object_qpos * 0.5)))
    assert fn.jitted._cache_size() == 1


@pytest.mark.slow
def test_tasks_on_converted_objects_agree(ci_converted):
    """Microwave 7221's door (rotate) and StorageFurniture 40147's drawer (pull_push): surface
    grasps validated by the native primitive (up to 8 per joint; pulls of the drawer are rare,
    9 of 128 candidates on mjcf_assets), GT key-frames, on both engines: success agrees on
    all but at most one trial (the >= 98 % bound is measured on more trials by
    experiments/gt_tasks.py)."""
    from crayon_jax.sim import partnet

    root, _ = ci_converted
    agree, total = 0, 0
    for oid, joint, task, kind in (("7221", "joint_0", "rotate", "mixed"),
                                   ("40147", "joint_1", "pull_push", "pull")):
        asset = partnet.load_asset(root, oid)
        sc = partnet.object_scene(asset, joint)
        smp = partnet.link_surface_samples(sc, n=512)
        cand = partnet.surface_trials(jax.random.PRNGKey(3), sc, smp, 128, task=kind)
        ok = np.nonzero(np.asarray(native.make_native_rollout_fn(sc, PROTO)(cand).success))[0]
        assert len(ok) >= 4, (oid, len(ok))
        tt = task_gt.task_trials(sc, SIM, take(cand, ok[:8]), task)
        nat = native.make_native_task_rollout_fn(sc, PROTO, task)(tt)
        out = tasks.make_task_rollout_fn(sc, PROTO, task)(tt)
        succ, _, _ = _agree(nat, out, 0.02)
        agree, total = agree + int(succ.sum()), total + len(succ)
        assert np.asarray(nat.success).any(), (oid, _reasons(nat.stages.reason))
    assert agree >= total - 1 and total >= 12, (agree, total)


def test_search_second_keeps_the_carried_grasp_or_finds_one_that_pushes_back(ci_converted):
    """task_gt.search_second on microwave 7221's door: the carried grasp where it pushes
    back from the boundary state (found 0), else a surface sample that does (found j > 0,
    rerun here as a primitive: it succeeds), else the carried grasp (found -1)."""
    from crayon_jax.sim import partnet

    root, _ = ci_converted
    sc = partnet.object_scene(partnet.load_asset(root, "7221"), "joint_0")
    smp = partnet.link_surface_samples(sc, n=512)
    prim = native.make_native_rollout_fn(sc, PROTO)
    cand = partnet.surface_trials(jax.random.PRNGKey(3), sc, smp, 64, task="pull")
    ok = np.nonzero(np.asarray(prim(cand).success))[0][:4]
    assert len(ok) >= 3, len(ok)
    first = take(cand, ok)
    run = native.make_native_task_rollout_fn(sc, PROTO, "pull_regrasp_push")
    delta = np.asarray(task_gt.boundary_delta(run, first))
    assert np.all(delta > 0.02), delta  # the door was pulled open
    carried = task_gt.task_trials(sc, SIM, first, "pull_regrasp_push", first_delta=delta).second
    qb = task_gt.boundary_qpos(sc, first.object_qpos, delta)
    back = lambda pose: np.asarray(prim(first.replace(  # noqa: E731
        object_qpos=jnp.asarray(qb), pose=jax.tree_util.tree_map(jnp.asarray, pose),
        task_sign=-first.task_sign)).success)
    second, found = task_gt.search_second(jax.random.PRNGKey(1), sc, smp, prim, first,
                                          carried, delta, 16)
    ok_c = back(carried)
    np.testing.assert_array_equal(found == 0, ok_c)
    np.testing.assert_array_equal(back(second)[found >= 0], True)
    # carried grasps 0.5 m off the part never push: every trial is searched
    off = carried.replace(contact=np.asarray(carried.contact) + [0.0, 0.0, 0.5])
    second, found = task_gt.search_second(jax.random.PRNGKey(1), sc, smp, prim, first,
                                          off, delta, 16)
    assert np.all(found != 0) and np.any(found > 0), found
    s_ok = back(second)
    np.testing.assert_array_equal(s_ok, found > 0)
    np.testing.assert_array_equal(np.asarray(second.contact)[found < 0],
                                  np.asarray(off.contact)[found < 0])
    # a further test (accept) that no pose passes: nothing is found, the carried grasp stays
    second, found = task_gt.search_second(jax.random.PRNGKey(1), sc, smp, prim, first, carried,
                                          delta, 16, accept=lambda p, rows: rows < 0)
    np.testing.assert_array_equal(found, -1)
    np.testing.assert_array_equal(second.contact, np.asarray(carried.contact))


def test_native_task_step_loop_equals_rollout_path():
    """The stage snapshot is the same from mujoco.rollout's states and from the mj_step loop
    (the loop reads the link pose one step later, after forward() of that state)."""
    sc, tt = _gt("cabinet", "drawer_slide", "pull_push", 3, 0, "pull")
    a = native.make_native_task_rollout_fn(sc, PROTO, "pull_push", mode="rollout")(tt)
    b = native.make_native_task_rollout_fn(sc, PROTO, "pull_push", mode="step")(tt)
    np.testing.assert_array_equal(a.stages.reason, b.stages.reason)
    np.testing.assert_allclose(a.stages.joint_delta, b.stages.joint_delta, atol=1e-6)
    # stage 1 ends at the snapshot: exact on both paths
    np.testing.assert_allclose(a.stages.touched_disp[:, 0], b.stages.touched_disp[:, 0],
                               atol=1e-6)
    # stage 2 ends at the rollout's end, whose link pose the loop (like MJX) reads one step
    # early, as the primitive does: measured 3.9e-5 m apart on a drawer still sliding back
    np.testing.assert_allclose(a.stages.touched_disp[:, 1], b.stages.touched_disp[:, 1],
                               atol=2e-4)
    np.testing.assert_allclose(a.stages.joint_init, b.stages.joint_init, atol=1e-6)
