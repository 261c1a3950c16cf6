"""Stage-1 training augmentation: masked-answer questions and prompt noise (seeded, pure)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from crayon_jax.prompts import noise, templates, text
from crayon_jax.types import Prompt, tree_index

MASK_DRAWS = 3  # released: 3 draws with replacement, so 1-3 distinct numbers masked
N_NUMBERS = 11  # numbers in an answer: contact row, col; z, y, moving xyz

# One compile for the [B, 2] prompt fields (op-by-op dispatch would cost more than the math).
_perturb = jax.jit(noise.perturb_prompt, static_argnames=("low", "high", "mode"))


@dataclasses.dataclass(frozen=True)
class Augment:
    """What ``augment`` changes; the default changes nothing.

    Attributes:
      mask_answer_frac: share of samples whose question is replaced by their own answer with
        1-3 numbers masked (``templates.masked_answer``); the released code's ``--mlm`` draws
        it for 25 % of samples (``reference/released_code.md`` §2).
      noise_frac: share of samples whose drawn prompt and question numbers are perturbed by
        ``prompts.noise.perturb_prompt`` (contact kept exact).
      noise_low, noise_high: its relative magnitude range (paper's study: 10-40 %).
      noise_mode: its mode ("perp": the direction turns by atan(u), "component").
    """

    mask_answer_frac: float = 0.0
    noise_frac: float = 0.0
    noise_low: float = 0.1
    noise_high: float = 0.4
    noise_mode: str = "perp"

    def __post_init__(self):
        for name in ("mask_answer_frac", "noise_frac"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"augment {name} = {getattr(self, name)} must be in [0, 1]")
        if not 0.0 <= self.noise_low <= self.noise_high:
            raise ValueError(f"augment noise range [{self.noise_low}, {self.noise_high}] must "
                             "satisfy 0 <= low <= high")
        if self.noise_mode not in noise.MODES:
            raise ValueError(f"augment noise_mode {self.noise_mode!r} not in {noise.MODES}")

    @property
    def on(self) -> bool:
        """True when some sample can change."""
        return self.mask_answer_frac > 0 or self.noise_frac > 0


def augment(rng: np.random.Generator, aug: Augment, prompt: Prompt, questions: np.ndarray,
            answers: np.ndarray, levels: np.ndarray, tasks: np.ndarray
            ) -> tuple[Prompt, np.ndarray]:
    """The prompts to draw and the questions to ask for B samples, augmented.

    Every call takes the same draws from ``rng`` whatever ``aug`` says (``[B]`` uniforms for
    the mask, ``[B, 3]`` slots, ``[B]`` uniforms for the noise, one noise key), so a seeded
    generator gives the same masks with the noise on or off and vice versa.

    Masked answers follow the released code: the question becomes the ground-truth answer
    with ``MASK_DRAWS`` of its 11 numbers drawn with replacement masked; the image is the
    sample's own (level's) drawing and the target stays the full answer. Deviation: the
    released code always draws level (d); here the level is the sample's.

    Noise moves only what the policy sees: the drawn strokes and the question's 2D numbers
    (rebuilt with ``text.question_for``). The caller keeps the clean prompt for L_P, which
    compares the answer's projection with the true strokes.

    Args:
      rng: numpy Generator (the loader seeds it from (seed, batch index)).
      aug: what to change.
      prompt: batched Prompt, fields ``[B, 2]`` float32 and ``valid [B, 4]``: the clean one.
      questions: ``[B]`` str, the level's stored question of each sample.
      answers: ``[B]`` str ground-truth answers; levels: ``[B]`` "a".."d"; tasks: ``[B]``
        "pull" | "push".

    Returns:
      ``(drawn, questions)``: Prompt ``[B, 2]`` float32 fields (the clean arrays where no noise
      applies) and ``[B]`` str.
    """
    B = len(questions)
    u_mask = rng.random(B)
    slots = rng.integers(0, N_NUMBERS, (B, MASK_DRAWS))
    u_noise = rng.random(B)
    key = jax.random.key(int(rng.integers(2**31)))
    questions = [str(q) for q in questions]  # a list: a numpy str array would truncate
    drawn = prompt
    noised = u_noise < aug.noise_frac
    if noised.any():
        noisy = _perturb(key, prompt, low=aug.noise_low, high=aug.noise_high,
                         mode=aug.noise_mode)
        pick = lambda a, b: np.where(noised[:, None], np.asarray(a, np.float32), b)  # noqa: E731
        drawn = prompt.replace(up_px=pick(noisy.up_px, prompt.up_px),
                               forward_px=pick(noisy.forward_px, prompt.forward_px),
                               move_px=pick(noisy.move_px, prompt.move_px))
        for i in np.flatnonzero(noised):
            questions[i] = text.question_for(tree_index(drawn, i), str(levels[i]),
                                             str(tasks[i]))
    for i in np.flatnonzero(u_mask < aug.mask_answer_frac):
        questions[i] = templates.masked_answer(str(answers[i]), slots[i])
    return drawn, np.array(questions)
