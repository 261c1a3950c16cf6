"""Closed-loop eval harness on the fixture trial set (native backend, CPU)."""

import dataclasses
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import constants, geometry
from crayon_jax.eval import harness, report, trialset
from crayon_jax.eval import policies as pol
from crayon_jax.types import Pose

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def debug_set(debug_trialset):
    return debug_trialset


POLICIES = ("oracle", "geometric", "random")


@pytest.fixture(scope="module")
def swept(debug_set, tmp_path_factory):
    root, _ = debug_set
    out = tmp_path_factory.mktemp("sweep")
    groups = trialset.load(root)
    pols = {p: pol.make_policy(p) for p in POLICIES}
    harness.run(groups, pols, levels=("d",), presets=("strict_clear",), out_dir=out, progress=False)
    return groups, pols, out


def test_trialset_is_deterministic_and_resumable(debug_set, tmp_path):
    root, summary = debug_set
    assert summary["trials"] >= 6 and not summary["failed_groups"]
    assert (root / "plan.json").is_file()  # the plan is fixed at the first build
    # Every view gets a status; kept views are the "ok" ones.
    assert summary["view_status"].get("ok", 0) == summary["trials"]
    cfg = trialset.get_config("debug")
    # A rebuild of one group from scratch gives the same stored poses.
    job = trialset.plan_groups(cfg)[0]
    again = trialset.build_group(job, cfg, None, "native")
    with np.load(trialset.group_path(root, 0)) as f:
        np.testing.assert_array_equal(again["pose_world"], f["pose_world"])
        np.testing.assert_array_equal(again["object_qpos"], f["object_qpos"])
    # Another config in the same folder is refused.
    with pytest.raises(ValueError, match=r"another config .*n_perturb: \d+ there, 3 asked"):
        trialset.build(trialset.get_config("debug", n_perturb=3), root, progress=False)


def test_every_trial_gets_one_outcome_and_oracle_beats_random(swept):
    groups, _, out = swept
    recs = harness.load_records(out)
    n_trials = sum(g.n for g in groups)
    by_policy = {}
    for r in recs:
        by_policy.setdefault(str(r["policy"]), []).append(r)
    assert set(by_policy) == set(POLICIES)
    for rs in by_policy.values():
        assert len(rs) == len(groups)  # one record per group
        assert sum(len(r["success_strict_clear"]) for r in rs) == n_trials
        for r in rs:  # one reason per trial, success iff reason ok
            np.testing.assert_array_equal(r["success_strict_clear"], r["reason_strict_clear"] == 0)
    rows = {r["policy"]: r for r in report.table_rows(recs, "strict_clear")}
    # per-category counts add up to the trials requested
    for r in rows.values():
        assert sum(c["n"] for c in r["categories"].values()) == n_trials
    assert rows["oracle"]["seen_pooled"]["rate"] >= 0.95
    assert rows["random"]["seen_pooled"]["rate"] <= 0.15
    # The oracle's records show zero pose error; geometric's are small but not zero.
    orc = np.concatenate([r["contact_err_mm"] for r in by_policy["oracle"]])
    geo = np.concatenate([r["z_err_deg"] for r in by_policy["geometric"]
                          if len(r["z_err_deg"])])
    assert np.nanmax(orc) < 1e-3
    assert 0 < np.nanmedian(geo) < 10
    # One timing line per group that had work; its outcomes add up to the trials run.
    lines = [x for x in harness.read_timings(out) if x["event"] == "group"]
    assert sorted(x["group"] for x in lines) == sorted(g.index for g in groups if g.n)
    assert sum(x["outcomes"] for x in lines) == n_trials * len(POLICIES)
    assert all(set(x["policy_by_row"]) == {"oracle@-", "geometric@d", "random@-"}
               for x in lines)
    # each line carries the process's CPU so far (never decreasing) and its stages' CPU
    own = [x["cpu_self_s"] for x in lines if x["pid"] == lines[0]["pid"]]
    assert own == sorted(own) and own[-1] > 0
    assert all(x["cpu_sim_s"] > 0 and x["cpu_render_s"] > 0 for x in lines)


