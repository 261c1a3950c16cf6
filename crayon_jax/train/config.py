"""Named training configs (``debug``: the tiny model memorises 64 debug-dataset samples)."""

from __future__ import annotations

import dataclasses
import difflib

from crayon_jax.model import config as mc


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """What ``loop.run`` trains and how.

    Attributes:
      name: config name.
      model: ModelConfig preset name; model_overrides: ``(field, value)`` pairs replaced in it.
      trainable: freeze filter (regex over param paths).
      level: prompt level of the samples ("a".."d" or "mixed").
      n_samples: samples read (in loader order, shuffled with ``seed``) and held in memory;
        0 = the whole dataset.
      batch_size: samples per step.
      steps: most training steps; lr: peak Adam learning rate, reached after ``warmup`` steps,
        then cosine decay to ``lr * end_lr_frac`` at ``steps``.
      stop_when_exact: stop once two epochs in a row were exact under teacher forcing.
      log_every: steps between logged terms.
      ckpt_every: steps between checkpoints (when the run has a checkpoint folder).
      seed: model init and sample order.
      doc: command, runtime, result.
    """

    name: str
    model: str = "tiny"
    model_overrides: tuple[tuple[str, object], ...] = ()
    trainable: str = mc.TRAIN_ALL
    level: str = "d"
    n_samples: int = 0
    batch_size: int = 16
    steps: int = 1000
    lr: float = 1e-3
    warmup: int = 100
    end_lr_frac: float = 0.05
    stop_when_exact: bool = False
    log_every: int = 10
    ckpt_every: int = 100
    seed: int = 0
    doc: str = ""

    def __post_init__(self):
        if min(self.steps, self.batch_size, self.log_every, self.ckpt_every) < 1:
            raise ValueError(f"train config {self.name!r}: steps ({self.steps}), batch_size "
                             f"({self.batch_size}), log_every ({self.log_every}) and "
                             f"ckpt_every ({self.ckpt_every}) must be >= 1")
        if not 0 <= self.warmup < self.steps:
            raise ValueError(f"train config {self.name!r}: warmup ({self.warmup}) must be in "
                             f"[0, steps = {self.steps}); lower warmup (--warmup) or raise steps")

    def model_config(self) -> mc.ModelConfig:
        """The ModelConfig preset with ``model_overrides`` applied."""
        return dataclasses.replace(mc.get_config(self.model), **dict(self.model_overrides))


CONFIGS = {
    "debug": TrainConfig(
        name="debug", level="a", n_samples=64, batch_size=16, steps=300, lr=1e-2, warmup=20,
        stop_when_exact=True,
        # Stage 1 from scratch: no adapters (zero-init, ~30 % of the CPU step). Exact
        # memorisation needs L_T to dominate; L_P/L_O stay on, small.
        model_overrides=(("lora_rank", 0), ("adapter_len", 0), ("w_text", 1.0),
                         ("w_proj", 0.02), ("w_ortho", 0.02)),
        doc="python -m experiments.train --config debug --data <debug dataset of >= 64 "
            "samples>: the tiny model memorises 64 level-(a) samples, exact_rate 1.0 after "
            "~160-240 steps, ~40-50 s on 2 CPU cores (tests/model/test_overfit.py)."),
}


def get_config(name: str, **overrides) -> TrainConfig:
    """A named config, optionally with fields replaced (did-you-mean on typos).

    Raises:
      KeyError: unknown name.
    """
    if name not in CONFIGS:
        close = difflib.get_close_matches(name, CONFIGS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown train config {name!r}{hint} known: {sorted(CONFIGS)}")
    return dataclasses.replace(CONFIGS[name], **overrides)
