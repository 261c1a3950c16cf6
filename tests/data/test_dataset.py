"""Debug dataset: build, read back, re-projection, resume after a kill, bad views."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import constants, geometry
from crayon_jax.data import candidates, loader
from crayon_jax.data import generate as gen
from crayon_jax.data.config import get_config
from crayon_jax.prompts import templates
from crayon_jax.types import Camera

ROOT = Path(__file__).resolve().parents[2]
# Tests that run the generator themselves render (those on the session datasets skip in their
# fixture); on CI a missing GL backend stops the run instead (tests/ci_guard.py).
needs_gl = pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                              reason="renders: needs libEGL (.ci/setup installs it)")


def test_debug_builds_and_loads(debug_dataset):
    out, summary = debug_dataset
    assert summary["shards"] == 3 and summary["samples"] > 0
    assert set(summary["per_category"]) == {"StorageFurniture", "Box"}
    att = sum(c["attempts"] for c in summary["per_category"].values())
    assert att == sum(summary["attempt_reasons"].values()) == 3 * 4 * 8
    seen = 0
    for b in loader.iterate_batches(out, 4, level="mixed", shuffle=True, seed=1):
        assert b.image.shape == (4, 336, 336, 3) and b.image.dtype == np.uint8
        assert b.labels is None  # the stored views only when asked for
        seen += int(b.valid.sum())
        for q, lv in zip(b.question, b.level, strict=True):
            assert ("yellow" in q) == (lv == "d")
    assert seen == summary["samples"]


# Per-sample shape and dtype of every array field of a loader.Batch, and its text fields.
_BATCH_ARRAYS = {"image": ((336, 336, 3), np.uint8), "K": ((3, 3), np.float32),
                 "pose_cam": ((4, 3), np.float32), "pixel": ((2,), np.int32),
                 "contact_px": ((2,), np.float32), "up_px": ((2,), np.float32),
                 "forward_px": ((2,), np.float32), "move_px": ((2,), np.float32),
                 "prompt_valid": ((4,), np.bool_), "valid": ((), np.bool_),
                 "index": ((2,), np.int64)}
_BATCH_TEXTS = ("question", "answer", "level", "object_id", "category")


def _check_batch(b, n):
    """``b`` is a loader.Batch of ``n`` samples, every field of the stated shape and dtype."""
    assert isinstance(b, loader.Batch) and len(b) == n
    for k, (shape, dtype) in _BATCH_ARRAYS.items():
        assert b[k].shape == (n, *shape) and b[k].dtype == dtype, k
    for k in _BATCH_TEXTS:
        assert b[k].shape == (n,) and b[k].dtype.kind == "U", k


def test_iterate_batches_yields_typed_batches_like_the_stream(debug_dataset):
    out, summary = debug_dataset
    batches = list(loader.iterate_batches(out, 4, shuffle=False, labels=True))
    assert len(batches) == -(-summary["samples"] // 4)
    b = batches[0]
    _check_batch(b, 4)
    assert isinstance(b.labels, loader.ViewLabels)
    lab = {"rgb": ((4, 336, 336, 3), np.uint8), "depth": ((4, 336, 336), np.float32),
           "world_from_cam": ((4, 4, 4), np.float32), "pose_world": ((4, 4, 3), np.float32),
           "task_sign": ((4,), np.int8)}
    for k, (shape, dtype) in lab.items():
        v = getattr(b.labels, k)
        assert v.shape == shape and v.dtype == dtype, k
    assert b.labels.split.shape == (4,) and b.labels.split.dtype.kind == "U"
    # unshuffled: every sample once, in shard then row order; each row is the stored sample
    ds = loader.Dataset(out)
    every = np.concatenate([x.index for x in batches])[:summary["samples"]]
    np.testing.assert_array_equal(every, ds.index())
    for i, (s, r) in enumerate(b.index):
        sh = ds.shard(int(s))
        np.testing.assert_array_equal(b.labels.rgb[i], sh["rgb"][r])
        np.testing.assert_array_equal(b.pose_cam[i], sh["pose_cam"][r])
        assert b.answer[i] == sh["answer"][r]
    # the last batch is padded with its first sample, marked invalid
    last = batches[-1]
    n_pad = 4 * len(batches) - summary["samples"]
    assert int((~last.valid).sum()) == n_pad
    for i in range(4 - n_pad, 4):
        np.testing.assert_array_equal(last.index[i], last.index[0])
    # the same samples in the same order with or without the stored views
    plain = list(loader.iterate_batches(out, 4, shuffle=False))
    for x, y in zip(plain, batches, strict=True):
        for k in ("image", "question", "index", "level", "K"):
            np.testing.assert_array_equal(x[k], y[k])


def test_every_sample_reprojects_onto_its_prompt(debug_dataset):
    out, _ = debug_dataset
    for b in loader.iterate_batches(out, 8, shuffle=False, labels=True):
        cam = Camera(K=jnp.asarray(b.K), world_from_cam=jnp.asarray(b.labels.world_from_cam))
        P, z, y, m = (jnp.asarray(b.labels.pose_world[:, i]) for i in range(4))
        rc, depth = geometry.project(P, cam)
        ok = b["valid"]
        assert np.all(np.abs(np.asarray(rc) - b["contact_px"])[ok] <= 1.0)
        assert np.array_equal(np.floor(np.asarray(rc))[ok].astype(int), b["pixel"][ok])
        # Depth map at the pixel agrees with the contact's depth (it was lifted from it).
        d_map = b.labels.depth[np.arange(8), b.pixel[:, 0], b.pixel[:, 1]]
        np.testing.assert_allclose(d_map[ok], np.asarray(depth)[ok], atol=1e-3)
        red_end, _ = geometry.project(P - 0.13 * z, cam)
        assert np.all(np.abs(np.asarray(red_end) - rc - b["up_px"])[ok] <= 1.0)
        green_end, _ = geometry.project(P - 0.13 * y, cam)
        assert np.all(np.abs(np.asarray(green_end) - rc - b["forward_px"])[ok] <= 1.0)
        # Texts agree with the stored numbers.
        for i in np.nonzero(ok)[0]:
            a = templates.parse_answer(b["answer"][i])
            assert a.contact_rc == tuple(b["pixel"][i])
            assert list(a.up) == templates.bin_value(b["pose_cam"][i, 1]).tolist()
        # Pull samples move along +M: the stored pose's M is unit.
        np.testing.assert_allclose(np.linalg.norm(np.asarray(m), axis=-1)[ok], 1.0, atol=1e-5)


def _shard_arrays(p):
    with np.load(p) as f:
        return {k: f[k] for k in f.files if k != "meta"}


def _assert_same_shards(out, ref):
    """``out`` holds exactly ``ref``'s shards, with equal arrays."""
    shards = sorted(p.name for p in Path(out).glob("shard_*.npz"))
    assert shards == sorted(p.name for p in Path(ref).glob("shard_*.npz"))
    for name in shards:
        a, b = _shard_arrays(Path(out) / name), _shard_arrays(Path(ref) / name)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name}:{k}")


