"""jit_padded: host batches of any size, one compile per padded size, rows unchanged."""

import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax.padded import bucket_size, jit_padded, map_batches, pad_rows, pad_trials
from crayon_jax.types import Camera, Pose, Trial


def test_bucket_size_hand_worked():
    assert [bucket_size(n) for n in (0, 1, 8, 9, 16, 17, 48)] == [8, 8, 8, 16, 16, 32, 64]
    assert bucket_size(3, min_size=1) == 4 and bucket_size(1, min_size=1) == 1
    with pytest.raises(ValueError):
        bucket_size(-1)


def test_pad_rows_repeats_the_last_row():
    x = {"a": np.array([[1, 2], [3, 4]]), "b": np.array([5, 6])}
    out = pad_rows(x, 4)
    np.testing.assert_array_equal(out["a"], [[1, 2], [3, 4], [3, 4], [3, 4]])
    np.testing.assert_array_equal(out["b"], [5, 6, 6, 6])


def test_pad_trials_marks_the_padding_invalid():
    v = lambda n, *shape: np.arange(n * int(np.prod(shape)), dtype=np.float32).reshape(n, *shape)
    t = Trial(object_qpos=v(3, 1), pose=Pose(contact=v(3, 3), up=v(3, 3), forward=v(3, 3),
                                             move_dir=v(3, 3)),
              task_sign=np.array([1.0, -1.0, 1.0], np.float32),
              camera=Camera(K=v(3, 3, 3), world_from_cam=v(3, 4, 4)), valid=np.ones(3, bool))
    out = pad_trials(t, 5)
    np.testing.assert_array_equal(out.valid, [True, True, True, False, False])
    np.testing.assert_array_equal(out.task_sign, [1, -1, 1, 1, 1])
    np.testing.assert_array_equal(out.pose.contact[3:], [[6, 7, 8], [6, 7, 8]])
    assert out.camera.world_from_cam.shape == (5, 4, 4)
    np.testing.assert_array_equal(pad_trials(t, 3).valid, [True] * 3)


def test_jit_padded_equals_the_function_and_traces_once_per_size():
    traces = []

    def f(x, y):
        traces.append(x.shape[0])
        return {"s": x.sum(-1) * y, "n": jnp.linalg.norm(x, axis=-1)}

    g = jit_padded(f)
    rng = np.random.default_rng(0)
    for n in (3, 5, 7, 8, 9, 12):
        x, y = rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=n).astype(np.float32)
        out = g(x, y)
        assert out["s"].shape == (n,) and isinstance(out["s"], np.ndarray)
        np.testing.assert_allclose(out["s"], x.sum(-1) * y, rtol=1e-5)
        np.testing.assert_allclose(out["n"], np.linalg.norm(x, axis=-1), rtol=1e-5)
    assert traces == [8, 16]  # sizes 3-8 share one program, 9-12 the next
    assert g(np.zeros((0, 3), np.float32), np.zeros(0, np.float32))["s"].shape == (0,)


def test_map_batches_cuts_pads_and_concatenates():
    n, calls, done = 7, [], []
    t = Trial(object_qpos=np.arange(n, dtype=np.float32)[:, None],
              pose=Pose(*(np.zeros((n, 3), np.float32) for _ in range(4))),
              task_sign=np.ones(n, np.float32),
              camera=Camera(K=np.zeros((n, 3, 3)), world_from_cam=np.zeros((n, 4, 4))),
              valid=np.array([True] * 6 + [False]))

    def fn(batch):  # a program of fixed batch size: records what it was given
        calls.append((batch.task_sign.shape[0], batch.valid.tolist()))
        return {"q": batch.object_qpos[:, 0] * 2, "ok": batch.valid}

    out = map_batches(fn, t, 3, on_batch=done.append)
    np.testing.assert_array_equal(out["q"], np.arange(n) * 2)
    # the last batch (1 real row, invalid itself) padded with two invalid rows
    assert calls == [(3, [True] * 3), (3, [True] * 3), (3, [False] * 3)]
    assert done == [3, 3, 1] and out["ok"].tolist() == [True] * 6 + [False]
