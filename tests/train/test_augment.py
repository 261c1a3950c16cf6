"""Stage-1 augmentation (data.augment): masked answers and prompt noise, pure and seeded."""

import re

import numpy as np
import pytest

from crayon_jax.data.augment import MASK_DRAWS, Augment, augment
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import templates, text
from crayon_jax.train.config import get_config
from crayon_jax.types import Prompt

B = 16
_NUM = re.compile(r"-?\d+")


def _samples(seed=0):
    """B consistent samples: prompt, its stored questions (as generate writes them), answers."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, (B, 3))
    lens = rng.uniform(8, 40, (B, 3))
    off = np.stack([np.sin(ang), np.cos(ang)], -1) * lens[..., None]  # (drow, dcol)
    prompt = Prompt(contact_px=rng.uniform(20, 300, (B, 2)).astype(np.float32),
                    up_px=off[:, 0].astype(np.float32), forward_px=off[:, 1].astype(np.float32),
                    move_px=off[:, 2].astype(np.float32), valid=np.ones((B, 4), bool))
    levels = np.array([templates.LEVELS[i % 4] for i in range(B)])
    tasks = np.array([("pull", "push")[i % 2] for i in range(B)])
    row = lambda i: Prompt(*(np.asarray(x)[i] for x in (  # noqa: E731
        prompt.contact_px, prompt.up_px, prompt.forward_px, prompt.move_px, prompt.valid)))
    questions = np.array([text.question_for(row(i), levels[i], tasks[i]) for i in range(B)])
    answers = np.array([templates.answer_text(text.contact_pixel(row(i)),
                                              *rng.integers(-50, 50, (3, 3))) for i in range(B)])
    return prompt, questions, answers, levels, tasks


def _run(aug, seed=7, samples=None):
    prompt, q, a, lv, t = samples or _samples()
    return augment(np.random.default_rng(seed), aug, prompt, q, a, lv, t)


def _same_prompt(x, y):
    return all(np.array_equal(np.asarray(u), np.asarray(v)) for u, v in zip(
        (x.contact_px, x.up_px, x.forward_px, x.move_px, x.valid),
        (y.contact_px, y.up_px, y.forward_px, y.move_px, y.valid), strict=True))


def test_masked_answer_hand_worked_and_tokenised():
    a = templates.answer_text((12, 300), [1, 2, 3], [-4, -5, -6], [7, 8, 49])
    m = templates.masked_answer(a, [1, 4, 10, 4])
    assert m == ("The contact point is at (12, <mask>), the gripper z-axis 3D direction is "
                 "[1, 2, <mask>], the gripper y-axis 3D direction is [-4, -5, -6], and the "
                 "moving 3D direction is [7, 8, <mask>].")
    assert templates.masked_answer(a, []) == a
    tok = get_tokenizer()
    ids = tok.encode(m)
    assert tok.decode(ids) == m and ids.count(tok.mask_id) == 3
    # The mask token sits after the numbers: no earlier id moved, the vocabulary size held.
    assert tok.mask_id == tok.num_end == tok.number_id(335) + 1 and tok.vocab_size == 512
    assert len(tok.prompt_ids(m)) <= tok.max_prompt_len()
    with pytest.raises(IndexError):
        templates.masked_answer(a, [11])
    with pytest.raises(templates.AnswerParseError):
        templates.masked_answer("not an answer", [0])


def test_off_changes_nothing():
    prompt, q, a, lv, t = s = _samples()
    drawn, q2 = _run(Augment(), samples=s)
    assert _same_prompt(drawn, prompt) and np.array_equal(q2, q)
    # The stored questions are what question_for rebuilds from the clean prompt, so a
    # rebuilt question differs from the stored one only through the noise.
    assert not Augment().on and Augment(mask_answer_frac=0.25).on


def test_masked_answers_are_the_answer_with_1_to_3_numbers_masked():
    prompt, q, a, _, _ = s = _samples()
    drawn, q2 = _run(Augment(mask_answer_frac=1.0), samples=s)
    assert _same_prompt(drawn, prompt)  # the image is untouched
    for masked, ans in zip(q2, a, strict=True):
        k = masked.count(templates.MASK)
        assert 1 <= k <= MASK_DRAWS
        # Slot by slot: masked or the answer's number; the words are the answer's.
        got = re.findall(r"<mask>|-?\d+(?!D)", masked)
        want = _NUM.findall(ans.replace("3D", ""))
        assert len(got) == len(want) == 11
        assert all(g in (templates.MASK, w) for g, w in zip(got, want, strict=True))
        assert re.sub(r"<mask>|-?\d+(?!D)", "#", masked) == re.sub(r"-?\d+(?!D)", "#", ans)
    # 25 %: about a quarter of many draws, exactly reproducible.
    many = [_run(Augment(mask_answer_frac=0.25), seed=i)[1] for i in range(20)]
    share = np.mean([templates.MASK in x for qs in many for x in qs])
    assert 0.15 < share < 0.35
    again = [_run(Augment(mask_answer_frac=0.25), seed=i)[1] for i in range(20)]
    assert all(np.array_equal(x, y) for x, y in zip(many, again, strict=True))


def test_noise_moves_strokes_and_their_question_numbers_only():
    prompt, q, a, lv, t = s = _samples()
    aug = Augment(noise_frac=0.5, noise_low=0.2, noise_high=0.4)
    drawn, q2 = _run(aug, samples=s)
    np.testing.assert_array_equal(drawn.contact_px, prompt.contact_px)
    np.testing.assert_array_equal(drawn.valid, prompt.valid)
    moved = ~np.isclose(np.asarray(drawn.up_px), prompt.up_px).all(-1)
    assert 0 < moved.sum() < B  # about half
    for name in ("up_px", "forward_px", "move_px"):
        v, w = np.asarray(getattr(prompt, name)), np.asarray(getattr(drawn, name))
        np.testing.assert_array_equal(w[~moved], v[~moved])
        # perp mode: the length is kept, the direction turns by atan(u), u in [0.2, 0.4]
        np.testing.assert_allclose(np.linalg.norm(w, axis=-1), np.linalg.norm(v, axis=-1),
                                   rtol=1e-4)
        cos = np.sum(v * w, -1) / np.linalg.norm(v, axis=-1) ** 2
        turn = np.degrees(np.arccos(np.clip(cos[moved], -1, 1)))
        assert turn.min() > np.degrees(np.arctan(0.2)) - 0.01
        assert turn.max() < np.degrees(np.arctan(0.4)) + 0.01
    for i in range(B):
        if not moved[i] or lv[i] == "a":  # level (a) shows no stroke numbers
            assert q2[i] == q[i]
        else:  # same words, numbers of the noisy strokes
            assert _NUM.sub("#", q2[i]) == _NUM.sub("#", q[i])
            row = Prompt(*(np.asarray(x)[i] for x in (
                drawn.contact_px, drawn.up_px, drawn.forward_px, drawn.move_px, drawn.valid)))
            assert q2[i] == text.question_for(row, lv[i], t[i])
    assert any(q2[i] != q[i] for i in range(B) if moved[i] and lv[i] != "a")
    # Deterministic for a seed; the mask draws are the same with the noise on or off.
    d2, q3 = _run(aug, samples=s)
    assert _same_prompt(d2, drawn) and np.array_equal(q3, q2)
    both = _run(Augment(mask_answer_frac=0.5, noise_frac=0.5), samples=s)[1]
    mask_only = _run(Augment(mask_answer_frac=0.5), samples=s)[1]
    assert [templates.MASK in x for x in both] == [templates.MASK in x for x in mask_only]


def test_train_config_fields_and_validation():
    cfg = get_config("cpu")
    assert not cfg.augment().on and cfg.visual_prompt
    aug = get_config("cpu", mask_answer_frac=0.25, prompt_noise_frac=0.3).augment()
    assert aug == Augment(mask_answer_frac=0.25, noise_frac=0.3)
    with pytest.raises(ValueError, match="mask_answer_frac"):
        get_config("cpu", mask_answer_frac=1.5)
    with pytest.raises(ValueError, match="noise_mode"):
        get_config("cpu", prompt_noise_mode="nope")