def test_kill_and_resume_loses_and_duplicates_nothing(debug_dataset, tmp_path):
    ref, _ = debug_dataset
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "experiments.gen_data", "--config", "debug", "--out",
           str(out), "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    first = gen.shard_path(out, 0)
    t0 = time.time()
    while not first.exists() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # mid-run: shard 0 written, the next one in progress
    proc.wait()
    assert first.exists()
    n_before = len(list(out.glob("shard_*.npz")))
    assert n_before < 3, "the generator finished before it could be killed"
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    assert not list(out.glob(".*tmp"))  # no half-written file left behind
    _assert_same_shards(out, ref)


def test_worker_processes_write_the_same_shards(debug_dataset, tmp_path):
    ref, ref_summary = debug_dataset
    summary = gen.generate(get_config("debug", workers=2), tmp_path, progress=False)
    assert summary["samples"] == ref_summary["samples"] and not summary["failed_jobs"]
    _assert_same_shards(tmp_path, ref)


def _dies_on_job_1(job, cfg, assets_root, out_dir, backend, threads=None):
    """A job function whose worker process dies (as on a native crash) on job 1."""
    if job.index == 1:
        os._exit(3)
    return gen.run_job(job, cfg, assets_root, out_dir, backend, threads)


def test_a_dying_worker_fails_its_jobs_and_a_rerun_completes(debug_dataset, tmp_path):
    ref, _ = debug_dataset
    summary = gen.generate(get_config("debug", workers=2), tmp_path, progress=False,
                           job_fn=_dies_on_job_1)
    failed = {f["job"]: f["error"] for f in summary["failed_jobs"]}
    assert "worker process died" in failed[1]
    assert not gen.shard_path(tmp_path, 1).exists()
    for i in range(3):  # every job either wrote its shard or is reported failed
        assert gen.shard_path(tmp_path, i).exists() != (i in failed)
    gen.generate(get_config("debug", workers=2), tmp_path, progress=False)  # resume
    _assert_same_shards(tmp_path, ref)


