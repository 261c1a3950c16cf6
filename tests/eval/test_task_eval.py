"""Closed-loop long-horizon task (two key-frames) on fixture handle grasps (native, CPU)."""

import json
import os

import jax
import numpy as np
import pytest

from crayon_jax.constants import REASON_ID
from crayon_jax.eval import harness, task_eval, trialset
from crayon_jax.eval import policies as pol
from crayon_jax.sim import config, fixtures, native, samplers, task_gt


def _handle_group(index, fixture, joint, n, seed):
    """A trial-set group of the fixture's handle GT pulls (pulled straight back, z . M ~ -1)."""
    fx = fixtures.make_fixture(fixture)
    sc = fx.make_scene(joint)
    tr = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(seed), n, sc, fx.handles[joint],
                        task="pull")
    return trialset.Group(index=index, object_id=fixture, category="StorageFurniture",
                          joint=joint, split="test_seen", source="fixtures", scale=sc.scale,
                          trials=jax.tree_util.tree_map(np.asarray, tr),
                          robust_frac=np.ones(n), view=np.arange(n))


@pytest.fixture(scope="module")
def task_swept(tmp_path_factory):
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("the key-frames are rendered: needs libEGL (.ci/setup installs it)")
    # one hinge group (a drawer's re-grasp is covered by tests/sim/test_tasks.py, slow)
    groups = task_eval.held_groups([_handle_group(0, "cabinet", "door_hinge", 6, 1)])
    out = tmp_path_factory.mktemp("task_eval")
    pols = {p: pol.make_policy(p) for p in ("oracle", "random")}
    # fixture boxes have no mesh hulls to search key-frame 2 on: the carried GT grasp
    with pytest.raises(ValueError, match="no mesh hulls"):
        task_eval.run(groups, pols, level="d", preset="strict", out_dir=out, progress=False)
    n = task_eval.run(groups, pols, level="d", preset="strict", out_dir=out, progress=False,
                      second="carried")
    return groups, pols, out, n


def test_every_trial_gets_both_stages_and_oracle_beats_random(task_swept):
    groups, pols, out, n = task_swept
    assert n == sum(g.n > 0 for g in groups) * len(pols) == 2
    assert [g.n for g in groups] == [6]  # none pushes with the fingertips
    recs = task_eval.load_records(out)
    rows = {(r["policy"], r["split"]): r for r in task_eval.summarize(recs)}
    total = sum(g.n for g in groups)
    for p in pols:
        got = sum(r["trials"] for (q, _), r in rows.items() if q == p)
        assert got == total  # nothing dropped
    oracle = sum(r["success"] for (q, _), r in rows.items() if q == "oracle")
    rand = sum(r["success"] for (q, _), r in rows.items() if q == "random")
    # GT prompts at both key-frames: the fixtures' handles pull and push back
    assert oracle >= 0.8 * total and rand <= 0.2 * total, (oracle, rand, total)
    for r in recs:
        st = np.asarray(r["stage_success"], bool)
        np.testing.assert_array_equal(np.asarray(r["success"], bool), st.all(1))
        # a failed stage has a reason, a passed one "ok"
        assert np.all((np.asarray(r["stage_reason"]) == REASON_ID["ok"]) == st)
    # a rerun finds every record and runs nothing
    assert task_eval.run(groups, pols, level="d", preset="strict", out_dir=out,
                         progress=False, second="carried") == 0
    assert "| oracle | d | carried |" in task_eval.markdown(task_eval.summarize(recs))
    # the task GT ran once per group (the oracle's record is it) and every record carries it
    gt = task_eval.gt_path(out, "d", groups[0].index, "carried")
    assert gt.is_file()
    ok = [r["gt_success"] for r in recs]
    assert ok[0] == ok[1] == next(r["success"] for r in recs if r["policy"] == "oracle")
    with pytest.raises(ValueError, match="count='most'"):
        task_eval.summarize(recs, count="most")
    with pytest.raises(ValueError, match="second='nearest'"):
        task_eval.run(groups, pols, level="d", preset="strict", out_dir=out, second="nearest")


