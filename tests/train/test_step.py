"""train.step: loader dict -> TrainBatch, stroke masks per level, slot hits, masked means."""

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import templates
from crayon_jax.train.step import batch_from_loader, masked_mean, slot_hits

L = 170


def _loader_dict(levels, valid):
    B = len(levels)
    rng = np.random.default_rng(0)
    ans = [templates.answer_text((10 + i, 20 + i), *rng.integers(-50, 50, (3, 3)))
           for i in range(B)]
    qs = [templates.question_text(lv, (10 + i, 20 + i), [1, 2], [3, 4], [5, 6])
          for i, lv in enumerate(levels)]
    return dict(image=np.zeros((B, 336, 336, 3), np.uint8), question=np.array(qs),
                answer=np.array(ans), level=np.array(levels), valid=np.array(valid),
                K=np.tile(np.eye(3, dtype=np.float32), (B, 1, 1)),
                pose_cam=rng.normal(size=(B, 4, 3)).astype(np.float32),
                contact_px=np.full((B, 2), 50.0, np.float32),
                up_px=np.ones((B, 2), np.float32), forward_px=np.ones((B, 2), np.float32),
                move_px=np.ones((B, 2), np.float32), prompt_valid=np.ones((B, 4), bool))


def test_batch_from_loader_layout_and_level_masks():
    d = _loader_dict(["a", "b", "c", "d"], [True, True, True, False])
    b = batch_from_loader(d, L)
    tok = get_tokenizer()
    N = tok.grammar.length
    assert b.tokens.shape == b.token_mask.shape == (4, L + N) and b.answer.shape == (4, N)
    assert b.prompt_len == L
    np.testing.assert_array_equal(b.tokens[:, L:], b.answer)
    assert tok.decode(b.answer[1]) == d["answer"][1]
    assert tok.decode(b.tokens[2, :L]) == templates.wrap(d["question"][2])
    obs = b.observation()
    assert obs.tokens.shape == (4, L) and bool(obs.token_mask[:, -1].all())
    # (a) shows the dot only; each later level adds one stroke
    np.testing.assert_array_equal(b.prompt.valid, np.tril(np.ones((4, 4), bool)))
    np.testing.assert_array_equal(b.contact_cam, d["pose_cam"][:, 0])
    np.testing.assert_array_equal(b.valid, [True, True, True, False])


def test_slot_hits_only_number_slots_count():
    d = _loader_dict(["d", "d"], [True, True])
    b = batch_from_loader(d, L)
    V = get_tokenizer().vocab_size
    logits = jax.nn.one_hot(b.answer, V) * 10.0
    assert bool(slot_hits(logits, b.answer).all())
    g = get_tokenizer().grammar
    forced = int(np.flatnonzero(g.slot_kind == 0)[0])
    # a wrong forced-position argmax does not matter: decoding forces that token
    bad_forced = logits.at[:, forced].set(jax.nn.one_hot(5, V) * 10.0)
    assert bool(slot_hits(bad_forced, b.answer).all())
    # a wrong number at slot 4 of example 1 does, and only there
    s = int(g.slot_pos[4])
    other = (b.answer[1, s] + 1) if b.answer[1, s] < get_tokenizer().number_id(49) else (
        b.answer[1, s] - 1)
    bad = logits.at[1, s].set(jax.nn.one_hot(other, V) * 10.0)
    hits = np.asarray(slot_hits(bad, b.answer))
    assert hits.shape == (2, 11) and hits.sum() == 21 and not hits[1, 4]


def test_masked_mean_ignores_padding():
    x = jnp.array([1.0, 3.0, 100.0])
    np.testing.assert_allclose(masked_mean(x, jnp.array([True, True, False])), 2.0)
    np.testing.assert_allclose(masked_mean(x, jnp.zeros(3, bool)), 0.0)


def test_train_config_rejects_bad_schedule():
    import pytest

    from crayon_jax.train.config import get_config

    assert get_config("debug", steps=21).warmup == 20
    with pytest.raises(ValueError, match="warmup"):
        get_config("debug", steps=10)  # warmup 20 >= steps: would fail inside optax
    assert get_config("debug", steps=10, warmup=2).steps == 10
    with pytest.raises(ValueError, match="steps"):
        get_config("debug", steps=0, warmup=0)


def test_slots_only_text_loss_averages_the_number_slots():
    import dataclasses as dc

    from crayon_jax.model import config as mc
    from crayon_jax.train.step import LossWeights, _losses_and_logits

    d = _loader_dict(["d", "c"], [True, True])
    b = batch_from_loader(d, L)
    model = dc.replace(mc.get_config("tiny"), max_prompt_len=L).create(jax.random.key(0))
    _, all_t, al = _losses_and_logits(model, b, LossWeights())
    _, slot_t, _ = _losses_and_logits(model, b, LossWeights(slots_only=True))
    g = get_tokenizer().grammar
    ce = -jnp.take_along_axis(jax.nn.log_softmax(al, -1), b.answer[..., None], -1)[..., 0]
    np.testing.assert_allclose(slot_t["text"], ce[:, g.slot_pos].mean(-1), rtol=1e-5)
    np.testing.assert_allclose(all_t["text"], ce.mean(-1), rtol=1e-5)


def test_number_features_are_smooth_and_set_in_the_model():
    import dataclasses as dc

    from crayon_jax.model import config as mc
    from crayon_jax.train.answers import init_number_tokens, number_features

    f = number_features(np.arange(-50, 336), 64)
    assert f.shape == (386, 64)
    np.testing.assert_allclose(np.mean(f * f, -1), 1.0, rtol=1e-5)
    near, far = f[60] @ f[61], f[60] @ f[260]  # values 10 vs 11, 10 vs 210
    assert near > far
    model = dc.replace(mc.get_config("tiny"), lora_rank=0, adapter_len=0).create(
        jax.random.key(0))
    init_number_tokens(model)
    tok = get_tokenizer()
    np.testing.assert_allclose(model.lm["embed"].get_value()[tok.number_id(7)],
                               number_features(np.array([7]), 64)[0], rtol=1e-6)
