"""Data parallelism: a train step on a 4-device mesh (fake CPU devices) equals one device.

``--xla_force_host_platform_device_count`` must be set before jax is imported, so the
comparison runs in a subprocess (this file as a script) and prints its differences as JSON.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Float32 sums over the batch run in another order once split over devices (per-device
# partial sums, then an all-reduce). Measured on cpu-2core (4 fake devices, tiny model, 2
# SGD steps at lr 0.1): losses 4.9e-7 relative, params 1.2e-7 absolute (params ~1). The
# test uses SGD: Adam divides by sqrt(v), so where a gradient is ~0 its float noise becomes
# a step of up to lr (measured 4.6e-4 after 3 Adam steps at lr 1e-3), not a sharding error.
LOSS_RTOL = 1e-5
PARAM_ATOL = 1e-6
N_DEV = 4


def _host(x):
    """A (replicated) array's value on this process, also where the array spans processes."""
    import numpy as np

    return np.asarray(x if x.is_fully_addressable else x.addressable_data(0))


def _compare() -> dict:
    import dataclasses

    import jax
    import numpy as np
    import optax

    from crayon_jax.model import config as mc
    from crayon_jax.prompts import templates
    from crayon_jax.train.step import (
        LossWeights,
        batch_from_loader,
        data_mesh,
        make_train_step,
        shard_batch,
    )

    assert jax.device_count() == N_DEV, jax.devices()
    B, L = 8, 170
    rng = np.random.default_rng(0)
    levels = [templates.LEVELS[i % 4] for i in range(B)]
    d = dict(
        image=rng.integers(0, 256, (B, 336, 336, 3), np.uint8),
        question=np.array([templates.question_text(lv, rng.integers(0, 336, 2),
                                                   *rng.integers(-50, 50, (3, 2)))
                           for lv in levels]),
        answer=np.array([templates.answer_text(rng.integers(0, 336, 2),
                                               *rng.integers(-50, 50, (3, 3)))
                         for _ in range(B)]),
        level=np.array(levels), valid=np.arange(B) < B - 1,  # one padding example
        K=np.tile(np.array([[500, 0, 168], [0, 500, 168], [0, 0, 1]], np.float32), (B, 1, 1)),
        pose_cam=np.concatenate([rng.normal(size=(B, 1, 3)) + [0, 0, 5],
                                 rng.normal(size=(B, 3, 3))], 1).astype(np.float32),
        contact_px=rng.uniform(20, 300, (B, 2)).astype(np.float32),
        up_px=rng.normal(size=(B, 2)).astype(np.float32) * 20,
        forward_px=rng.normal(size=(B, 2)).astype(np.float32) * 20,
        move_px=rng.normal(size=(B, 2)).astype(np.float32) * 10,
        prompt_valid=np.ones((B, 4), bool))
    batch = batch_from_loader(d, L)
    mcfg = dataclasses.replace(mc.get_config("tiny"), max_prompt_len=L)

    def run(mesh):
        model = mcfg.create(jax.random.key(0))
        tx = optax.chain(optax.clip_by_global_norm(1.0), optax.sgd(0.1))
        step, state = make_train_step(model, tx, weights=LossWeights(), trainable=mc.TRAIN_ALL,
                                      mesh=mesh)
        b = batch if mesh is None else shard_batch(batch, mesh)
        terms = []
        for _ in range(2):
            state, t = step(state, b)
            terms.append({k: float(_host(v)) for k, v in t.items()})
        return state, terms, b

    ref, ref_terms, _ = run(None)
    many, many_terms, sb = run(data_mesh())
    leaves = lambda s: [_host(x) for x in jax.tree_util.tree_leaves(s.trainable)]  # noqa: E731
    diff = lambda a, b: max(float(np.max(np.abs(x - y))) for x, y in  # noqa: E731
                            zip(leaves(a), leaves(b), strict=True))
    rel = lambda a, b: max(abs(x[k] - y[k]) / max(abs(x[k]), 1e-12)  # noqa: E731
                           for x, y in zip(a, b, strict=True) for k in x)
    p = jax.tree_util.tree_leaves(many.trainable)[0]
    return {"param_diff_4dev": diff(ref, many), "loss_rel_4dev": rel(ref_terms, many_terms),
            "processes": jax.process_count(), "process": jax.process_index(),
            "batch_devices": len(sb.image.sharding.device_set),
            "batch_shard_rows": int(sb.image.addressable_shards[0].data.shape[0]),
            "params_replicated": bool(p.sharding.is_fully_replicated),
            "param_devices": len(p.sharding.device_set), "losses": many_terms[-1]}


def test_sharded_step_on_4_fake_devices_equals_one_device():
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={N_DEV}",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, __file__], env=env, cwd=root, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["batch_devices"] == N_DEV and r["batch_shard_rows"] == 8 // N_DEV, r
    assert r["params_replicated"] and r["param_devices"] == N_DEV, r
    assert r["loss_rel_4dev"] < LOSS_RTOL, r
    assert r["param_diff_4dev"] < PARAM_ATOL, r