def test_timing_summary_hand_worked():
    """Two shards at once, then one resumed call: the wall is the union of the processes'
    active intervals ([0, 30] and [100, 110]: 40 s), the idle gap between calls not counted."""
    g = lambda pid, t, n, **cpu: dict(event="group", pid=pid, t=t, outcomes=n, render_s=1.0,
                                      policy_s=2.0, sim_s=0.5, compile_s=3.0, wait_s=0.25,
                                      policy_by_row={"oracle@-": 0.5}, **cpu)
    c = lambda own, kids: dict(cpu_self_s=own, cpu_children_s=kids)
    lines = [dict(event="start", pid=1, t=0.0, **c(2.0, 0.0)),
             g(1, 10.0, 100, **c(7.0, 4.0), cpu_sim_s=1.5), g(1, 20.0, 50, **c(9.0, 6.0)),
             dict(event="start", pid=2, t=5.0, **c(1.0, 0.5)), g(2, 30.0, 30, **c(4.0, 3.5)),
             dict(event="start", pid=1, t=100.0, **c(3.0, 0.0)), g(1, 110.0, 20, **c(3.5, 1.0)),
             dict(event="other", t=1.0)]
    s = harness.timing_summary(lines)
    assert (s["processes"], s["groups"], s["outcomes"]) == (3, 4, 200)
    # CPU from each process's start line to its last: (9 - 2) + (4 - 1) + (3.5 - 3) own,
    # (6 - 0) + (3.5 - 0.5) + (1 - 0) children; stage CPU summed where a line has it
    assert (s["cpu_self_s"], s["cpu_children_s"], s["cpu_sim_s"]) == (10.5, 10.0, 1.5)
    assert s["wall_s"] == 40.0 and s["trials_per_s"] == 5.0
    assert s["startup_s"] == 10.0 + 25.0 + 10.0
    assert (s["render_s"], s["wait_s"], s["policy_by_row"]) == (4.0, 1.0, {"oracle@-": 2.0})
    assert harness.timing_summary([])["trials_per_s"] is None
    # start-ups left out: only pid 1's second group (50) comes after a first group, in [10, 20]
    assert (s["warm_outcomes"], s["warm_wall_s"], s["warm_trials_per_s"]) == (50, 10.0, 5.0)
    one = [dict(event="start", pid=7, t=0.0), g(7, 40.0, 10), g(7, 50.0, 100), g(7, 60.0, 100)]
    s = harness.timing_summary(one)
    assert s["trials_per_s"] == 210 / 60 and s["warm_trials_per_s"] == 200 / 20


def test_unseen_first_keeps_each_splits_order():
    from types import SimpleNamespace as G

    gs = [G(index=i, split=s) for i, s in enumerate(
        ["test_seen", "test_unseen", "test_seen", "test_unseen"])]
    assert [g.index for g in harness.unseen_first(gs)] == [1, 3, 0, 2]


def test_rerun_identical_and_killed_sweep_resumes(swept, tmp_path):
    groups, pols, out = swept
    before = {str(p.relative_to(out)): np.load(p)["reason_strict_clear"]
              for p in out.glob("records/*/*/*.npz")}
    # Kill: a sweep whose geometric policy dies on the second group.
    calls = {"n": 0}

    def dying(view, key):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return pol.geometric(view, key)

    out2 = tmp_path / "sweep2"
    with pytest.raises(KeyboardInterrupt):
        harness.run(groups, {"oracle": pols["oracle"], "geometric": dying}, levels=("d",),
                    presets=("strict_clear",), out_dir=out2, progress=False)
    done = sorted(out2.glob("records/*/*/*.npz"))
    assert 0 < len(done) < 2 * len(groups)
    stats = harness.run(groups, {"oracle": pols["oracle"], "geometric": pols["geometric"]},
                        levels=("d",), presets=("strict_clear",), out_dir=out2, progress=False)
    assert stats.groups_run == len(groups) - 1  # only what was missing
    after = {str(p.relative_to(out2)): np.load(p)["reason_strict_clear"]
             for p in out2.glob("records/*/*/*.npz")}
    assert set(after) == {k for k in before if "random" not in k}
    for k, v in after.items():
        np.testing.assert_array_equal(v, before[k])


