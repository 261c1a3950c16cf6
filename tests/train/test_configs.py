"""Named train configs: no_prompt, cpu_aug and the paper_small stages; CLI overrides."""

import dataclasses

import pytest

from crayon_jax.model import config as mc
from crayon_jax.train import loop
from crayon_jax.train.config import CONFIGS, get_config, parse_overrides
from crayon_jax.train.step import LossWeights


def _diff(a, b):
    return {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)}


def test_ablation_configs_differ_from_cpu_only_where_they_should():
    cpu = CONFIGS["cpu"]
    assert _diff(CONFIGS["no_prompt"], cpu) == {"name", "doc", "visual_prompt"}
    assert not CONFIGS["no_prompt"].visual_prompt
    assert _diff(CONFIGS["cpu_aug"], cpu) == {"name", "doc", "mask_answer_frac",
                                              "prompt_noise_frac"}
    assert CONFIGS["cpu_aug"].mask_answer_frac == 0.25  # released code: 1 of 4 prompts
    # Existing configs keep their behaviour: augmentation off, crayons drawn.
    for name in ("debug", "cpu", "cpu_adapt", "lt", "lt_lo", "lt_lo_lp"):
        assert not CONFIGS[name].augment().on and CONFIGS[name].visual_prompt, name


def test_paper_small_stages():
    s1, s2 = CONFIGS["paper_small"], CONFIGS["paper_small_adapt"]
    m1, m2 = s1.model_config(), s2.model_config()
    assert m1.name == m2.name == "small" and m1.dtype == m2.dtype == "bfloat16"
    assert s1.trainable == mc.TRAIN_ALL and (m1.lora_rank, m1.adapter_len) == (0, 0)
    assert s1.level == "mixed" and s1.augment().on and s1.stream
    assert s2.trainable == mc.TRAIN_ADAPTERS and s2.init_from == "runs/train_paper_small"
    assert (m2.lora_rank, m2.adapter_len) == (16, 10)
    w = LossWeights.from_config(m2)
    assert (w.text, w.proj, w.ortho) == (0.4, 0.3, 0.3)
    assert s1.max_minutes + s2.max_minutes <= 10.0  # the train_small_minutes goal
    for c in (s1, s2):  # each doc gives its measured run (2026-12-23, one H200)
        assert "Measured 2026-12-23" in c.doc and "val all-four" in c.doc and "min" in c.doc


def test_parse_overrides_reads_field_types():
    got = parse_overrides(["batch_size=2", "lr=1e-4", "visual_prompt=false", "level=a",
                           'model_overrides=[["lora_rank", 0]]'])
    assert got == {"batch_size": 2, "lr": 1e-4, "visual_prompt": False, "level": "a",
                   "model_overrides": (("lora_rank", 0),)}
    assert get_config("cpu", **got).batch_size == 2
    with pytest.raises(KeyError, match="did you mean 'batch_size'"):
        parse_overrides(["batch_sise=2"])
    with pytest.raises(ValueError, match="true or false"):
        parse_overrides(["visual_prompt=maybe"])
    with pytest.raises(ValueError, match="field=value"):
        parse_overrides(["lr"])


@pytest.mark.slow
def test_paper_small_runs_a_step_on_the_cpu(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = get_config("paper_small", steps=1, warmup=0, batch_size=2, val_samples=2,
                     max_minutes=0.0)
    summary, _ = loop.train(cfg, root, tmp_path / "ps", val_ids=("chest",))
    assert summary["steps"] == 1 and summary["model_config"]["dtype"] == "bfloat16"
    assert all(v == v for v in summary["last"].values())  # finite (no NaN)


def test_cpu_copy_d_adapt_is_stage_2_of_cpu_copy_d():
    s1, s2 = CONFIGS["cpu_copy_d"], CONFIGS["cpu_copy_d_adapt"]
    assert _diff(s2, s1) == {"name", "doc", "trainable", "init_from", "steps", "lr", "warmup",
                             "number_init", "model_overrides"}
    assert s2.trainable == mc.TRAIN_ADAPTERS and s2.init_from == "runs/train_cpu_copy_d"
    m1, m2 = s1.model_config(), s2.model_config()
    assert m1.copy_head and m2.copy_head  # the base's copy head is kept
    assert (m1.lora_rank, m1.adapter_len, m2.lora_rank, m2.adapter_len) == (0, 0, 4, 4)
    w = LossWeights.from_config(m2)
    assert (w.text, w.proj, w.ortho) == (0.4, 0.3, 0.3)


def test_cpu_copy_d_more_continues_cpu_copy_d():
    s1, s2 = CONFIGS["cpu_copy_d"], CONFIGS["cpu_copy_d_more"]
    assert _diff(s2, s1) == {"name", "doc", "init_from", "steps", "lr", "warmup", "number_init"}
    assert s2.init_from == "runs/train_cpu_copy_d" and s2.trainable == s1.trainable
    assert s2.model_config() == s1.model_config()  # same model: the checkpoint loads as is


def test_cpu_copy_d_wide_widens_only_the_vit():
    s1, s2 = CONFIGS["cpu_copy_d"], CONFIGS["cpu_copy_d_wide"]
    assert _diff(s2, s1) == {"name", "doc", "max_minutes", "model_overrides"}
    m1, m2 = s1.model_config(), s2.model_config()
    changed = {f for f in vars(m1) if getattr(m1, f) != getattr(m2, f)}
    assert changed == {"vit_dim", "vit_depth", "vit_heads", "vit_mlp"}
    assert m2.vit_dim == 2 * m1.vit_dim and m2.vit_depth == m1.vit_depth + 1