@pytest.mark.slow
def test_two_processes_over_loopback_equal_one_device():
    """The same step on a mesh spanning 2 processes x 2 fake CPU devices (``jax.distributed``
    over 127.0.0.1, gloo collectives; each process is a "host") equals the one-device step
    within the 4-device tolerances, and both processes log the same losses."""
    rs = _two_processes()
    assert [r["process"] for r in rs] == [0, 1] and rs[0]["processes"] == 2, rs
    for r in rs:
        assert r["batch_devices"] == N_DEV and r["batch_shard_rows"] == 8 // N_DEV, r
        assert r["params_replicated"] and r["param_devices"] == N_DEV, r
        assert r["loss_rel_4dev"] < LOSS_RTOL, r
        assert r["param_diff_4dev"] < PARAM_ATOL, r
    assert rs[0]["losses"] == rs[1]["losses"]


def _train_cfg():
    from crayon_jax.train.config import get_config

    return get_config("cpu", model="tiny", steps=4, warmup=1, batch_size=4, log_every=1,
                      ckpt_every=2, val_every=0, val_samples=4, max_minutes=0.0)


def _train(root: str, out: str) -> dict:
    """loop.train of ``_train_cfg`` on the debug dataset (chest held out): its summary."""
    from crayon_jax.train import loop

    summary, _ = loop.train(_train_cfg(), root, out, val_ids=("chest",))
    return summary


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(*args) -> list[dict]:
    """This file as a script in 2 processes x N_DEV / 2 fake CPU devices over the loopback
    address; each one's last stdout line as JSON."""
    root = Path(__file__).resolve().parents[2]
    port = str(_free_port())
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={N_DEV // 2}",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(root))
    procs = [subprocess.Popen([sys.executable, __file__, str(i), port, *args], env=env,
                              cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    return [json.loads(o.strip().splitlines()[-1]) for o, _ in outs]


@pytest.mark.slow
def test_train_loop_across_two_processes_equals_one_process(debug_dataset, tmp_path):
    """loop.train (streamed debug data, 4 steps, checkpoints) across 2 processes x 2 devices
    logs the losses of the one-process, one-device run within the step tolerance; process 0
    alone writes the run folder, which then resumes in one process."""
    from crayon_jax.train import checkpoint, loop
    from crayon_jax.train.plot import read_metrics

    root, _ = debug_dataset
    ref = _train(str(root), str(tmp_path / "one"))
    rs = _two_processes("train", str(root), str(tmp_path / "two"))
    assert [r["processes"] for r in rs] == [2, 2] and rs[0]["devices"] == N_DEV
    for r in rs:
        assert r["steps"] == ref["steps"] == 4
        for k, v in ref["last"].items():
            assert abs(r["last"][k] - v) <= LOSS_RTOL * max(abs(v), 1.0), (k, r["last"], v)
    a = read_metrics(tmp_path / "one" / loop.METRICS_NAME)
    b = read_metrics(tmp_path / "two" / loop.METRICS_NAME)
    assert [r["step"] for r in a] == [r["step"] for r in b] == [1, 2, 3, 4]
    for x, y in zip(a, b, strict=True):
        assert abs(x["total"] - y["total"]) <= LOSS_RTOL * abs(x["total"]), (x, y)
    assert checkpoint.read_meta(tmp_path / "two")["progress"]["history"][-1]["step"] == 4
    # the 2-process folder is an ordinary run folder: one process finds it finished
    again, _ = loop.train(_train_cfg(), root, tmp_path / "two", val_ids=("chest",))
    assert again["resumed_from"] == 4 and again["steps"] == 4


@pytest.mark.slow
def test_processes_on_different_run_folders_are_refused(debug_dataset, tmp_path):
    """A resume across processes that do not share ``--out`` (process 0 finds a checkpoint at
    step 4, process 1 an empty folder) stops on both with one error naming the steps, rather
    than stepping out of lockstep."""
    root, _ = debug_dataset
    _train(str(root), str(tmp_path / "done"))
    rs = _two_processes("train_split", str(root), str(tmp_path / "done"),
                        str(tmp_path / "empty"))
    for r in rs:
        assert "process 0: 4, process 1: 0" in r["error"] and "share" in r["error"], r


def _train_split(root: str, out0: str, out1: str) -> dict:
    import jax

    from crayon_jax.train.step import ProcessMismatchError

    try:
        return _train(root, out0 if jax.process_index() == 0 else out1)
    except ProcessMismatchError as e:
        return {"error": str(e)}


if __name__ == "__main__":
    if len(sys.argv) >= 3:  # one of two processes ("hosts") on the loopback address
        from crayon_jax.train.step import init_distributed

        init_distributed(f"127.0.0.1:{sys.argv[2]}", 2, int(sys.argv[1]))
    if sys.argv[3:4] == ["train"]:
        print(json.dumps(_train(sys.argv[4], sys.argv[5])))
    elif sys.argv[3:4] == ["train_split"]:
        print(json.dumps(_train_split(*sys.argv[4:7])))
    else:
        print(json.dumps(_compare()))