def test_pose_from_prediction_reasons_and_lift():
    # A 4x4 depth map at 2 m, object on the left half; camera at the origin looking along +z.
    from crayon_jax.prompts import lift
    from crayon_jax.types import Camera, PosePrediction

    K = np.array([[100.0, 0, 2], [0, 100.0, 2], [0, 0, 1]], np.float32)
    cam = Camera(K=np.stack([K] * 4), world_from_cam=np.stack([np.eye(4, dtype=np.float32)] * 4),
                 height=4, width=4)
    depth = np.full((4, 4, 4), 2.0, np.float32)
    depth[3, 1, 1] = np.inf
    mask = np.zeros((4, 4, 4), bool)
    mask[:, :, :2] = True
    z = np.tile([0, 0, 1.0], (4, 1)).astype(np.float32)
    pred = PosePrediction(contact_px=np.array([[1.5, 1.5], [1.5, 1.5], [1.5, 3.5], [1.5, 1.5]],
                                              np.float32),
                          up=z, forward=np.tile([0, 1.0, 0], (4, 1)), move_dir=-z,
                          ok=np.array([True, False, True, True]),
                          answer_tokens=np.zeros((4, 1), np.int32),
                          bins=np.zeros((4, 9), np.int32))
    pose, reason = lift.pose_from_prediction(pred, depth, mask, cam)
    assert [constants.REASONS[r] for r in reason] == ["ok", "unparsed", "off_object", "no_depth"]
    # pixel centre (1.5, 1.5) is 0.5 px left/up of the principal point (2, 2): x = y = -0.5 / 100
    # * 2 m = -0.01 m, at z = 2 m.
    np.testing.assert_allclose(pose.contact[0], [-0.01, -0.01, 2.0], atol=1e-6)
    assert np.isnan(pose.contact[1:]).all()


def test_perturb_pose_moves_and_tilts_by_the_stated_amounts():
    p = Pose(contact=jnp.zeros(3), up=jnp.array([0.0, 0, 1]), forward=jnp.array([0.0, 1, 0]),
             move_dir=jnp.array([1.0, 0, 0]))
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    q = jax.vmap(lambda k: geometry.perturb_pose(k, p, 0.003, np.radians(3.0)))(keys)
    np.testing.assert_allclose(np.linalg.norm(q.contact, axis=1), 0.003, rtol=1e-5)
    np.testing.assert_allclose(np.degrees(np.arccos(np.clip(q.up[:, 2], -1, 1))), 3.0, atol=1e-3)
    np.testing.assert_allclose(np.sum(q.up * q.forward, 1), 0.0, atol=1e-6)  # still a frame
    np.testing.assert_array_equal(q.move_dir, np.tile([1.0, 0, 0], (64, 1)))


def test_move_in_stroke_plane_uses_the_prior_only_when_consistent():
    from crayon_jax.prompts import lift

    K = np.array([[500.0, 0, 168], [0, 500.0, 168], [0, 0, 1]])
    p = np.array([0.0, 0.0, 5.0])  # on the optical axis
    # a stroke toward +col: the plane holds x and z; the prior (1, 0, 1) lies in it
    m = lift.move_in_stroke_plane(p, np.array([0.0, 10.0]), K, np.array([1.0, 0, 1]))
    np.testing.assert_allclose(m, np.array([1, 0, 1]) / np.sqrt(2), atol=1e-6)
    # a prior pointing away from the stroke end is ignored: M parallel to the image plane
    m = lift.move_in_stroke_plane(p, np.array([0.0, 10.0]), K, np.array([-1.0, 0, 1]))
    np.testing.assert_allclose(m, [1, 0, 0], atol=1e-6)


