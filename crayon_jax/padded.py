"""Row-wise JAX functions on host batches of any size, compiled once per padded size.

An eval sweep calls small JAX functions (project a GT pose into a prompt, perturb poses, lift
answers) once per scene group, at the group's own number of views. Run eagerly, every new size
compiles each operation again (on a GPU ~5 s per group for a few lines of math: BENCHMARKS.md
"The full one-GPU sweep"). ``jit_padded`` pads the batch to the next power of two (at least
``min_size``), runs one jitted program per padded size and cuts the result back, so a sweep
compiles each such function a handful of times in all.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np


def bucket_size(n: int, min_size: int = 8) -> int:
    """The padded batch size for ``n`` rows: the smallest power of two >= max(n, min_size)."""
    if n < 0 or min_size < 1:
        raise ValueError(f"bucket_size needs n >= 0 and min_size >= 1, got {n}, {min_size}")
    return max(min_size, 1 << max(0, n - 1).bit_length())


def pad_rows(tree, size: int):
    """Every leaf of ``tree`` (host arrays, batch on axis 0, ``n >= 1`` rows) padded to ``size``
    rows by repeating its last row; numpy leaves."""
    n = np.shape(jax.tree_util.tree_leaves(tree)[0])[0]
    idx = np.minimum(np.arange(size), n - 1)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], tree)


def pad_trials(trials, size: int):
    """A ``Trial`` batch (host arrays, ``n >= 1`` rows) padded to ``size`` rows by repeating its
    last trial (``pad_rows``), the padding marked ``valid = False`` so no score counts it (real
    rows keep their own ``valid``). A batch of ``size`` rows is returned as it is."""
    n = np.shape(trials.task_sign)[0]
    if n == size:
        return trials
    padded = pad_rows(trials, size)
    return padded.replace(valid=np.asarray(padded.valid, bool) & (np.arange(size) < n))


def map_batches(fn: Callable, trials, batch_size: int, on_batch: Callable | None = None):
    """``fn`` over a ``Trial [N]`` batch in fixed batches of ``batch_size`` (one compile).

    Each batch is cut from the host arrays, padded to ``batch_size`` (``pad_trials``: padding
    invalid), run, and its output rows cut back; the outputs are concatenated.

    Args:
      fn: ``fn(Trial [batch_size]) -> pytree`` with batch on axis 0 of every leaf (a rollout
        program; it may transfer to the device itself).
      trials: ``Trial [N]``, ``N >= 1``, host or device leaves.
      batch_size: rows per call.
      on_batch: called with each batch's real row count after it ran (a progress bar).

    Returns:
      ``fn``'s output for all ``N`` rows, numpy leaves.
    """
    n = np.shape(trials.task_sign)[0]
    parts = []
    for s in range(0, n, batch_size):
        chunk = jax.tree_util.tree_map(lambda x, s=s: np.asarray(x)[s:s + batch_size], trials)
        k = np.shape(chunk.task_sign)[0]
        out = fn(pad_trials(chunk, batch_size))
        parts.append(jax.tree_util.tree_map(lambda x, k=k: np.asarray(x)[:k], out))
        if on_batch is not None:
            on_batch(k)
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)


def jit_padded(fn: Callable, min_size: int = 8) -> Callable:
    """``fn`` jitted once per padded batch size; called on host batches of any size.

    Args:
      fn: ``fn(*args) -> pytree`` where every array leaf of every argument has the same batch
        size on axis 0, and row i of every output leaf depends only on row i of the inputs
        (elementwise or vmapped math: padding rows must not change the real rows).
      min_size: the smallest padded size.

    Returns:
      ``call(*args)``: ``fn(*args)`` with numpy leaves of the real batch size. A batch of 0
      rows runs ``fn`` as is (eagerly).
    """
    jitted = jax.jit(fn)

    def call(*args):
        n = np.shape(jax.tree_util.tree_leaves(args)[0])[0]
        if n == 0:
            return jax.tree_util.tree_map(np.asarray, fn(*args))
        out = jitted(*pad_rows(args, bucket_size(n, min_size)))
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)

    return call