def test_second_key_frame_is_the_gt_grasp_where_the_part_is(task_swept):
    """The oracle's second key-frame is the GT grasp carried to the boundary state; the
    boundary state of the full run equals that of the placeholder run."""
    groups, _, out, _ = task_swept
    g = next(g for g in groups if g.n)
    scene = harness.scene_of(g, None)
    proto = config.get_preset("strict")
    run = native.make_native_task_rollout_fn(scene, proto, task_eval.TASK)
    rec = next(r for r in task_eval.load_records(out)
               if r["policy"] == "oracle" and r["group"] == g.index)
    delta = np.asarray(task_gt.boundary_delta(run, g.trials))
    np.testing.assert_allclose(rec["boundary_delta"], delta, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rec["joint_delta"])[:, 0], delta, atol=1e-6)
    # stage 2 reverses stage 1 where both succeeded
    dq = np.asarray(rec["joint_delta"])
    ok = np.asarray(rec["success"], bool)
    sign = np.asarray(g.trials.task_sign)
    assert np.all(dq[ok, 0] * sign[ok] > 0) and np.all(dq[ok, 1] * sign[ok] < 0)


def test_rotate_closed_loop_oracle_recovers_the_hinge_turn(task_swept, tmp_path):
    """Rotate in closed loop on the door group: the oracle's two answered poses (GT grasp,
    and it carried through the GT turn to the rendered key-frame 2) give back the hinge's
    turn (axis, pivot line, angle) and open the door; random answers do not."""
    groups, pols, _, _ = task_swept
    n = task_eval.run(groups, pols, level="d", preset="strict", out_dir=tmp_path,
                      progress=False, task="rotate")
    assert n == 2
    recs = {r["policy"]: r for r in task_eval.load_records(tmp_path)}
    assert {r["task"] for r in recs.values()} == {"rotate"}
    o = recs["oracle"]
    assert np.asarray(o["stage_success"]).shape == (6, 1)
    np.testing.assert_array_less(o["axis_err_deg"], 0.5)
    np.testing.assert_array_less(np.abs(o["angle_err"]), 0.01)
    np.testing.assert_array_less(o["pivot_err"], 0.005)
    rows = {r["policy"]: r for r in task_eval.summarize(list(recs.values()))}
    assert rows["oracle"]["success"] >= 5 and rows["random"]["success"] <= 1, rows
    assert rows["oracle"]["stage2_rate"] is None  # one stage
    assert "| rotate | test_seen | oracle | d | carried | 6 |" in task_eval.markdown(
        list(rows.values()))


def test_key_frame_2_out_of_view_is_recorded_and_not_counted():
    """A key-frame 2 GT contact outside the camera image cannot be prompted: in_view says so,
    _second_view puts key-frame 1's GT pose there as a placeholder, summarize leaves the trial
    out and reports it."""
    g = _handle_group(0, "cabinet", "door_hinge", 3, 1)
    t = g.trials
    assert task_eval.in_view(g, t.pose).all()
    far = t.pose.replace(contact=np.asarray(t.pose.contact) + np.array([[0, 0, 0], [0, 0, 0],
                                                                         [50.0, 0, 0]]))
    np.testing.assert_array_equal(task_eval.in_view(g, far), [True, True, False])
    # rows pick each pose's camera: the same cameras in another order give the same answer
    np.testing.assert_array_equal(task_eval.in_view(g, far, rows=[0, 1, 2]), [True, True, False])
    g2, ok = task_eval._second_view(g, np.asarray(t.object_qpos), far, -np.asarray(t.task_sign))
    np.testing.assert_array_equal(ok, [True, True, False])
    np.testing.assert_array_equal(g2.trials.pose.contact[2], np.asarray(t.pose.contact)[2])
    np.testing.assert_array_equal(g2.trials.pose.contact[:2], np.asarray(far.contact)[:2])
    rec = dict(policy="oracle", level="d", split="test_seen", task="rotate", second="carried",
               success=[True, False, False], stage_success=[[True], [False], [False]],
               stage_reason=[[REASON_ID["ok"]], [REASON_ID["no_motion"]],
                             [REASON_ID["no_motion"]]], kf2_in_view=[True, True, False])
    (row,) = task_eval.summarize([rec])
    assert row["trials"] == 2 and row["success"] == 1 and row["excluded_kf2_out_of_view"] == 1
    assert row["reasons"] == {"no_motion": 1}
    assert "1 key-frame 2 out of view" in task_eval.markdown([row])