def test_unknown_names_and_writable_out_fail_cleanly(tmp_path, capsys):
    """``crayon-jax eval`` user errors: exit code 2 and one line (a SystemExit from
    ``_cli.fail``, never another exception's traceback). In this process: seven fresh
    processes cost ~20 s, and tests/test_cli.py checks the no-traceback path in one."""
    from experiments import _cli
    from experiments import cli as crayon

    with pytest.raises(ValueError, match="did you mean 'oracle'"):
        pol.make_policy("oracel")

    def cli(*args):
        try:
            crayon.main(["eval", *args])
            code = 0
        except SystemExit as e:
            code = e.code
        finally:
            _cli.PROG = None
        return subprocess.CompletedProcess(args, code, *capsys.readouterr())

    r = cli("--trialset", "debug", "--policy", "orcle", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "did you mean 'oracle'" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("--split", "unsen", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "--split 'unsen'" in r.stderr
    r = cli("--level", "e", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "--level" in r.stderr
    for bad in ("2/2", "1", "a/b"):
        r = cli("--shard", bad, "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and f"--shard {bad!r}" in r.stderr, r.stderr
    r = cli("--assets", str(tmp_path / "none"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no such folder" in r.stderr
    r = cli("--trialset", "debug", "--policy", f"vla:{tmp_path / 'nockpt'}",
            "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "nockpt: no such folder" in r.stderr
    r = cli("--trialset", "debug", "--policy", "best-of-x:runs/a", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "best-of-N" in r.stderr and "Traceback" not in r.stderr
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = cli("--trialset", "debug", "--out", str(blocker / "x"))  # (a file, not a folder)
    assert r.returncode == 2 and "not writable" in r.stderr


def test_media_grid_and_frame_strip(swept, tmp_path):
    groups, _, out = swept
    n = harness.sample_grid(groups, out, tmp_path / "grid.png", max_groups=2, views=1)
    assert n == 2 * len(POLICIES)  # one row per (group, view), one tile per policy
    assert (tmp_path / "grid.png").stat().st_size > 1000
    g = groups[0]
    strip = harness.trial_frames(g, 0, jax.tree_util.tree_map(lambda x: x[0], g.trials.pose),
                                 "strict_clear", every=115, crop=64)
    assert strip.shape == (64, 3 * 64, 3)  # t = 0, 115, 230
    assert np.abs(strip[:, :64].astype(int) - strip[:, -64:]).sum() > 0  # something moved


def test_auc_hand_worked():
    # positives {0.35, 0.8} vs negatives {0.1, 0.4}: 3 of 4 pairs ranked right
    assert report.auc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1])) == 0.75
    assert report.auc(np.array([1.0, 1.0]), np.array([1, 0])) == 0.5  # a tie counts half
    assert np.isnan(report.auc(np.array([1.0, 2.0]), np.array([1, 1])))


def test_vla_scores_every_liftable_answer(swept):
    from crayon_jax.model import config as mc

    groups, _, out = swept
    model = mc.get_config("tiny").create(jax.random.key(0))
    rows = harness.score_candidates(groups, out, pol.make_vla_scorer(model, batch_size=4),
                                    preset="strict_clear")
    recs = harness.load_records(out)
    finite = sum(int(np.all(np.isfinite(r["pred_pose"]), axis=(1, 2)).sum()) for r in recs)
    assert 0 < len(rows) <= finite
    assert {r["policy"] for r in rows} >= {"oracle", "geometric"}
    assert all(np.isfinite(r["loglik"]) and r["loglik"] <= 0 for r in rows)
    table = report.auc_rows(rows)
    assert sum(t["n"] for t in table if t["column"].endswith("pooled")) == len(rows)


def test_model_policies_text_only_and_best_of_n(swept):
    """text-only feeds the clean render (same answers as the VLA on a view whose prompted
    image is replaced by the render); best-of-1 is greedy; best-of-N answers every trial."""
    import dataclasses

    from crayon_jax.model import config as mc

    groups, _, _ = swept
    g = next(g for g in groups if g.n)
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, None), g), "d")
    model = mc.get_config("tiny").create(jax.random.key(0))  # its answers read the image
    load = lambda d: model  # noqa: E731
    key = jax.random.key(0)
    vla = pol.make_policy("vla:x", load_model=load, batch_size=4)
    white = dataclasses.replace(view, image=np.full_like(view.image, 255))  # "prompted" image
    a_text = pol.make_policy("text-only:x", load_model=load, batch_size=4)(white, key)
    a_clean = vla(dataclasses.replace(white, image=view.rgb), key)
    a_white = vla(white, key)
    np.testing.assert_array_equal(a_text.contact_px, a_clean.contact_px)
    np.testing.assert_array_equal(a_text.reason, a_clean.reason)
    assert not np.array_equal(a_white.contact_px, a_clean.contact_px)  # the image mattered
    a_vla = vla(view, key)
    b1 = pol.make_policy("best-of-1:x", load_model=load, batch_size=4)(view, key)
    np.testing.assert_array_equal(b1.contact_px, a_vla.contact_px)
    # stepwise greedy decoding (--decoder stepwise): the same answers
    a_step = pol.make_policy("vla:x", load_model=load, batch_size=4, stepwise=True)(view, key)
    np.testing.assert_array_equal(a_step.contact_px, a_vla.contact_px)
    np.testing.assert_array_equal(a_step.pose.up, a_vla.pose.up)
    b8 = pol.make_policy("best-of-8:x", load_model=load, batch_size=4)(view, key)
    assert b8.reason.shape == (view.n,) and b8.contact_px.shape == (view.n, 2)
    assert pol.model_spec("best-of-8:runs/a") == ("best-of-8", "runs/a")
    assert pol.model_spec("geometric") is None
    for bad in ("best-of-:runs/a", "text-only:"):
        with pytest.raises(ValueError):
            pol.model_spec(bad)


def test_auto_policy_prompts_from_the_part_mask(swept):
    """auto draws a level-(d) prompt from the target-part mask and depth alone (the GT prompt
    is not used) and hands it to the prompt-reading policy."""
    import dataclasses

    from crayon_jax.prompts import auto, text

    groups, _, _ = swept
    g = next(g for g in groups if g.n)
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, None), g), "a")
    assert view.part_mask.any(axis=(1, 2)).all()
    assert not np.array_equal(view.part_mask, view.object_mask)  # the part, not the object
    seen = {}

    def spy(v, key):
        seen["view"] = v
        return pol.oracle(v, key)

    scorer = auto.init_scorer(jax.random.PRNGKey(0))
    ans = pol.make_auto_policy(spy, scorer)(view, jax.random.key(0))
    v = seen["view"]
    assert v.level == "d" and v.image.shape == view.image.shape
    assert not np.array_equal(v.image, view.image)  # not the GT drawing
    for i in range(view.n):
        want = auto.auto_prompt(scorer, view.depth[i], np.asarray(view.camera.K[i]),
                                view.part_mask[i])
        task = "pull" if float(view.task_sign[i]) > 0 else "push"
        assert v.question[i] == text.question_for(want, "d", task)
    np.testing.assert_array_equal(ans.reason, 0)
    hidden = dataclasses.replace(view, part_mask=np.zeros_like(view.part_mask))
    ans = pol.make_auto_policy(spy, scorer)(hidden, jax.random.key(0))
    assert np.all(ans.reason == constants.REASON_ID["off_object"])