@needs_gl
def test_bad_views_are_logged_and_the_run_goes_on(tmp_path, monkeypatch):
    real = gen.SceneRenderer.render_all
    calls = {"n": 0}

    def faulty(self, qpos, camera, hide_hand=True, rng=None, segmentation=True):
        rgb, depth, seg = real(self, qpos, camera, hide_hand, rng, segmentation)
        calls["n"] += 1
        v = (calls["n"] - 1) % 4
        if v == 0:  # non-finite depth everywhere
            depth = np.full_like(depth, np.nan)
        elif v == 1:  # a camera that sees no movable part
            seg = np.where(np.isin(seg, self.scene.target_bodies), -1, seg)
        return rgb, depth, seg

    monkeypatch.setattr(gen.SceneRenderer, "render_all", faulty)
    cfg = get_config("debug", objects=("cabinet",))
    summary = gen.generate(cfg, tmp_path, progress=False, max_jobs=1)  # the drawer settles
    with np.load(gen.shard_path(tmp_path, 0)) as f:
        reasons = [candidates.VIEW_REASONS[r] for r in f["view_reason"]]
        assert reasons[:2] == ["no_depth", "empty_mask"]
        assert set(f["view"].tolist()) <= {2, 3}
        assert len(f["att_reason"]) == 2 * 8  # only the two good views made attempts
    assert summary["view_reasons"]["no_depth"] == 1
    assert summary["view_reasons"]["empty_mask"] == 1


def test_view_candidates_hand_worked_plane():
    # A fronto-parallel wall at depth 5 seen by a camera at the origin: normals face the
    # camera (-z world), contacts lie on the wall, z = +z world up to the noise.
    from crayon_jax.sim import fixtures

    scene = fixtures.make_fixture("cabinet").make_scene("drawer_slide")
    K = np.asarray(geometry.intrinsics(), np.float64)
    W = np.eye(4)
    depth = np.full((336, 336), 5.0, np.float32)
    seg = np.full((336, 336), -1, np.int32)
    seg[100:200, 100:200] = scene.target_bodies[0]
    rng = np.random.default_rng(0)
    q = np.zeros(scene.n_obj_q)
    reason, cd = candidates.view_candidates(rng, scene, q, depth, seg, K, W, 64, 1.0, 0.05)
    assert reason == "ok"
    assert np.all((cd.pixel >= 101) & (cd.pixel <= 198))  # eroded mask
    np.testing.assert_allclose(cd.contact[:, 2], 5.0, atol=1e-5)
    assert np.all(cd.up[:, 2] > 0.99)
    np.testing.assert_allclose(np.sum(cd.up * cd.forward, -1), 0.0, atol=1e-9)
    assert candidates.view_candidates(rng, scene, q, depth, np.full_like(seg, -1), K, W, 4, 1.0
                                  )[0] == "empty_mask"
    far = np.full_like(depth, constants.IMAGE_SIZE * 1e3)
    assert candidates.view_candidates(rng, scene, q, far, seg, K, W, 4, 1.0)[0] == "no_depth"


@needs_gl
def test_config_errors(tmp_path):
    with pytest.raises(KeyError, match="did you mean 'debug'"):
        get_config("debgu")
    with pytest.raises(ValueError, match="assets root"):
        gen.plan_jobs(get_config("paper"), tmp_path / "missing")
    gen.generate(get_config("debug", objects=("chest",)), tmp_path, progress=False)
    with pytest.raises(ValueError, match="another config"):
        gen.generate(get_config("debug", seed=5), tmp_path, progress=False)