def test_only_trials_whose_task_gt_succeeds_count_by_default(tmp_path):
    """summarize(count="feasible") leaves out trials whose task GT fails (a lid that falls
    on when let go has no GT key-frames that do the task) and says how many; count="all"
    scores them. A record written before the group's GT gets it from task_gt/ when read."""
    ok, no = REASON_ID["ok"], REASON_ID["wrong_direction"]
    base = dict(level="d", split="test_unseen", task=task_eval.TASK, second="search-16",
                group=3)
    gt = dict(success=[True, True, False, False], kf2_in_view=[True, False, True, True])
    rec = dict(base, policy="geometric", success=[True, False, False, True],
               stage_success=[[True, True], [True, False], [True, False], [True, True]],
               stage_reason=[[ok, ok], [ok, no], [ok, no], [ok, ok]],
               kf2_in_view=[True, True, True, False])
    path = task_eval.record_path(tmp_path, "geometric", "d", 3, "search-16")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(rec))
    (row,) = task_eval.summarize(task_eval.load_records(tmp_path))
    assert row["trials"] == 3 and row["excluded_gt_failed"] == 0  # no GT yet: all count
    g = task_eval.gt_path(tmp_path, "d", 3, "search-16")
    g.parent.mkdir(parents=True)
    g.write_text(json.dumps(gt))
    recs = task_eval.load_records(tmp_path)
    assert recs[0]["gt_success"] == [True, False, False, False]  # GT success, in view
    (row,) = task_eval.summarize(recs)
    assert (row["trials"], row["success"], row["excluded_gt_failed"]) == (1, 1, 3)
    assert "(not counted: 3 whose task GT fails)" in task_eval.markdown([row])
    (row,) = task_eval.summarize(recs, count="all")
    assert (row["trials"], row["success"], row["excluded_kf2_out_of_view"]) == (3, 1, 1)
    assert row["reasons"] == {"wrong_direction": 2}


