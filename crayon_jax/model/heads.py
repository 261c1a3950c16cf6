"""Read the answer out of teacher-forced logits: answer-position and direction-bin logits."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crayon_jax.model import tokenizer as tk
from crayon_jax.prompts import templates


def answer_logits(logits: jax.Array, prompt_len: int) -> jax.Array:
    """Logits predicting the N answer tokens of a ``[prompt (L) | answer (N)]`` sequence.

    Args:
      logits: ``[B, L + N, V]`` from ``VLA.__call__`` on prompt + answer tokens.
      prompt_len: L (static).

    Returns:
      ``[B, N, V]``: row i predicts answer token i (EOS last).
    """
    n = tk.get_tokenizer().grammar.length
    return jax.lax.slice_in_dim(logits, prompt_len - 1, prompt_len - 1 + n, axis=1)


def direction_bin_logits(ans_logits: jax.Array) -> jax.Array:
    """Logits of the 100 bin tokens at the 9 direction slots.

    Args:
      ans_logits: ``[B, N, V]`` from ``answer_logits``.

    Returns:
      ``[B, 3, 3, 100]``: (z, y, moving) x (x, y, z components) x bins -50..49, ready for
      ``losses.expected_direction``.
    """
    tok = tk.get_tokenizer()
    slots = jnp.asarray(tok.grammar.slot_pos[2:])
    lo = tok.number_id(templates.BIN_MIN)
    bl = ans_logits[:, slots, lo:lo + templates.N_BINS]
    return bl.reshape(bl.shape[0], 3, 3, templates.N_BINS)
