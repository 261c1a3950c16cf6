"""``make_policy_fn``: a jitted batch function Observation -> PosePrediction."""

from __future__ import annotations

from collections.abc import Callable

import jax
from flax import nnx

from crayon_jax.model import decode
from crayon_jax.model.config import ModelConfig
from crayon_jax.types import Observation, PosePrediction


def make_policy_fn(model, cfg: ModelConfig | None = None, *, stepwise: bool = False
                   ) -> Callable[[Observation], PosePrediction]:
    """Builds the policy: constrained greedy decoding of the whole answer, then parsing.

    The model is split once (graphdef + state) and the state is passed to a plain
    ``jax.jit`` as an argument (not closed over), so weights are not baked into the program
    (STYLE.md §7.5). Compiles once per batch shape.

    Args:
      model: ``VLA``.
      cfg: its ModelConfig (defaults to ``model.cfg``); kept for the factory signature.
      stepwise: decode one token per step (``decode_stepwise``) instead of jump-forward.

    Returns:
      ``policy(obs) -> PosePrediction``; ``policy.jitted(state, obs)`` and ``policy.state``
      are exposed for lowering/benchmarks.
    """
    del cfg
    graphdef, state = nnx.split(model)
    dec = decode.decode_stepwise if stepwise else decode.decode_jump

    @jax.jit
    def jitted(state, obs: Observation) -> PosePrediction:
        m = nnx.merge(graphdef, state)
        return decode.prediction_from_ids(dec(m, obs))

    def policy(obs: Observation) -> PosePrediction:
        return jitted(state, obs)

    policy.jitted = jitted
    policy.state = state
    return policy