def _question_dirs(q: str) -> dict[str, np.ndarray]:
    """The binned 2D directions written in a level-(d) question, as bin-centre unit vectors."""
    import re

    from crayon_jax.prompts import templates

    out = {}
    for name, key in (("up", "z-axis"), ("forward", "y-axis"), ("move", "moving")):
        m = re.search(rf"{key} 2D direction is \[(-?\d+), (-?\d+)\]", q)
        out[name] = templates.bin_center(np.array([int(m.group(1)), int(m.group(2))]))
    return out


def test_noise_policy_turns_the_strokes_by_the_stated_angle(swept):
    """noise-P redraws the GT prompt with each 2D direction turned by atan(P/100) (20 %:
    11.31 deg, hand-worked), keeps the contact, is the GT drawing at P = 0, and gives every
    inner policy of one group the same noisy prompt."""
    from crayon_jax.prompts import extract

    groups, _, _ = swept
    g = next(g for g in groups if g.n)
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, None), g), "d")
    seen = []

    def spy(v, key):
        seen.append(v)
        return pol.geometric(v, key)

    pol.make_noisy_policy(spy, 0)(view, jax.random.key(0))
    np.testing.assert_array_equal(seen[0].image, view.image)
    assert seen[0].question == view.question
    noisy = pol.make_noisy_policy(spy, 20)
    noisy(view, jax.random.key(0))
    noisy(view, jax.random.key(5))  # the policy key does not move the noise
    a, b = seen[1], seen[2]
    np.testing.assert_array_equal(a.image, b.image)
    other = pol.make_noisy_policy(spy, 20)(dataclasses.replace(view, group=view.group + 1),
                                           jax.random.key(0))
    del other
    assert seen[3].question != a.question  # another group draws other noise
    for i in range(view.n):
        got, gt = _question_dirs(a.question[i]), _question_dirs(view.question[i])
        for name in ("up", "forward", "move"):
            cos = np.dot(got[name], gt[name]) / np.linalg.norm(got[name]) / np.linalg.norm(
                gt[name])
            # two binnings of 0.02 per component: about +-1.5 deg around 11.31
            assert abs(np.degrees(np.arccos(np.clip(cos, -1, 1))) - 11.31) < 2.5, (i, name)
        pr, _ = extract.extract_prompt(a.image[i])  # the drawing shows the same contact
        np.testing.assert_allclose(np.asarray(pr.contact_px), view.prompt.contact_px[i], atol=1)
    # spec parsing: wraps prompt readers only
    assert pol.noise_spec("noise-20:vla:runs/x") == (20, "vla:runs/x")
    assert pol.model_spec("noise-10:best-of-4:runs/x") == ("best-of-4", "runs/x")
    assert not pol.is_level_free("noise-10:geometric")
    for bad in ("noise-20:oracle", "noise-20:text-only:runs/x", "noise-120:geometric"):
        with pytest.raises(ValueError):
            pol.make_policy(bad)


