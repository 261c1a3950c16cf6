"""Shared helpers for the benchmark scripts: compile time apart from run time, batch tiling,
XLA's cost analysis."""

from __future__ import annotations

import time

import jax
import numpy as np


def compile_and_time(jitted, args, repeats: int):
    """Lowers and compiles ``jitted`` for ``args``, warms up, then times ``repeats`` calls.

    Returns:
      (last output, compile seconds, median run seconds).
    """
    _, out, compile_s, run_s = compile_and_time_args(jitted, (args,), repeats)
    return out, compile_s, run_s


def compile_and_time_args(jitted, args: tuple, repeats: int):
    """As ``compile_and_time`` for a function of several positional ``args``.

    Returns:
      (compiled executable, last output, compile seconds, median run seconds).
    """
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = compiled(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return compiled, out, compile_s, float(np.median(times))


def tile_batch(tree, batch: int):
    """Repeats every leaf of ``tree`` (leading axis ``[n, ...]``) to ``[batch, ...]`` (host
    numpy arrays)."""
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    reps = -(-batch // n)
    return jax.tree_util.tree_map(
        lambda a: np.tile(np.asarray(a), (reps,) + (1,) * (np.ndim(a) - 1))[:batch], tree)


def cost_of(compiled) -> dict:
    """XLA's cost analysis of a compiled program as a dict (``{}`` where the backend gives
    none); keys such as ``flops`` and ``bytes accessed``."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # some backends do not implement it
        return {}
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return dict(cost or {})
