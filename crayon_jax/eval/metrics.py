"""Aggregate metrics: success rates with Wilson intervals and reason-code counts."""

from __future__ import annotations

import math

import numpy as np

from crayon_jax.constants import REASONS


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval for a binomial proportion.

    Args:
      successes: number of successes; n: number of trials; z: normal quantile.

    Returns:
      (low, high); (0, 1) when n == 0.
    """
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize(success: np.ndarray, reason: np.ndarray, dropped: np.ndarray | None = None
              ) -> dict:
    """Success rate, interval and reason counts of one group of trials.

    Args:
      success: ``[N]`` bool; reason: ``[N]`` int codes; dropped: ``[N]`` bool, trials removed
        from the denominator (reference preset), default none.

    Returns:
      dict with n, successes, rate, ci95, reasons (name -> count over all N trials).
    """
    keep = np.ones_like(success, bool) if dropped is None else ~dropped
    n = int(keep.sum())
    k = int(success[keep].sum())
    low, high = wilson_interval(k, n)
    counts = {REASONS[i]: int((reason == i).sum()) for i in np.unique(reason)}
    return dict(n=n, successes=k, rate=(k / n if n else float("nan")), ci95=[low, high],
                reasons=counts)