def test_suction_gripper_builds_suction_scenes_and_is_recorded(swept, tmp_path, capsys):
    """--gripper suction: the group's scene carries the suction welds, records say so, and
    a sweep folder keeps one gripper (the CLI refuses another)."""
    groups, _, _ = swept
    g = next(g for g in groups if g.n)
    prog = harness.build_programs(g, ("strict_clear",), "native", 8, gripper="suction")
    assert prog.scene.suction and len(prog.scene.weld_body) > 0
    assert not harness.build_programs(g, ("strict_clear",), "native", 8).scene.suction
    harness.evaluate_group(g, {"oracle": pol.oracle}, ("d",), ("strict_clear",), tmp_path,
                           programs=prog, gripper="suction")
    (rec,) = harness.load_records(tmp_path)
    assert str(rec["gripper"]) == "suction" and len(rec["success_strict_clear"]) == g.n
    with pytest.raises(ValueError, match="unknown gripper"):
        harness.build_programs(g, ("strict_clear",), "native", 8, gripper="claw")
    (tmp_path / "gripper.txt").write_text("finger\n")
    r = subprocess.run([sys.executable, "-m", "experiments.eval", "--trialset", "debug",
                        "--gripper", "suction", "--out", str(tmp_path), "--no-progress"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode != 0 and "holds a finger sweep" in r.stderr, r.stderr[-500:]
    # the same rule for --decoder (in this process: the refusal comes before any compute); a
    # folder with records but no decoder.txt was decoded jump-forward
    from experiments import eval as ev

    old, kept = tmp_path / "dec_old", tmp_path / "dec_step"
    (old / "records").mkdir(parents=True)
    kept.mkdir()
    (kept / "decoder.txt").write_text("stepwise\n")
    for folder, flag, have in ((old, "stepwise", "jump"), (kept, "jump", "stepwise")):
        with pytest.raises(SystemExit) as e:
            ev.main(["--trialset", "debug", "--decoder", flag, "--out", str(folder),
                     "--no-progress"])
        assert e.value.code == 2 and f"holds a {have} sweep" in capsys.readouterr().err


def test_eval_report_keeps_the_groups_every_row_finished(swept, tmp_path, capsys):
    """A sweep cut short: one row lacks one group's record. ``eval-report`` drops that group
    from every row, so all rows are over the same trials; a folder without records fails."""
    import shutil

    from experiments import eval_report

    groups, _, out = swept
    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    g = next(g for g in groups if g.n)
    harness.record_path(cut, "random", "-", g.index).unlink()
    info = eval_report.main([str(cut)])
    assert info["dropped_groups"] == [g.index]
    assert info["timing"]["groups"] == sum(1 for x in groups if x.n)  # the sweep's lines
    assert info["trials_per_row"] == sum(x.n for x in groups) - g.n
    rows = {r["policy"]: r for r in report.table_rows(harness.complete_records(
        harness.load_records(cut))[0], "strict_clear")}
    assert set(rows) == set(POLICIES)
    for r in rows.values():
        assert r["seen_pooled"]["n"] + r["unseen_pooled"]["n"] == info["trials_per_row"]
    assert (cut / "table_strict_clear_report.md").is_file()
    with pytest.raises(SystemExit) as e:
        eval_report.main([str(tmp_path / "nothing")])
    assert e.value.code == 2 and "no records/ folder" in capsys.readouterr().err


def test_geometric_in_worker_processes_answers_the_same(swept):
    """``geometric`` reading the prompts in 2 spawned processes, the pool started ahead
    (``start_extract_pool``, as ``crayon-jax eval`` does), gives this process's answers."""
    groups, _, _ = swept
    pol.start_extract_pool(2)
    assert 2 in pol._POOLS  # started before any image is read  # noqa: SLF001
    g = max(groups, key=lambda x: x.n)
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, None), g), "d")
    key = jax.random.PRNGKey(0)
    here, pooled = pol.geometric(view, key), pol.make_policy("geometric", extract_workers=2)(
        view, key)
    np.testing.assert_array_equal(pooled.reason, here.reason)
    np.testing.assert_array_equal(pooled.contact_px, here.contact_px)
    for f in ("contact", "up", "forward", "move_dir"):
        np.testing.assert_array_equal(getattr(pooled.pose, f), getattr(here.pose, f))


