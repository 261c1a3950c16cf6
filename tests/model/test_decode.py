"""Constrained decoding: always parses (random and adversarial weights), both decoders agree."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax.model import config as mc
from crayon_jax.model import decode
from crayon_jax.model import tokenizer as tk
from crayon_jax.model.policy import make_policy_fn, trim_prompt
from crayon_jax.prompts import templates

TINY = mc.get_config("tiny")
# One ViT and one LM layer: the decoders' bookkeeping is depth-independent and compiles in
# about half the time of ``tiny``.
SHALLOW = dataclasses.replace(TINY, vit_depth=1, lm_depth=1)


def _parse_all(pred):
    out = []
    for text in decode.answer_texts(pred.answer_tokens):
        out.append(templates.parse_answer(text))  # raises AnswerParseError if unparsable
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_weights_always_parse(seed):
    model = TINY.create(jax.random.key(seed))
    obs = TINY.fake_obs(6, key=jax.random.key(seed))
    pred = make_policy_fn(model)(obs)
    answers = _parse_all(pred)
    assert np.all(pred.ok)
    # the parsed text and the in-graph prediction agree
    for a, rc, bins in zip(answers, np.asarray(pred.contact_px), np.asarray(pred.bins),
                           strict=True):
        np.testing.assert_array_equal(np.floor(rc), a.contact_rc)
        np.testing.assert_array_equal(bins, [*a.up, *a.left, *a.move])


def test_adversarial_head_still_parses():
    """A head whose unconstrained argmax is a forbidden token everywhere cannot break it."""
    model = TINY.create(jax.random.key(4))
    k = model.lm["head"].kernel
    # logits of PAD and BOS are +-50 * sum(h): one of the two dominates at every position
    k[...] = k[...].at[:, tk.PAD].set(50.0).at[:, tk.BOS].set(-50.0)
    obs = TINY.fake_obs(4)
    pred = make_policy_fn(model)(obs)
    L = obs.tokens.shape[1]
    seq = jnp.concatenate([obs.tokens, pred.answer_tokens], 1)
    free = np.argmax(model(obs.image, seq, jnp.ones(seq.shape, bool), L - 1), -1)[:, :-1]
    assert np.mean(np.isin(free, [tk.PAD, tk.BOS])) > 0.9  # unconstrained decoding fails
    _parse_all(pred)
    assert np.all(pred.ok) and not np.any(np.isin(pred.answer_tokens, [tk.PAD, tk.BOS]))


def test_jump_equals_stepwise_and_no_recompile():
    model = TINY.create(jax.random.key(5))
    obs = TINY.fake_obs(5)
    jump = make_policy_fn(model)
    step = make_policy_fn(model, stepwise=True)
    a, b = jump(obs), step(obs)
    np.testing.assert_array_equal(a.answer_tokens, b.answer_tokens)
    obs2 = TINY.fake_obs(5, key=jax.random.key(9))
    jump(obs2)
    assert jump.jitted._cache_size() == 1  # same shapes: compiled once


def test_prediction_from_ids_hand_worked():
    tok = tk.get_tokenizer()
    text = templates.answer_text((10, 20), [49, 0, -50], [0, 24, 0], [-1, -1, -1])
    ids = jnp.asarray([tok.answer_ids(text)], jnp.int32)
    p = decode.prediction_from_ids(ids)
    np.testing.assert_allclose(p.contact_px, [[10.5, 20.5]])
    up = np.array([0.99, 0.01, -0.99])
    np.testing.assert_allclose(p.up[0], up / np.linalg.norm(up), rtol=1e-6)
    np.testing.assert_allclose(p.forward[0], [0.01 / 0.49, 1.0, 0.01 / 0.49] /
                               np.linalg.norm([0.01 / 0.49, 1.0, 0.01 / 0.49]), rtol=1e-5)
    np.testing.assert_allclose(p.move_dir[0], -np.ones(3) / np.sqrt(3), rtol=1e-6)
    assert bool(p.ok[0])
    bad = ids.at[0, 0].set(tk.PAD)
    assert not bool(decode.prediction_from_ids(bad).ok[0])


def test_trimmed_prompt_same_logits_and_answers():
    model = TINY.create(jax.random.key(6))
    obs = TINY.fake_obs(6, levels="a")  # the shortest prompts: most columns are padding
    short = trim_prompt(obs)
    L, Ls = obs.tokens.shape[1], short.tokens.shape[1]
    longest = int(np.asarray(obs.token_mask).sum(1).max())
    assert longest <= Ls < L and Ls % 8 == 0 and Ls - longest < 8
    # teacher-forced logits of the answer positions: the cut changes no position or key
    ans = make_policy_fn(model, trim=False)(obs).answer_tokens
    full = model(obs.image, jnp.concatenate([obs.tokens, ans], 1),
                 jnp.concatenate([obs.token_mask, jnp.ones(ans.shape, bool)], 1), L - 1)
    cut = model(short.image, jnp.concatenate([short.tokens, ans], 1),
                jnp.concatenate([short.token_mask, jnp.ones(ans.shape, bool)], 1), Ls - 1)
    np.testing.assert_allclose(np.asarray(cut), np.asarray(full), rtol=1e-4, atol=1e-4)
    policy = make_policy_fn(model)
    np.testing.assert_array_equal(policy(obs).answer_tokens, ans)
    policy(TINY.fake_obs(6, key=jax.random.key(3), levels="a"))
    assert policy.jitted._cache_size() == 1  # same level, same kept length: one compile
    mixed = TINY.fake_obs(4)  # level (d) rows keep (nearly) the whole prompt
    assert trim_prompt(mixed).tokens.shape[1] >= int(np.asarray(mixed.token_mask).sum(1).max())
    bad = obs.replace(token_mask=obs.token_mask.at[:, 0].set(True))
    with pytest.raises(ValueError, match="left-padded"):
        trim_prompt(bad)


def test_inference_attention_choice_and_kernel_swap():
    from crayon_jax.model.policy import inference_attn

    small = mc.get_config("small")  # bfloat16
    assert inference_attn(small, "auto", backend="gpu") == "cudnn"
    assert inference_attn(small, "auto", backend="cpu") == "einsum"
    assert inference_attn(TINY, "auto", backend="gpu") == "einsum"  # float32: no cuDNN path
    assert inference_attn(small, None, backend="gpu") == "einsum"
    assert inference_attn(small, "xla") == "xla"
    # Swapping the kernel rebuilds the inference model with the same params: same answers.
    model = TINY.create(jax.random.key(4))
    obs = TINY.fake_obs(4, key=jax.random.key(5))
    einsum = make_policy_fn(model, attn=None)(obs).answer_tokens
    swapped = make_policy_fn(model, attn="xla")
    np.testing.assert_array_equal(swapped(obs).answer_tokens, einsum)
    assert model.cfg.attn_impl == "einsum"  # the trained model is left as it was


@pytest.mark.gpu
def test_cudnn_attention_matches_einsum_on_gpu():
    """On a GPU: the ``small`` model's teacher-forced logits under cuDNN flash attention match
    the einsum kernel within bf16 rounding (the kernel the policy picks there). Run with
    ``JAX_PLATFORMS=cuda pytest -m gpu`` (the test set-up defaults JAX to the CPU)."""
    import dataclasses

    if jax.default_backend() != "gpu":
        pytest.skip("needs a GPU")
    cfg = mc.get_config("small")
    model = cfg.create(jax.random.key(0))
    from flax import nnx

    fast = dataclasses.replace(cfg, attn_impl="cudnn").load(nnx.state(model, nnx.Param))
    obs = cfg.fake_obs(16, key=jax.random.key(1))
    ans = make_policy_fn(model, attn=None)(obs).answer_tokens
    toks = jnp.concatenate([obs.tokens, ans], 1)
    mask = jnp.concatenate([obs.token_mask, jnp.ones(ans.shape, bool)], 1)
    L = obs.tokens.shape[1]
    ref = np.asarray(model(obs.image, toks, mask, L - 1), np.float32)
    got = np.asarray(fast(obs.image, toks, mask, L - 1), np.float32)
    rel = float(np.abs(got - ref).max() / np.abs(ref).max())
    same = float(np.mean(np.argmax(got, -1) == np.argmax(ref, -1)))
    print(f"cudnn vs einsum: max |diff| / max |logit| = {rel:.4f}, same argmax {same:.3f}")
    assert rel <= 0.05, rel


def test_answer_log_likelihood_matches_the_teacher_forced_forward():
    """The cached scorer equals log-softmax over each slot's allowed numbers of the plain
    (training) forward pass, summed over the 11 slots; K candidates score independently."""
    tok = tk.get_tokenizer()
    model = TINY.create(jax.random.key(7))
    obs = TINY.fake_obs(2, key=jax.random.key(3))
    greedy = np.asarray(make_policy_fn(model, trim=False)(obs).answer_tokens)  # [2, N]
    other = greedy.copy()
    g = tok.grammar
    lo, hi = tok.number_range(int(g.slot_kind[g.slot_pos[3]]))
    other[:, g.slot_pos[3]] = np.where(greedy[:, g.slot_pos[3]] < hi, greedy[:, g.slot_pos[3]] + 1,
                                       lo)
    cands = np.stack([greedy, other], 1)  # [B=2, K=2, N]
    got = np.asarray(jax.jit(decode.answer_log_likelihood)(model, obs, jnp.asarray(cands)))
    allow = decode.allowed_table(tok)
    L = obs.tokens.shape[1]
    for k in range(2):
        tokens = jnp.concatenate([obs.tokens, jnp.asarray(cands[:, k])], 1)
        mask = jnp.concatenate([obs.token_mask, jnp.ones(cands[:, k].shape, bool)], 1)
        logits = np.asarray(model(obs.image, tokens, mask, L - 1))[:, :g.length]
        logits = np.where(allow[None], logits, -np.inf)
        logp = logits - np.log(np.exp(logits - logits.max(-1, keepdims=True)).sum(
            -1, keepdims=True)) - logits.max(-1, keepdims=True)
        ref = np.take_along_axis(logp, cands[:, k][..., None], -1)[..., 0][:, g.slot_pos]
        np.testing.assert_allclose(got[:, k], ref.sum(-1), rtol=1e-4, atol=1e-4)
    assert np.all(got <= 0)
    assert np.all(got[:, 0] != got[:, 1])  # the changed slot changes the score


def test_sampled_answers_parse_and_score_as_the_teacher_forced_scorer():
    """Constrained samples obey the grammar, their running score equals
    ``answer_log_likelihood`` of the same ids, a key repeats its sample, and a near-zero
    temperature gives the greedy answer."""
    model = SHALLOW.create(jax.random.key(11))
    obs = SHALLOW.fake_obs(4, key=jax.random.key(2))
    scored = jax.jit(decode.decode_scored)  # key and temperature traced: one compile
    ids, ll = scored(model, obs, jax.random.key(0), 1.0)
    pred = decode.prediction_from_ids(ids)
    assert np.all(pred.ok)
    _parse_all(pred)
    ref = np.asarray(jax.jit(decode.answer_log_likelihood)(model, obs, ids[:, None]))[:, 0]
    np.testing.assert_allclose(np.asarray(ll), ref, rtol=1e-4, atol=1e-4)
    again, _ = scored(model, obs, jax.random.key(0), 1.0)
    np.testing.assert_array_equal(ids, again)
    other, _ = scored(model, obs, jax.random.key(1), 1.0)
    assert np.any(np.asarray(other) != np.asarray(ids))  # random weights: ~flat slots
    cold, _ = scored(model, obs, jax.random.key(1), 1e-4)
    np.testing.assert_array_equal(cold, jax.jit(decode.decode_jump)(model, obs))


def test_best_of_n_keeps_the_highest_scored_candidate():
    from crayon_jax.model.policy import make_best_of_n_fn

    model = SHALLOW.create(jax.random.key(12))
    obs = SHALLOW.fake_obs(3, key=jax.random.key(4))
    greedy = make_policy_fn(model)(obs)
    one, ll1 = make_best_of_n_fn(model, 1)(obs, jax.random.key(0))
    np.testing.assert_array_equal(one.answer_tokens, greedy.answer_tokens)
    best, ll = make_best_of_n_fn(model, 6, temperature=1.5)(obs, jax.random.key(0))
    ll = np.asarray(ll)
    assert ll.shape == (3, 6)
    np.testing.assert_allclose(ll[:, 0], np.asarray(ll1)[:, 0], rtol=1e-5)  # candidate 0 = greedy
    kept = np.asarray(jax.jit(decode.answer_log_likelihood)(model, obs,
                                                            best.answer_tokens[:, None]))
    np.testing.assert_allclose(kept[:, 0], ll.max(1), rtol=1e-4, atol=1e-4)
    assert np.all(np.asarray(best.ok))


def test_stepwise_candidates_equal_jump_best_of_n():
    """The stepwise best-of-N (one prefill, its cache shared by the candidates, one token a
    scan step) draws the jump decoder's samples (same per-slot keys and rows) and keeps the
    same answers; its running scores equal the teacher-forced scorer's."""
    from crayon_jax.model.policy import make_best_of_n_fn

    model = SHALLOW.create(jax.random.key(13))
    obs = SHALLOW.fake_obs(3, key=jax.random.key(5))
    key = jax.random.key(3)
    jump, ll_j = make_best_of_n_fn(model, 5, temperature=1.5)(obs, key)
    step, ll_s = make_best_of_n_fn(model, 5, temperature=1.5, stepwise=True)(obs, key)
    np.testing.assert_array_equal(step.answer_tokens, jump.answer_tokens)
    np.testing.assert_allclose(np.asarray(ll_s), np.asarray(ll_j), rtol=1e-4, atol=1e-4)
    ids, ll = jax.jit(decode.decode_candidates_stepwise, static_argnums=2)(
        model, obs, 5, key, 1.5)
    assert ids.shape == (3, 5, tk.get_tokenizer().grammar.length)
    assert len({tuple(r) for r in np.asarray(ids).reshape(15, -1)}) > 3  # samples differ
    ref = jax.jit(decode.answer_log_likelihood)(model, obs, ids)
    np.testing.assert_allclose(np.asarray(ll), np.asarray(ref), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(ids[:, 0], jax.jit(decode.decode_jump)(model, obs))
