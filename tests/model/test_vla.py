"""VLA: shapes for every preset, zero-init adapters, load, freeze filter, cache consistency."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx
from synth import synth_samples

from crayon_jax.model import config as mc
from crayon_jax.model import decode, layers
from crayon_jax.model import tokenizer as tk
from crayon_jax.model.freeze import path_str, trainable_paths
from crayon_jax.model.policy import make_policy_fn
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.train.step import LossWeights, batch_from_loader, make_train_step
from crayon_jax.types import PosePrediction

TINY = mc.get_config("tiny")
NO_ADAPTERS = dataclasses.replace(TINY, lora_rank=0, adapter_len=0)


@pytest.fixture(scope="module")
def tiny_model():
    return TINY.create(jax.random.key(0))


def _check_prediction(pred: PosePrediction, B: int, N: int):
    assert pred.contact_px.shape == (B, 2) and pred.contact_px.dtype == jnp.float32
    for d in (pred.up, pred.forward, pred.move_dir):
        assert d.shape == (B, 3) and d.dtype == jnp.float32
    assert pred.ok.shape == (B,) and pred.ok.dtype == jnp.bool_
    assert pred.answer_tokens.shape == (B, N) and pred.answer_tokens.dtype == jnp.int32
    assert pred.bins.shape == (B, 9) and pred.bins.dtype == jnp.int32


def test_tiny_shapes(tiny_model):
    obs = TINY.fake_obs(3)
    assert obs.image.shape == (3, 336, 336, 3) and obs.image.dtype == jnp.uint8
    assert obs.tokens.shape == obs.token_mask.shape == (3, TINY.max_prompt_len)
    logits = tiny_model(obs.image, obs.tokens, obs.token_mask)
    assert logits.shape == (3, TINY.max_prompt_len, TINY.vocab_size)
    assert logits.dtype == jnp.float32 and np.all(np.isfinite(logits))
    pred = make_policy_fn(tiny_model, TINY)(obs)
    _check_prediction(pred, 3, TINY.answer_len)
    assert np.all(pred.ok)
    np.testing.assert_allclose(np.linalg.norm(pred.up, axis=-1), 1.0, rtol=1e-5)


@pytest.mark.parametrize("name", ["small", "base"])
def test_preset_shapes_abstract(name):
    cfg = mc.get_config(name)
    graphdef, state = nnx.split(cfg.abstract())
    n = sum(int(np.prod(v.get_value().shape)) for _, v in nnx.to_flat_state(state))
    lo, hi = {"small": (20e6, 50e6), "base": (300e6, 400e6)}[name]
    assert lo <= n <= hi, n

    def policy(state, obs):
        m = nnx.merge(graphdef, state)
        return decode.prediction_from_ids(decode.decode_jump(m, obs))

    pred = jax.eval_shape(policy, state, cfg.inputs_spec(4))
    _check_prediction(pred, 4, cfg.answer_len)
    logits = jax.eval_shape(lambda s, o: nnx.merge(graphdef, s)(o.image, o.tokens,
                                                                o.token_mask),
                            state, cfg.inputs_spec(2))
    assert logits.shape == (2, cfg.max_prompt_len, cfg.vocab_size)


def _forward(model, obs):
    return model(obs.image, obs.tokens, obs.token_mask)


def test_zero_init_adapters_are_bitwise_identity():
    base = NO_ADAPTERS.create(jax.random.key(1))
    adapted = TINY.create(jax.random.key(2))
    nnx.update(adapted, nnx.state(base))  # same base weights, fresh zero-init adapters
    obs = TINY.fake_obs(2)
    ref = np.asarray(_forward(base, obs))
    np.testing.assert_array_equal(np.asarray(_forward(adapted, obs)), ref)
    np.testing.assert_array_equal(make_policy_fn(adapted)(obs).answer_tokens,
                                  make_policy_fn(base)(obs).answer_tokens)
    # the adapters are live: non-zero LoRA B or gate changes the output
    blk = adapted.lm["blocks"][1]
    blk.mlp.w2.lora_b[...] = jnp.full(blk.mlp.w2.lora_b.shape, 0.1)
    assert not np.array_equal(np.asarray(_forward(adapted, obs)), ref)
    blk.mlp.w2.lora_b[...] = jnp.zeros(blk.mlp.w2.lora_b.shape)
    np.testing.assert_array_equal(np.asarray(_forward(adapted, obs)), ref)
    blk.attn.adapter_gate[...] = jnp.full(blk.attn.adapter_gate.shape, 0.5)
    assert not np.array_equal(np.asarray(_forward(adapted, obs)), ref)


def test_load_checks_tree(tiny_model):
    obs = TINY.fake_obs(1)
    state = nnx.state(tiny_model)
    loaded = TINY.load(state)
    np.testing.assert_array_equal(_forward(loaded, obs), _forward(tiny_model, obs))
    # a base checkpoint loads into an adapter model when adapters may be missing
    base = NO_ADAPTERS.create(jax.random.key(1))
    ad = TINY.load(nnx.state(base), missing_ok=mc.TRAIN_ADAPTERS)
    np.testing.assert_array_equal(_forward(ad, obs), _forward(base, obs))
    with pytest.raises(ValueError, match="missing"):
        TINY.load(nnx.state(base))
    with pytest.raises(ValueError, match="unexpected"):
        NO_ADAPTERS.load(state)
    wide = dataclasses.replace(TINY, lm_mlp=96)
    with pytest.raises(ValueError, match="lm/blocks/0/mlp/w1/kernel"):
        wide.load(state)


def test_freeze_filter_selects_adapters_and_head(tiny_model):
    paths = trainable_paths(tiny_model, mc.TRAIN_ADAPTERS)
    assert "lm/head/kernel" in paths
    assert all(p == "lm/head/kernel" or p.rsplit("/", 1)[-1] in
               ("lora_a", "lora_b", "adapter_prompt", "adapter_gate") for p in paths)
    base_paths = trainable_paths(tiny_model, mc.TRAIN_BASE)
    assert not set(paths) & set(base_paths) - {"lm/head/kernel"}
    assert any(p.startswith("vit/") for p in base_paths)


def test_finetune_step_changes_only_selected_params():
    cfg = dataclasses.replace(TINY, trainable=mc.TRAIN_ADAPTERS)
    model = cfg.create(jax.random.key(3))
    before = {path_str(p): np.asarray(v.get_value())
              for p, v in nnx.to_flat_state(nnx.state(model))}
    batch = batch_from_loader(synth_samples(4, seed=5), cfg.max_prompt_len)
    step, state = make_train_step(model, optax.adam(1e-2), weights=LossWeights.from_config(cfg),
                                  trainable=cfg.trainable)
    for _ in range(2):
        state, terms = step(state, batch)
    assert int(state.step) == 2
    assert all(np.isfinite(float(v)) for v in terms.values())
    assert float(terms["proj"]) > 0 and float(terms["ortho"]) > 0  # level (d): all 3 strokes
    after = {path_str(p): np.asarray(v.get_value())
             for p, v in nnx.to_flat_state(nnx.state(state.model()))}
    selected = set(trainable_paths(model, cfg.trainable))
    changed = {p for p in before if not np.array_equal(before[p], after[p])}
    assert changed <= selected, changed - selected
    assert "lm/head/kernel" in changed
    assert any(p.endswith("lora_b") for p in changed)
    assert any(p.endswith("adapter_gate") for p in changed)


COPY = dataclasses.replace(TINY, vit_depth=1, lm_depth=1, copy_head=True)


@pytest.mark.parametrize("cfg", [TINY, COPY], ids=["plain", "copy_head"])
def test_cached_extend_matches_teacher_forcing(cfg):
    model = cfg.create(jax.random.key(1))
    obs = cfg.fake_obs(2)
    L = obs.tokens.shape[1]
    ans = make_policy_fn(model)(obs).answer_tokens
    np.testing.assert_array_equal(ans, make_policy_fn(model, stepwise=True)(obs).answer_tokens)
    seq = jnp.concatenate([obs.tokens, ans], 1)
    mask = jnp.concatenate([obs.token_mask, jnp.ones(ans.shape, bool)], 1)
    full = model(obs.image, seq, mask)
    if cfg.copy_head:
        np.testing.assert_allclose(np.exp(full).sum(-1), 1.0, atol=1e-5)  # log-probabilities
    state = model.init_state(obs.image, seq.shape[1])
    lg1, state = model.extend(state, obs.tokens, obs.token_mask, 0)
    lg2, state = model.extend(state, ans[:, :5], jnp.ones((2, 5), bool), L)
    np.testing.assert_allclose(lg1[:, -1], full[:, L - 1], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(lg2, full[:, L:L + 5], rtol=1e-4, atol=1e-4)
    # logits_from computes the same rows
    part = model(obs.image, seq, mask, L - 1)
    np.testing.assert_allclose(part, full[:, L - 1:], rtol=1e-5, atol=1e-5)


def test_sdpa_impls_agree_and_mask():
    key = jax.random.key(3)
    kq, kk, kv = jax.random.split(key, 3)
    q = jax.random.normal(kq, (2, 3, 2, 8))
    k = jax.random.normal(kk, (2, 5, 2, 8))
    v = jax.random.normal(kv, (2, 5, 2, 8))
    allowed = jnp.array([[True, True, False, False, False]] * 3)[None].repeat(2, 0)
    allowed = allowed.at[1, :, 4].set(True)
    ref = layers.sdpa(q, k, v, allowed, "einsum")
    np.testing.assert_allclose(layers.sdpa(q, k, v, allowed, "xla"), ref, rtol=1e-5, atol=1e-5)
    # hand-worked: one visible key -> its value; masked keys never contribute
    one = jnp.zeros((2, 3, 5), bool).at[:, :, 1].set(True)
    np.testing.assert_allclose(layers.sdpa(q, k, v, one, "einsum"),
                               jnp.broadcast_to(v[:, 1:2], q.shape), rtol=1e-6)
    v_poison = v.at[0, 2:4].set(1e6)
    np.testing.assert_allclose(layers.sdpa(q, k, v_poison, allowed, "einsum")[0], ref[0],
                               rtol=1e-6)


def test_attn_impl_is_validated_and_loads_across_impls(tiny_model):
    with pytest.raises(ValueError, match="attn_impl"):
        dataclasses.replace(TINY, attn_impl="flash")
    other = dataclasses.replace(TINY, attn_impl="xla").load(nnx.state(tiny_model, nnx.Param))
    obs = TINY.fake_obs(2)
    np.testing.assert_allclose(other(obs.image, obs.tokens, obs.token_mask),
                               tiny_model(obs.image, obs.tokens, obs.token_mask),
                               rtol=1e-4, atol=1e-4)


def test_merge_lora_folds_adapters():
    from crayon_jax.model.policy import merge_lora

    model = TINY.create(jax.random.key(1))
    # zero lora_b: the fold is exact
    obs = TINY.fake_obs(2)
    merged = merge_lora(model)
    assert merged.cfg.lora_rank == 0
    assert not any(p.endswith(("lora_a", "lora_b")) for p in trainable_paths(merged, ".*"))
    ref = model(obs.image, obs.tokens, obs.token_mask)
    np.testing.assert_array_equal(merged(obs.image, obs.tokens, obs.token_mask), ref)
    # non-zero LoRA: same function up to float32 rounding, and the policy answers the same
    for path, var in nnx.to_flat_state(nnx.state(model, nnx.Param)):
        if path[-1] == "lora_b":
            var.set_value(0.05 * jax.random.normal(jax.random.key(len(path)), var.shape))
    ref0, ref = ref, model(obs.image, obs.tokens, obs.token_mask)
    assert float(jnp.max(jnp.abs(ref - ref0))) > 1e-3  # the LoRA now changes the output
    np.testing.assert_allclose(merge_lora(model)(obs.image, obs.tokens, obs.token_mask), ref,
                               rtol=1e-4, atol=1e-4)
    a = make_policy_fn(model, fold_lora=False)(obs).answer_tokens
    b = make_policy_fn(model)(obs).answer_tokens
    np.testing.assert_array_equal(a, b)



def test_copy_head_hand_worked():
    """Gate shut (bias -60) and a zero query: each row's distribution is the histogram of the
    number tokens among the real tokens up to it (before the first number: the plain head's
    softmax); gate open (+60): the plain head's softmax everywhere."""
    tok = get_tokenizer()
    lo, hi = tok.number_id(tk.NUM_MIN), tok.number_id(tk.NUM_MAX)
    model = COPY.create(jax.random.key(2))
    # the copy head is built after every other param: the same key gives the same base
    plain = dataclasses.replace(COPY, copy_head=False).create(jax.random.key(2))
    obs = COPY.fake_obs(2, key=jax.random.key(4))
    base = np.asarray(jax.nn.softmax(plain(obs.image, obs.tokens, obs.token_mask), -1))
    model.copy["q"].kernel[...] = jnp.zeros_like(model.copy["q"].kernel[...])
    model.copy["gate"].bias[...] = jnp.full((1,), -60.0)
    p = np.exp(np.asarray(model(obs.image, obs.tokens, obs.token_mask)))
    ids, mask = np.asarray(obs.tokens), np.asarray(obs.token_mask)
    is_num = mask & (ids >= lo) & (ids <= hi)
    for b in range(2):
        first = int(np.argmax(is_num[b]))
        np.testing.assert_allclose(p[b, first - 1], base[b, first - 1], atol=1e-5)
        for t in (first, first + 3, ids.shape[1] - 1):
            prev = ids[b, :t + 1][is_num[b, :t + 1]]
            want = np.bincount(prev, minlength=p.shape[-1]) / len(prev)
            np.testing.assert_allclose(p[b, t], want, atol=1e-6)
    model.copy["gate"].bias[...] = jnp.full((1,), 60.0)
    np.testing.assert_allclose(np.exp(np.asarray(model(obs.image, obs.tokens, obs.token_mask))),
                               base, atol=1e-5)