def _assert_same_records(out_a, out_b, specs, groups):
    """Every level-(d) sweep record of ``specs`` x ``groups`` equal, field by field."""
    for spec in specs:
        lv, = harness.levels_of(spec, ("d",))
        for g in groups:
            with np.load(harness.record_path(out_a, spec, lv, g.index)) as x, np.load(
                    harness.record_path(out_b, spec, lv, g.index)) as y:
                assert set(x.files) == set(y.files)
                for f in x.files:
                    np.testing.assert_array_equal(x[f], y[f], err_msg=f"{spec} {g.index} {f}")


def test_read_ahead_rows_start_first_and_answer_the_same(swept, tmp_path):
    """A policy with ``read_ahead`` (``Geometric`` in 2 processes) is started before the
    group's other rows and answered after them; its records, and the others', equal the
    sweep's own (in-process geometric)."""
    groups, _, out = swept
    g = max(groups, key=lambda x: x.n)
    events = []

    class Spy:
        inner = pol.Geometric(2)

        def read_ahead(self, view):
            events.append("read_ahead")
            return self.inner.read_ahead(view)

        def __call__(self, view, key, ahead=None):
            events.append("geometric" if ahead is not None else "geometric without read")
            return self.inner(view, key, ahead)

    def oracle(view, key):
        events.append("oracle")
        return pol.oracle(view, key)

    harness.evaluate_group(g, {"geometric": Spy(), "oracle": oracle}, ("d",), ("strict_clear",),
                           tmp_path)
    assert events == ["read_ahead", "oracle", "geometric"]
    _assert_same_records(out, tmp_path, ("geometric", "oracle"), [g])


def test_claim_files_give_each_group_to_one_process(tmp_path):
    """Two claimers of one folder: each group goes to the first that asks, once; a fresh
    folder (a new launch) hands the groups out again."""
    groups = [types.SimpleNamespace(index=i) for i in range(4)]
    a, b = harness.claim_files(tmp_path / "run1"), harness.claim_files(tmp_path / "run1")
    got = [(a(g), b(g)) if g.index % 2 == 0 else (b(g), a(g)) for g in groups]
    assert got == [(True, False)] * 4
    assert not any(a(g) or b(g) for g in groups)  # all taken
    assert harness.claim_files(tmp_path / "run2")(groups[0])


