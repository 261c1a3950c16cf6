"""Batched evaluation sweeps over fixture scenes with scripted policies (GT and random)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from tqdm import tqdm

from crayon_jax.constants import REASON_ID
from crayon_jax.eval.metrics import summarize
from crayon_jax.padded import map_batches
from crayon_jax.sim import config, fixtures, native, rollout, samplers
from crayon_jax.sim.config import resolve_backend  # noqa: F401  (its home; read here by CLIs)

FIXTURE_SCENES = (("cabinet", "drawer_slide"), ("cabinet", "door_hinge"), ("chest", "lid_hinge"))
_NOT_RUN = ("unparsed", "off_object", "no_depth", "unstable", "not_settled")


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Per-group summaries and per-trial arrays of a sweep."""

    rows: list[dict]
    trials: dict[str, dict[str, np.ndarray]]


def run_fixture_sweep(
    *,
    n_trials: int,
    batch_size: int,
    backend: str = "auto",
    preset: str = "strict",
    policy_names: tuple[str, ...] = ("gt", "random"),
    scenes: tuple[tuple[str, str], ...] = FIXTURE_SCENES,
    seed: int = 0,
) -> SweepResult:
    """Runs ``n_trials`` per (scene, policy) in fixed-size batches and summarises them.

    Args:
      n_trials: trials per scene and policy (mixed pull/push).
      batch_size: fixed batch size (the last batch is padded with invalid trials).
      backend: ``auto``, ``mjx`` or ``native``.
      preset: protocol preset name (``strict``, ``reference``, ``collection``).
      policy_names: subset of ``gt``, ``random``.
      scenes: (fixture, joint) pairs.
      seed: PRNG seed.

    Returns:
      SweepResult with one row per (scene, policy).
    """
    protocol = config.get_preset(preset)
    backend = resolve_backend(backend)
    rows, per_trial = [], {}
    key = jax.random.PRNGKey(seed)
    jobs = [(f, j, p) for f, j in scenes for p in policy_names]
    bar = tqdm(total=len(jobs) * n_trials, desc=f"trials ({backend})", unit="trial")
    built = {}
    for fixture, joint, policy in jobs:
        if (fixture, joint) not in built:
            fx = fixtures.make_fixture(fixture)
            sc = fx.make_scene(joint)
            fn = (rollout.make_rollout_fn(sc, protocol) if backend == "mjx"
                  else native.make_native_rollout_fn(sc, protocol))
            built[(fixture, joint)] = (fx, sc, fn)
        fx, sc, fn = built[(fixture, joint)]
        key, sub = jax.random.split(key)
        if policy == "gt":
            trials = samplers.batch(samplers.gt_trial, sub, n_trials, sc, fx.handles[joint])
        elif policy == "random":
            trials = samplers.batch(samplers.random_trial, sub, n_trials, sc, fx.collision_geoms)
        else:
            raise ValueError(f"unknown policy {policy!r}; use gt or random")
        out = map_batches(fn, trials, batch_size, on_batch=bar.update)
        dropped = None
        if protocol.success.drop_invalid:
            dropped = np.isin(out.reason, [REASON_ID[r] for r in _NOT_RUN])
        row = dict(scene=sc.name, policy=policy, backend=backend, preset=preset,
                   pairs=sc.n_pairs, **summarize(out.success, out.reason, dropped))
        rows.append(row)
        per_trial[f"{sc.name}|{policy}"] = dict(
            success=out.success, reason=out.reason, joint_delta=out.joint_delta,
            task_sign=np.asarray(trials.task_sign))
    bar.close()
    return SweepResult(rows=rows, trials=per_trial)


def format_table(rows: list[dict]) -> str:
    """Plain-text result table, one line per (scene, policy)."""
    head = f"{'scene':28s} {'policy':7s} {'n':>5s} {'success':>8s} {'95% CI':>15s}  reasons"
    lines = [head, "-" * len(head)]
    for r in rows:
        ci = f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]"
        reasons = ", ".join(f"{k}:{v}" for k, v in sorted(r["reasons"].items()))
        lines.append(f"{r['scene']:28s} {r['policy']:7s} {r['n']:5d} {r['rate']:8.3f} "
                     f"{ci:>15s}  {reasons}")
    return "\n".join(lines)
