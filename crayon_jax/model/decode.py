"""Grammar-constrained greedy decoding with a KV cache, and answer ids -> PosePrediction.

The answer is a fixed token template with 11 number slots (``tokenizer.AnswerGrammar``): at a
forced position the only allowed token is the template's, at a slot only the number tokens of
its kind (pixel 0..335 or bin -50..49). So every decode parses, whatever the weights.

Two equivalent decoders:
- ``decode_stepwise``: one token per step, ``lax.scan`` over the fixed answer length
  (``decode_candidates_stepwise``: the same for n greedy or sampled candidates, scored).
- ``decode_jump``: feeds each run of forced tokens as one chunk ("jump-forward"), so only 11
  model calls are made (prefill + 10 chunks). Forced tokens have a single allowed token, so its
  output is the same as the stepwise decoder's (tested); it is the policy's default.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax.model import tokenizer as tk
from crayon_jax.prompts import templates
from crayon_jax.types import Observation, PosePrediction


def allowed_table(tok: tk.Tokenizer | None = None) -> np.ndarray:
    """``[N, V]`` bool: tokens allowed at each answer position."""
    tok = tok or tk.get_tokenizer()
    g = tok.grammar
    allow = np.zeros((g.length, tok.vocab_size), bool)
    for i in range(g.length):
        if g.slot_kind[i] == 0:
            allow[i, g.forced[i]] = True
        else:
            lo, hi = tok.number_range(int(g.slot_kind[i]))
            allow[i, lo:hi + 1] = True
    return allow


def _pick(logits, allow_row, s, key=None, temperature: float = 1.0):
    """The token at answer position ``s`` and its log-probability under the grammar.

    Args:
      logits: ``[R, V]``; allow_row: ``[V]`` bool, the tokens allowed at ``s``.
      s: answer position (int or traced scalar); key: None (the most likely allowed token) or
        a PRNG key (a draw from ``softmax(logits / temperature)`` over the allowed tokens,
        with ``fold_in(key, s)``).

    Returns:
      ``(tokens [R] int32, log-probability [R] float32 at temperature 1)``.
    """
    masked = jnp.where(allow_row, logits.astype(jnp.float32), -jnp.inf)
    if key is None:
        t = jnp.argmax(masked, axis=-1).astype(jnp.int32)
    else:
        t = jax.random.categorical(jax.random.fold_in(key, s), masked / temperature,
                                   axis=-1).astype(jnp.int32)
    lp = jnp.take_along_axis(jax.nn.log_softmax(masked, axis=-1), t[:, None], axis=-1)
    return t, lp[:, 0]


def decode_stepwise(model, obs: Observation) -> jax.Array:
    """Greedy constrained decoding, one token per step (``lax.scan``, fixed length).

    Args:
      model: ``VLA``.
      obs: Observation with left-padded prompts ``tokens [B, L]``.

    Returns:
      answer token ids ``[B, N]`` int32 (N = grammar length, EOS last).
    """
    return decode_candidates_stepwise(model, obs)[0][:, 0]


def decode_candidates_stepwise(model, obs: Observation, n: int = 1,
                               key: jax.Array | None = None, temperature: float = 1.0
                               ) -> tuple[jax.Array, jax.Array]:
    """``n`` candidate answers per observation, one token per ``lax.scan`` step, scored.

    Candidate 0 is the greedy answer; with a ``key`` candidates 1..n-1 are constrained samples
    at ``temperature`` (without one they are greedy too). The image and prompt are encoded
    once per observation and the cache repeated ``n`` times, so the program holds one model
    call for the prompt and one for the scan's step, whatever ``n``. Samples use the same
    per-slot keys and row order as ``decode_scored`` on the observations repeated ``n - 1``
    times, so (up to float rounding of the logits) they are its samples.

    Args:
      model: ``VLA``.
      obs: Observation with left-padded prompts ``tokens [B, L]``.
      n: candidates per observation (static, >= 1).
      key: PRNG key for the samples, or None; temperature: sampling temperature (> 0).

    Returns:
      ``(ids [B, n, N] int32, loglik [B, n] float32)``: the answers and their log-likelihood
      at temperature 1 (what ``answer_log_likelihood`` computes for the same ids).
    """
    tok = tk.get_tokenizer()
    g = tok.grammar
    allow = jnp.asarray(allowed_table(tok))
    slot = jnp.asarray(np.asarray(g.slot_kind) != 0)
    B, L = obs.tokens.shape
    N = g.length
    state = model.init_state(obs.image, L + N)
    logits, state = model.extend(state, obs.tokens, obs.token_mask, 0, logits_from=-1)
    if n > 1:
        state = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n, axis=0), state)
    ones = jnp.ones((B * n, 1), bool)

    def pick(last, i):  # last [B n, V]: candidate 0 greedy, the others drawn
        if key is None or n == 1:
            t, lp = _pick(last, allow[i], i)
        else:
            V = last.shape[-1]
            by_obs = last.reshape(B, n, V)
            t0, lp0 = _pick(by_obs[:, 0], allow[i], i)
            ts, lps = _pick(by_obs[:, 1:].reshape(B * (n - 1), V), allow[i], i, key,
                            temperature)
            t = jnp.concatenate([t0[:, None], ts.reshape(B, n - 1)], 1).reshape(B * n)
            lp = jnp.concatenate([lp0[:, None], lps.reshape(B, n - 1)], 1).reshape(B * n)
        return t, jnp.where(slot[i], lp, 0.0)

    def step(carry, i):
        last, state, ll = carry
        t, lp = pick(last, i)
        lg, state = model.extend(state, t[:, None], ones, L + i)
        return (lg[:, -1], state, ll + lp), t

    init = (jnp.repeat(logits[:, -1], n, axis=0), state, jnp.zeros((B * n,), jnp.float32))
    (_, _, ll), ids = jax.lax.scan(step, init, jnp.arange(N))
    return ids.T.reshape(B, n, N), ll.reshape(B, n)


def decode_jump(model, obs: Observation) -> jax.Array:
    """Greedy constrained decoding feeding forced runs as chunks (11 model calls).

    Same contract and output as ``decode_stepwise``.
    """
    return decode_scored(model, obs)[0]


def decode_scored(model, obs: Observation, key: jax.Array | None = None,
                  temperature: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """Jump-forward constrained decoding, greedy or sampled, with the answer's score.

    With ``key`` None each number slot takes the most likely allowed number (``decode_jump``);
    with a key it draws from ``softmax(logits / temperature)`` over the allowed numbers
    (constrained ancestral sampling). Forced tokens are fed as chunks (11 model calls).

    Args:
      model: ``VLA``.
      obs: Observation with left-padded prompts ``tokens [B, L]``.
      key: PRNG key for sampling, or None (greedy); temperature: sampling temperature (> 0).

    Returns:
      ``(ids [B, N] int32, loglik [B] float32)``: the answers and their log-likelihood at
      temperature 1 (what ``answer_log_likelihood`` computes for the same ids).
    """
    tok = tk.get_tokenizer()
    g = tok.grammar
    allow = jnp.asarray(allowed_table(tok))
    B, L = obs.tokens.shape
    N = g.length
    forced = jnp.broadcast_to(jnp.asarray(np.maximum(g.forced, 0)), (B, N))
    slots = [int(s) for s in g.slot_pos]
    loglik = jnp.zeros((B,), jnp.float32)

    def pick(logits, s):
        return _pick(logits, allow[s], s, key, temperature)

    state = model.init_state(obs.image, L + N)
    chunk = jnp.concatenate([obs.tokens, forced[:, :slots[0]]], axis=1)
    mask = jnp.concatenate([obs.token_mask, jnp.ones((B, slots[0]), bool)], axis=1)
    logits, state = model.extend(state, chunk, mask, 0, logits_from=-1)
    ids = forced
    prev = slots[0]
    t, lp = pick(logits[:, -1], prev)
    loglik = loglik + lp
    ids = ids.at[:, prev].set(t)
    for s in slots[1:]:
        chunk = jnp.concatenate([t[:, None], forced[:, prev + 1:s]], axis=1)
        logits, state = model.extend(state, chunk, jnp.ones(chunk.shape, bool), L + prev,
                                     logits_from=-1)
        t, lp = pick(logits[:, -1], s)
        loglik = loglik + lp
        ids = ids.at[:, s].set(t)
        prev = s
    return ids, loglik


def prediction_from_ids(ids: jax.Array) -> PosePrediction:
    """Answer ids ``[B, N]`` -> PosePrediction (unit bin-centre directions, camera frame)."""
    tok = tk.get_tokenizer()
    g = tok.grammar
    allow = jnp.asarray(allowed_table(tok))
    N = g.length
    ok = jnp.all(jnp.take_along_axis(allow[None].repeat(ids.shape[0], 0),
                                     ids[..., None], axis=-1)[..., 0], axis=-1)
    vals = tok.number_value(ids[:, jnp.asarray(g.slot_pos)])
    rc = vals[:, :2].astype(jnp.float32) + 0.5
    bins = vals[:, 2:].astype(jnp.int32)
    dirs = ((bins.astype(jnp.float32) + 0.5) * templates.BIN_WIDTH).reshape(-1, 3, 3)
    dirs = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)  # centres are never all 0
    del N
    return PosePrediction(contact_px=rc, up=dirs[:, 0], forward=dirs[:, 1],
                          move_dir=dirs[:, 2], ok=ok, answer_tokens=ids, bins=bins)


def answer_texts(ids) -> list[str]:
    """Host-side answer strings of ids ``[B, N]`` (EOS dropped)."""
    tok = tk.get_tokenizer()
    return [tok.decode(row) for row in np.asarray(ids)]


def answer_log_likelihood(model, obs: Observation, answers: jax.Array) -> jax.Array:
    """Teacher-forced log-likelihood of K candidate answers per observation (the policy as a
    scorer).

    The image and prompt are encoded once per observation (one prefill into the KV cache);
    the cache is repeated K times and every candidate's answer is fed as one chunk. The score
    is the sum over the 11 number slots of the log-probability under the grammar (each slot's
    softmax runs over the numbers allowed there; forced tokens have probability 1), so it is
    the log-probability that constrained sampling produces exactly that answer.

    Args:
      model: ``VLA``.
      obs: Observation ``[B]`` (left-padded prompts ``[B, L]``).
      answers: candidate answer ids ``[B, K, N]`` (grammar-shaped: ``tokenizer.answer_ids``
        of answer texts, EOS last).

    Returns:
      ``[B, K]`` float32 log-likelihoods.
    """
    tok = tk.get_tokenizer()
    g = tok.grammar
    allow = jnp.asarray(allowed_table(tok))
    B, L = obs.tokens.shape
    K, N = answers.shape[1], answers.shape[2]
    state = model.init_state(obs.image, L + N)
    first, state = model.extend(state, obs.tokens, obs.token_mask, 0, logits_from=-1)
    rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, K, axis=0), state)
    ans = answers.reshape(B * K, N)
    rest, _ = model.extend(rep, ans[:, :-1], jnp.ones((B * K, N - 1), bool), L)
    logits = jnp.concatenate([jnp.repeat(first, K, axis=0), rest], axis=1)  # [B K, N, V]
    logp = jax.nn.log_softmax(jnp.where(allow[None], logits, -jnp.inf), axis=-1)
    picked = jnp.take_along_axis(logp, ans[..., None], axis=-1)[..., 0]
    slots = jnp.asarray(g.slot_pos)
    return picked[:, slots].sum(-1).reshape(B, K)