@needs_gl
def test_a_failing_job_is_skipped_with_its_reason(tmp_path, monkeypatch):
    real = gen.prepare_job

    def broken(job, cfg, assets_root=None, **kw):
        if job.index == 0:
            raise ValueError("mesh will not load")
        return real(job, cfg, assets_root, **kw)

    monkeypatch.setattr(gen, "prepare_job", broken)
    cfg = get_config("debug", objects=("cabinet",), views_per_job=2, candidates_per_view=4)
    summary = gen.generate(cfg, tmp_path, progress=False)
    assert [f["job"] for f in summary["failed_jobs"]] == [0]
    assert "mesh will not load" in summary["failed_jobs"][0]["error"]
    assert not gen.shard_path(tmp_path, 0).exists() and gen.shard_path(tmp_path, 1).exists()


def _relabel(src, dst, shard: int, **job):
    """A copy of dataset ``src`` whose shard ``shard`` says another job (object id, split)."""
    import json
    import shutil

    shutil.copytree(src, dst)
    p = Path(dst) / f"shard_{shard:05d}.npz"
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["meta"]))
    meta["job"].update(job)
    arrays["meta"] = np.array(json.dumps(meta))
    n = int(arrays["n"])
    for k in ("object_id", "split"):
        if k in job:
            arrays[k] = np.full(n, job[k])
    gen.write_atomic(p, arrays)
    return Path(dst)


def test_shard_stream_batch_types_shapes_and_exact_restart(debug_dataset):
    out, summary = debug_dataset
    st = loader.ShardStream(out, 4, level="mixed", split="train", seed=3)
    assert len(st) == summary["samples"] and st.batches_per_epoch == len(st) // 4
    b = next(st.batches())
    _check_batch(b, 4)
    assert b.labels is None
    for q, lv in zip(b.question, b.level, strict=True):
        assert ("yellow" in q) == (lv == "d")
    # Epoch e's order depends on (seed, e) only; batch i the same whether reached or started at.
    full = list(st.batches(stop=2 * st.batches_per_epoch + 1))
    again = list(st.batches(start=st.batches_per_epoch + 1, stop=2 * st.batches_per_epoch + 1))
    for x, y in zip(full[st.batches_per_epoch + 1:], again, strict=True):
        for k in ("image", "question", "index", "level"):
            np.testing.assert_array_equal(x[k], y[k])
    one = np.concatenate([x.index for x in full[:st.batches_per_epoch]])
    assert len({tuple(r) for r in one}) == len(one)  # no sample twice within an epoch
    assert not np.array_equal(full[0].index, full[st.batches_per_epoch].index)
    # A prefetched stream yields the same batches in the same order.
    pre = list(loader.prefetch(st.batches(stop=3), size=2))
    for x, y in zip(pre, full[:3], strict=True):
        np.testing.assert_array_equal(x.image, y.image)


def test_shard_stream_keeps_val_and_test_objects_apart(debug_dataset, tmp_path):
    out, _ = debug_dataset
    ds = _relabel(out, tmp_path / "d", 1, object_id="cabinet_test", split="test_seen")
    every = loader.ShardStream(ds, 1, split=None, shuffle=False)
    tr = loader.ShardStream(ds, 1, split="train", exclude=("chest",), shuffle=False)
    val = loader.ShardStream(ds, 1, split="train", include=("chest",), shuffle=False,
                             drop_remainder=False)
    assert tr.objects == ("cabinet",) and val.objects == ("chest",)
    assert set(every.objects) == {"cabinet", "cabinet_test", "chest"}
    seen = {str(b.object_id[0]) for b in tr.epoch_batches()}
    seen_val = {str(b.object_id[0]) for b in val.epoch_batches()}
    assert seen == {"cabinet"} and seen_val == {"chest"}
    with pytest.raises(ValueError, match="no sample selected"):
        loader.ShardStream(ds, 1, split="train", include=("cabinet_test",))
    # A partial last batch is padded and marked invalid.
    vb = val.take(len(val) + 0)
    assert sum(int(b.valid.sum()) for b in vb) == len(val)


def test_corrupt_shard_and_prefetch_errors_name_the_cause(debug_dataset, tmp_path):
    import shutil

    out, _ = debug_dataset
    shutil.copytree(out, tmp_path / "d")
    st = loader.ShardStream(tmp_path / "d", 2, shuffle=False)
    (tmp_path / "d" / "shard_00000.npz").write_bytes(b"truncated")
    with pytest.raises(ValueError, match=r"shard_00000\.npz: unreadable shard"):
        next(loader.prefetch(st.batches()))
