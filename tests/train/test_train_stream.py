"""loop.train over a streamed dataset: kill + resume equals one run, Ctrl-C saves, the saved
model loads from its folder alone, stage 2 leaves frozen params bitwise unchanged."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from flax import nnx

from crayon_jax.model import config as mc
from crayon_jax.train import checkpoint, loop
from crayon_jax.train.config import get_config
from crayon_jax.train.plot import plot_metrics, read_metrics

VAL = ("chest",)  # the debug dataset's chest shard is the held-out object here


def _cfg(**over):
    base = dict(model="tiny", steps=6, warmup=1, batch_size=4, log_every=1, ckpt_every=3,
                val_every=0, val_samples=4, max_minutes=0.0)
    return get_config("cpu", **{**base, **over})


def _params(model):
    return jax.tree_util.tree_leaves(nnx.state(model, nnx.Param))


def _equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


class _Killed(Exception):
    pass


def test_killed_train_resumes_to_the_uninterrupted_result(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = _cfg()
    ref, ref_model = loop.train(cfg, root, tmp_path / "ref", val_ids=VAL)
    assert ref["steps"] == 6 and ref["data"]["val_objects"] == ["chest"]
    assert ref["data"]["level"] == "d" and ref["val"]["n"] == 4

    def kill_at_5(rec):
        if rec["step"] == 5:
            raise _Killed

    out = tmp_path / "run"
    with pytest.raises(_Killed):
        loop.train(cfg, root, out, val_ids=VAL, log=kill_at_5)
    assert checkpoint.read_meta(out)["progress"]["history"][-1]["step"] == 3
    seen = []
    got, model = loop.train(dataclasses.replace(cfg, ckpt_every=2), root, out, val_ids=VAL,
                            log=lambda r: seen.append(r["step"]))
    assert got["resumed_from"] == 3 and seen == [4, 5, 6]
    drop = lambda recs: [{k: v for k, v in r.items() if k != "time_s"}  # noqa: E731
                         for r in recs]
    assert drop(read_metrics(out / loop.METRICS_NAME)) == drop(
        read_metrics(tmp_path / "ref" / loop.METRICS_NAME))
    assert got["last"] == ref["last"] and got["val"] == ref["val"]
    assert _equal(_params(model), _params(ref_model))
    assert plot_metrics(out / loop.METRICS_NAME, tmp_path / "c.png").stat().st_size > 0
    # The model loads from the folder alone (last and best), equal to the trained one.
    assert _equal(_params(loop.load_checkpoint_model(out)), _params(ref_model))
    assert loop.load_checkpoint_model(out / loop.BEST_DIR).cfg == ref_model.cfg
    # Another config on the same folder is refused.
    with pytest.raises(checkpoint.CheckpointError, match="another config or dataset"):
        loop.train(dataclasses.replace(cfg, lr=1e-4), root, out, val_ids=VAL)


def test_ctrl_c_saves_and_stage_2_freezes_the_base(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = _cfg(steps=4)

    def ctrl_c_at_2(rec):
        if rec["step"] == 2:
            raise KeyboardInterrupt

    s1, _ = loop.train(cfg, root, tmp_path / "s1", val_ids=VAL, log=ctrl_c_at_2)
    assert s1["stopped"] == "interrupted" and checkpoint.read_meta(tmp_path / "s1")[
        "progress"]["history"][-1]["step"] == 2
    base = loop.load_checkpoint_model(tmp_path / "s1")
    # Stage 2: adapters on, base frozen, started from the stage-1 checkpoint.
    over = dict(cfg.model_overrides, lora_rank=2, adapter_len=2)
    s2cfg = dataclasses.replace(cfg, name="cpu_adapt", trainable=mc.TRAIN_ADAPTERS,
                                init_from=str(tmp_path / "s1"), steps=2,
                                model_overrides=tuple(over.items()))
    _, tuned = loop.train(s2cfg, root, tmp_path / "s2", val_ids=VAL)
    flat = lambda m: {"/".join(map(str, p)): v.get_value()  # noqa: E731
                      for p, v in nnx.to_flat_state(nnx.state(m, nnx.Param))}
    a, b = flat(base), flat(tuned)
    for k, v in a.items():
        if not k.startswith("lm/head"):
            np.testing.assert_array_equal(b[k], v, err_msg=k)
    assert any(not np.array_equal(b[k], 0) for k in b if k.endswith("lora_b"))


def test_ctrl_c_between_logged_steps_gives_a_json_summary(debug_dataset, tmp_path,
                                                          monkeypatch):
    """Ctrl-C while the third batch is fetched, after step 2 of a run logging every 5: the
    summary (written as JSON by the CLI) holds plain floats, not device arrays."""
    root, _ = debug_dataset
    real = loop.loader.prefetch

    def prefetch(it, size):
        def gen():
            for i, item in enumerate(real(it, size)):
                if i == 2:
                    raise KeyboardInterrupt
                yield item
        return gen()

    monkeypatch.setattr(loop.loader, "prefetch", prefetch)
    s, _ = loop.train(_cfg(log_every=5), root, tmp_path / "run", val_ids=VAL)
    assert s["stopped"] == "interrupted" and s["steps"] == 2
    assert json.loads(json.dumps(s))["last"] == s["last"] and set(s["last"]) >= {"total"}


def test_load_checkpoint_model_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"ckpt\.npz"):
        loop.load_checkpoint_model(tmp_path)
    checkpoint.save(tmp_path, {"w": np.zeros(2)}, {"config": "debug", "prompt_len": 8})
    with pytest.raises(checkpoint.CheckpointError, match=r"ckpt\.npz: no model config"):
        loop.load_checkpoint_model(tmp_path)


def test_no_prompt_run_records_it_in_the_checkpoint(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = dataclasses.replace(get_config("no_prompt"), model="tiny", steps=2, warmup=1,
                              batch_size=4, log_every=1, val_every=0, val_samples=4,
                              max_minutes=0.0)
    assert not cfg.visual_prompt
    summary, _ = loop.train(cfg, root, tmp_path / "np", val_ids=VAL)
    assert summary["visual_prompt"] is False and summary["steps"] == 2
    for d in (tmp_path / "np", tmp_path / "np" / loop.BEST_DIR):
        assert checkpoint.read_meta(d)["train_config"]["visual_prompt"] is False
        assert loop.trained_with_visual_prompt(d) is False
    # A checkpoint written before the field existed (no key) counts as drawn prompts.
    checkpoint.save(tmp_path / "old", {"w": np.zeros(2)}, {"train_config": {"name": "cpu"}})
    assert loop.trained_with_visual_prompt(tmp_path / "old") is True


@pytest.mark.slow
def test_augmented_run_resumes_exactly(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = _cfg(steps=4, ckpt_every=2, mask_answer_frac=0.5, prompt_noise_frac=0.5)
    ref, ref_model = loop.train(cfg, root, tmp_path / "ref", val_ids=VAL)

    def kill_at_3(rec):
        if rec["step"] == 3:
            raise _Killed

    with pytest.raises(_Killed):
        loop.train(cfg, root, tmp_path / "run", val_ids=VAL, log=kill_at_3)
    got, model = loop.train(cfg, root, tmp_path / "run", val_ids=VAL)
    assert got["resumed_from"] == 2 and got["last"] == ref["last"]
    assert _equal(_params(model), _params(ref_model))
    assert ref["augment"]["mask_answer_frac"] == 0.5
