"""train.checkpoint round trip and errors; loop.run killed mid-run resumes to the same result."""

import dataclasses

import jax
import numpy as np
import optax
import pytest
from flax import nnx

from crayon_jax.model import config as mc
from crayon_jax.train import checkpoint, loop
from crayon_jax.train.config import get_config
from crayon_jax.train.step import LossWeights, make_train_step


def _state(name="tiny", seed=0, **over):
    model = dataclasses.replace(mc.get_config(name), **over).create(jax.random.key(seed))
    _, st = make_train_step(model, optax.adam(1e-3), trainable=mc.TRAIN_ADAPTERS,
                            weights=LossWeights())
    return st


def _equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                    jax.tree_util.tree_leaves(b), strict=True))


def test_round_trip_restores_every_leaf(tmp_path):
    st = _state(seed=0)
    st = st.replace(step=st.step + 7)
    checkpoint.save(tmp_path, st, {"note": [1, 2]})
    other = _state(seed=1)  # same structure, other values
    assert not _equal(st.trainable, other.trainable)
    got, meta = checkpoint.restore(tmp_path, other)
    assert meta == {"note": [1, 2]} and int(got.step) == 7
    assert _equal(got, st) and _equal(got.frozen, st.frozen)
    assert not list(tmp_path.glob("*.tmp"))  # the temp file was renamed away


def test_typed_prng_keys_round_trip(tmp_path):
    tree = {"key": jax.random.key(5), "w": np.arange(3.0)}
    checkpoint.save(tmp_path, tree, {})
    got, _ = checkpoint.restore(tmp_path, {"key": jax.random.key(0), "w": np.zeros(3)})
    assert np.array_equal(jax.random.key_data(got["key"]), jax.random.key_data(tree["key"]))


def test_restore_errors_name_the_file_and_leaf(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        checkpoint.restore(tmp_path, _state())
    checkpoint.save(tmp_path, _state(), {})
    with pytest.raises(checkpoint.CheckpointError, match=r"ckpt\.npz: .*lora"):
        checkpoint.restore(tmp_path, _state(lora_rank=2))  # another model: LoRA shapes differ
    (tmp_path / checkpoint.CKPT_NAME).write_bytes(b"not a zip")
    with pytest.raises(checkpoint.CheckpointError, match="unreadable"):
        checkpoint.restore(tmp_path, _state())


class _Killed(Exception):
    pass


# ~45 s: the in-memory trainer (loop.run, debug config only); exact resume of the streaming
# trainer every real config uses stays in the default suite (test_train_stream.py)
@pytest.mark.slow
def test_killed_run_resumes_to_the_uninterrupted_result(debug_dataset, tmp_path):
    root, _ = debug_dataset
    cfg = get_config("debug", n_samples=8, batch_size=4, steps=7, warmup=1, log_every=1,
                     ckpt_every=3, stop_when_exact=False)
    ref, ref_model = loop.run(cfg, root)

    def kill_at_5(rec):
        if rec["step"] == 5:
            raise _Killed

    with pytest.raises(_Killed):
        loop.run(cfg, root, ckpt_dir=tmp_path, log=kill_at_5)
    template = loop.make_run_step(cfg, loop.load_samples(root, cfg)[1])[1]
    _, meta = checkpoint.restore(tmp_path, template)
    assert [r["step"] for r in meta["progress"]["history"]] == [1, 2, 3]
    seen = []
    # (checkpoint frequency is not part of the fingerprint: it may change between runs)
    got, model = loop.run(dataclasses.replace(cfg, ckpt_every=2), root, ckpt_dir=tmp_path,
                          log=lambda r: seen.append(r["step"]))
    assert got["resumed_from"] == 3 and seen == [4, 5, 6, 7] and got["steps"] == 7
    drop = lambda h: [{k: v for k, v in r.items() if k != "time_s"} for r in h]  # noqa: E731
    assert drop(got["history"]) == drop(ref["history"])
    assert got["last"] == ref["last"] and got["exact_rate"] == ref["exact_rate"]
    assert _equal(nnx.state(model, nnx.Param), nnx.state(ref_model, nnx.Param))
    # The saved model loads without the dataset (L from the checkpoint's meta).
    loaded = loop.load_trained(cfg, tmp_path)
    assert _equal(nnx.state(loaded, nnx.Param), nnx.state(ref_model, nnx.Param))
    with pytest.raises(checkpoint.CheckpointError, match="train config"):
        loop.load_trained(dataclasses.replace(cfg, name="other"), tmp_path)
    # Finished: running again takes no step and reports the same.
    again, _ = loop.run(cfg, root, ckpt_dir=tmp_path)
    assert again["resumed_from"] == 7 and again["last"] == ref["last"]
    # Another config on the same folder is refused, not silently mixed in.
    with pytest.raises(checkpoint.CheckpointError, match="another config or dataset"):
        loop.run(get_config("debug", n_samples=8, batch_size=4, steps=7, warmup=1, seed=1,
                            ckpt_every=3), root, ckpt_dir=tmp_path)
