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


def sign_test(a_only: int, b_only: int) -> float:
    """Two-sided exact sign test (McNemar's exact test) of two policies on the same trials.

    Only the discordant trials count: ``a_only`` succeed with A alone, ``b_only`` with B alone.
    If neither is better each is A's with chance 1/2, and the p-value is the chance of a split
    at least as uneven as the one seen: ``min(1, 2 * sum_{j <= min(a, b)} C(n, j) / 2^n)``,
    n = a + b.

    Args:
      a_only, b_only: counts of discordant trials (>= 0).

    Returns:
      p in (0, 1]; 1.0 without discordant trials.
    """
    n = a_only + b_only
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, j) for j in range(min(a_only, b_only) + 1))
    return min(1.0, 2 * tail / 2**n)  # exact integers: no overflow for n > 1,000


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