def test_command_checks_its_inputs_first(tmp_path, capsys):
    from experiments import task_eval as cmd

    with pytest.raises(SystemExit) as e:
        cmd.main(["--trialset-dir", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "not a built trial set" in capsys.readouterr().err
    (tmp_path / "ts").mkdir()
    (tmp_path / "ts" / "config.json").write_text("{}")
    with pytest.raises(SystemExit) as e:
        cmd.main(["--trialset-dir", str(tmp_path / "ts"), "--policy", "orcale",
                  "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "did you mean 'oracle'" in capsys.readouterr().err


def test_margin_counts_only_trials_whose_task_gt_clears_it():
    """``summarize(margin=0.5, min_delta=0.03)``: the bar is 0.045 on every stage. Of four
    trials whose GT succeeds on three, the GT of trial 1 moves stage 1 only 0.04 and trial 3's
    GT fails: two trials count (one of them a success of the policy), two are left out."""
    rec = dict(task="pull_regrasp_push", policy="p", level="d", split="test_seen",
               second="search-16", success=[True, True, False, True],
               stage_success=[[True, True], [True, True], [True, False], [True, True]],
               stage_reason=[[0, 0], [0, 0], [0, 6], [0, 0]],
               gt_success=[True, True, True, False],
               gt_joint_delta=[[0.1, -0.1], [0.04, -0.1], [0.1, -0.05], [0.1, -0.1]])
    (plain,) = task_eval.summarize([rec])
    (robust,) = task_eval.summarize([rec], margin=0.5, min_delta=0.03)
    assert (plain["trials"], plain["success"], plain["excluded_gt_failed"]) == (3, 2, 1)
    assert (robust["trials"], robust["success"], robust["excluded_gt_failed"]) == (2, 1, 2)
    assert "less than 0.5 of it" in task_eval.markdown([robust])
    with pytest.raises(ValueError, match="min_delta"):
        task_eval.summarize([rec], margin=0.5)


def test_report_only_rescores_the_records_without_running(debug_trialset, tmp_path, capsys):
    """``eval-tasks --report-only``: no policy or simulator; a folder without records fails
    with one line, one with a record gives its table, ``--margin`` applied."""
    from experiments import task_eval as cmd

    root, _ = debug_trialset
    g = task_eval.held_groups(trialset.load(root))[0]
    args = ["--trialset-dir", str(root), "--policy", "vla:runs/nowhere", "--second", "carried",
            "--report-only", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as e:
        cmd.main(args)
    assert e.value.code == 2 and "holds no pull_regrasp_push records" in capsys.readouterr().err
    rec = dict(policy="vla:runs/nowhere", level="d", preset="strict_clear",
               task="pull_regrasp_push", second="carried", group=g.index, object=g.object_id,
               category=g.category, joint=g.joint, split=g.split, success=[True, False],
               stage_success=[[True, True], [True, False]], stage_reason=[[0, 0], [0, 6]],
               gt_success=[True, True], gt_joint_delta=[[0.1, -0.1], [0.1, -0.04]])
    path = task_eval.record_path(tmp_path, rec["policy"], "d", g.index, "carried")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(rec))
    (row,) = cmd.main(args)["rows"]
    assert (row["trials"], row["success"]) == (2, 1)
    (row,) = cmd.main(args + ["--margin", "1.0"])["rows"]  # bar 0.06: trial 2's stage 2 short
    assert (row["trials"], row["success"], row["margin"]) == (1, 1, 1.0)


def test_shards_split_the_groups_and_the_report_tables_them_all(debug_trialset, tmp_path,
                                                                 capsys):
    """``eval-tasks --shard I/N``: each shard runs only its groups (index % N == I; one shard
    may have none) and writes no table; ``--report-only`` without ``--shard`` tables every
    trial of all of them; a sharded ``--report-only`` and a malformed shard fail in one line."""
    from experiments import task_eval as cmd

    root, _ = debug_trialset
    hinges = [g for g in trialset.load(root) if "hinge" in g.joint and g.n]  # rotate's groups
    assert sorted(g.index % 3 for g in hinges) == [0, 2]  # shard 1/3 gets none
    args = ["--trialset-dir", str(root), "--policy", "random", "--task", "rotate",
            "--preset", "strict", "--count", "all", "--out", str(tmp_path)]
    for i in (0, 1, 2):
        assert cmd.main(args + ["--shard", f"{i}/3"])["rows"] == []
        groups = {r["group"] for r in task_eval.load_records(tmp_path)}
        assert groups == {g.index for g in hinges if g.index % 3 <= i}
    assert "write the table with --report-only" in capsys.readouterr().out
    assert not list(tmp_path.glob("rows_*.json"))
    (row,) = cmd.main(args + ["--report-only"])["rows"]
    assert row["trials"] == sum(g.n for g in hinges)
    for bad in (["--report-only", "--shard", "0/2"], ["--shard", "2/2"]):
        with pytest.raises(SystemExit) as e:
            cmd.main(args + bad)
        assert e.value.code == 2 and "--shard" in capsys.readouterr().err