def test_shared_queue_runs_each_group_once_and_resumes(swept, tmp_path):
    """``run`` with a claim: groups another process claimed are left to it, the rest are
    evaluated (largest first), with the sweep's own records; a second launch (fresh claim
    folder) on the same output finishes the others, nothing run twice."""
    groups, pols, out = swept
    order = harness.largest_first(groups)
    assert [g.n for g in order] == sorted((g.n for g in groups), reverse=True)
    other = harness.claim_files(tmp_path / "claims1")
    assert other(order[0])  # "another process" holds the largest group
    first = harness.run(order, pols, levels=("d",), presets=("strict_clear",),
                        out_dir=tmp_path / "o", progress=False,
                        claim=harness.claim_files(tmp_path / "claims1"))
    assert first.groups_run == len([g for g in groups if g.n]) - 1
    lines = [ln for ln in harness.read_timings(tmp_path / "o") if ln["event"] == "group"]
    assert [ln["group"] for ln in lines] == [g.index for g in order[1:] if g.n]
    assert not harness.record_path(tmp_path / "o", "oracle", "-", order[0].index).exists()
    second = harness.run(order, pols, levels=("d",), presets=("strict_clear",),
                         out_dir=tmp_path / "o", progress=False, compile_workers=1,
                         claim=harness.claim_files(tmp_path / "claims2"))
    assert second.groups_run == 1  # only the group the first launch never got
    _assert_same_records(out, tmp_path / "o", POLICIES, groups)


def test_pipeline_begins_the_next_group_first_with_the_same_records(swept, tmp_path):
    """``run`` (pipeline on, as ``swept`` ran) begins group k + 1 before finishing group k:
    its read-ahead rows read while the next group is answered. With the pipeline off (and one
    native rollout thread) the records are the same, every group logged once."""
    groups, pols, out = swept
    two = harness.largest_first(groups)[:2]
    events = []

    class Spy:
        inner = pol.Geometric(2)

        def read_ahead(self, view):
            events.append(("read_ahead", view.group))
            return self.inner.read_ahead(view)

        def __call__(self, view, key, ahead=None):
            events.append(("geometric", view.group))
            return self.inner(view, key, ahead)

    harness.run(two, {"geometric": Spy()}, levels=("d",), presets=("strict_clear",),
                out_dir=tmp_path / "p", progress=False)
    a, b = (g.index for g in two)
    assert events == [("read_ahead", a), ("read_ahead", b), ("geometric", a), ("geometric", b)]
    serial = harness.run(groups, pols, levels=("d",), presets=("strict_clear",),
                         out_dir=tmp_path / "s", progress=False, pipeline=False,
                         sim_threads=1)  # (one rollout thread: the same outcomes)
    assert serial.groups_run == len([g for g in groups if g.n])
    logged = [ln["group"] for ln in harness.read_timings(tmp_path / "s") if ln["event"] == "group"]
    assert sorted(logged) == sorted(g.index for g in groups if g.n)
    _assert_same_records(out, tmp_path / "s", POLICIES, groups)
    _assert_same_records(out, tmp_path / "p", ("geometric",), two)  # the pipelined spy's


def test_cpu_seconds_counts_a_busy_child_process():
    """``cpu_seconds`` reads a live child's CPU from /proc (geometric's readers are such
    children): a child summing a long range shows its CPU while this process sleeps."""
    import multiprocessing

    if not os.path.isdir("/proc/self"):
        pytest.skip("no /proc")
    own0, kids0 = harness.cpu_seconds()
    child = multiprocessing.get_context("spawn").Process(target=sum, args=(range(10**9),))
    child.start()
    try:
        deadline = time.time() + 60
        while harness.cpu_seconds()[1] - kids0 < 0.3 and time.time() < deadline:
            time.sleep(0.1)
        own1, kids1 = harness.cpu_seconds()
    finally:
        child.terminate()
        child.join()
    assert kids1 - kids0 >= 0.3
    assert own1 - own0 < kids1 - kids0  # the parent only slept and polled


def test_first_repeats_hand_worked():
    """Rows are (row // n)-th policy's answer to trial row % n: a row repeats an earlier one
    only for the same trial and bit-identical pose (-0.0 and 0.0 differ in bits, so they are
    simulated apart)."""
    n = 2
    contact = np.array([[0, 0, 0], [1, 0, 0],      # policy 0: trials 0, 1
                        [0, 0, 0], [1, 0, 0],      # policy 1: the same answers
                        [1, 0, 0], [1, 0, 1e-7],   # policy 2: trial 0 gets trial 1's pose
                        [-0.0, 0, 0], [1, 0, 0]], np.float32)  # policy 3
    up = np.tile(np.float32([0, 0, 1]), (8, 1))
    pose = Pose(contact=contact, up=up, forward=up[:, [2, 0, 1]], move_dir=up)
    np.testing.assert_array_equal(harness.first_repeats(pose, n), [0, 1, 0, 1, 4, 5, 6, 1])
