"""jit_padded: host batches of any size, one compile per padded size, rows unchanged."""

import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax.padded import bucket_size, jit_padded, pad_rows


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
