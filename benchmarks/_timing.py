"""Shared timing helper for the benchmark scripts (compile time apart from run time)."""

from __future__ import annotations

import time

import jax
import numpy as np


def compile_and_time(jitted, args, repeats: int):
    """Lowers and compiles ``jitted`` for ``args``, warms up, then times ``repeats`` calls.

    Returns:
      (last output, compile seconds, median run seconds).
    """
    t0 = time.perf_counter()
    compiled = jitted.lower(args).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = compiled(args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return out, compile_s, float(np.median(times))
