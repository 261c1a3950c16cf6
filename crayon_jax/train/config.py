"""Named training configs (``debug``: the tiny model memorises 64 debug-dataset samples)."""

from __future__ import annotations

import dataclasses

from crayon_jax import overrides
from crayon_jax.data.loader import Augment
from crayon_jax.model import config as mc
from crayon_jax.names import pick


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
      stream: train over a whole dataset with ``loop.train`` (streamed shards, validation on
        held-out train-split objects, ``metrics.jsonl``, best checkpoint); False: ``loop.run``
        (``n_samples`` in memory, exact-answer rate on them).
      clip_norm: global gradient-norm clip (0 = none).
      val_every: steps between validations (``loop.train``; 0 = only at the end).
      val_samples: validation samples (level ``val_level``) from ``loader.val_objects()``;
        the same number of training samples is scored alongside, to tell under- from
        over-fitting.
      max_minutes: ``loop.train`` stops (and checkpoints) once this much training wall time is
        spent (0 = no cap); a later run with a higher cap goes on.
      text_slots_only: L_T over the 11 number slots only (``step.LossWeights.slots_only``).
      number_init: start the number tokens' embeddings and head columns from sinusoidal
        features of their values (``loop.init_number_tokens``).
      init_from: checkpoint folder whose model params start this run (stage 2: a stage-1
        checkpoint; params the filter leaves frozen stay as loaded).
      mask_answer_frac: share of training samples asked their own answer with 1-3 numbers
        masked instead of the hint question (released code: 0.25; ``data.augment``).
      prompt_noise_frac: share of training samples whose drawn strokes and question numbers
        are perturbed by ``prompts.noise.perturb_prompt`` with relative magnitude
        ``prompt_noise_low``-``prompt_noise_high`` in mode ``prompt_noise_mode``. Both
        augmentations apply to the training stream only (``loop.train``), never to validation.
      visual_prompt: draw the crayons on the image (False: the clean render everywhere,
        training and validation, the paper's "w/o visual prompt"; the question is unchanged).
        Saved with the checkpoint (``meta["train_config"]["visual_prompt"]``), so an evaluator
        feeds such a model clean images (``loop.trained_with_visual_prompt``).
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
    stream: bool = False
    clip_norm: float = 0.0
    val_every: int = 0
    val_samples: int = 256
    val_level: str = "d"
    max_minutes: float = 0.0
    number_init: bool = False
    text_slots_only: bool = False
    init_from: str = ""
    mask_answer_frac: float = 0.0
    prompt_noise_frac: float = 0.0
    prompt_noise_low: float = 0.1
    prompt_noise_high: float = 0.4
    prompt_noise_mode: str = "perp"
    visual_prompt: bool = True
    doc: str = ""

    def __post_init__(self):
        if min(self.steps, self.batch_size, self.log_every, self.ckpt_every) < 1:
            raise ValueError(f"train config {self.name!r}: steps ({self.steps}), batch_size "
                             f"({self.batch_size}), log_every ({self.log_every}) and "
                             f"ckpt_every ({self.ckpt_every}) must be >= 1")
        if not 0 <= self.warmup < self.steps:
            raise ValueError(f"train config {self.name!r}: warmup ({self.warmup}) must be in "
                             f"[0, steps = {self.steps}); lower warmup (--warmup) or raise steps")
        self.augment()  # validates the augmentation fields

    def augment(self) -> Augment:
        """The training stream's augmentation (``data.augment.Augment``)."""
        return Augment(mask_answer_frac=self.mask_answer_frac, noise_frac=self.prompt_noise_frac,
                       noise_low=self.prompt_noise_low, noise_high=self.prompt_noise_high,
                       noise_mode=self.prompt_noise_mode)

    @classmethod
    def from_json(cls, d: dict) -> TrainConfig:
        """The config from ``dataclasses.asdict`` output read back from JSON (lists -> tuples).

        Raises:
          TypeError: a field this code does not know.
        """
        d = dict(d)
        d["model_overrides"] = tuple(tuple(x) for x in d.get("model_overrides", ()))
        return cls(**d)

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


# Stage 1 from scratch (cpu, paper_small): no adapters; L_T over the number slots carries the
# answer, L_P / L_O shape the direction bins.
STAGE1_OVERRIDES = (("lora_rank", 0), ("adapter_len", 0), ("w_text", 1.0), ("w_proj", 0.3),
                    ("w_ortho", 0.1))

CONFIGS["cpu"] = TrainConfig(
    name="cpu", model="cpu", stream=True, level="d", batch_size=16, steps=2000, lr=5e-3,
    warmup=100, end_lr_frac=0.05, clip_norm=1.0, log_every=25, ckpt_every=200,
    val_every=400, val_samples=256, val_level="d", max_minutes=29.0, number_init=True,
    text_slots_only=True,
    # Stage 1 from scratch, no adapters (as debug). L_T (over the number slots) carries the
    # answer; L_P (projection of the expected directions onto the drawn strokes) and L_O shape
    # the direction bins. A first run at lr 1e-2 with L_T over all 68 answer tokens
    # (runs/train_cpu_try1) stalled: L_T 0.74-0.79 from step 125 to 475, val accuracy 0 at
    # step 400; hence slots only and lr 5e-3.
    model_overrides=STAGE1_OVERRIDES,
    doc="nice -n 5 python -m experiments.train --config cpu --data runs/data_cpu --out "
        "runs/train_cpu: stage 1 of the cpu model (428k params) on level-(d) prompts of the "
        "cpu dataset (2,634 samples of 72 train objects), validated on the 10 held-out "
        "train-split objects (loader.val_objects, 256 samples). Measured 2026-12-17 on "
        "cpu-2core: 19.7 min wall (2,000 steps, 12.2 epochs; another job shared the CPU for "
        "7 min); final L_T (slots) 2.34, L_P 0.005, L_O 0.04; validation contact within 5 px "
        "7.8 %, z / y / moving within 15 deg 69.9 / 41.8 / 72.3 %, all four 3.9 % (training "
        "samples: 8.6, 66.8, 46.9, 57.4, 1.6 %). RESULTS.md, Training (cpu config).")


def _cpu_variant(name: str, doc: str, base: str = "cpu", **over) -> TrainConfig:
    mo = dict(CONFIGS[base].model_overrides)
    mo.update(over.pop("model_overrides", {}))
    return dataclasses.replace(CONFIGS[base], name=name, model_overrides=tuple(mo.items()),
                               doc=doc, **over)


# Stage 2 (the paper's method): adapters (LoRA r=4 on the LM projections, 4 zero-gated prompt
# tokens in both LM layers) and the LM head trained on the frozen stage-1 base, paper loss
# weights.
CPU_ADAPTERS = {"lora_rank": 4, "adapter_len": 4, "w_text": 0.4, "w_proj": 0.3, "w_ortho": 0.3}
CONFIGS["cpu_adapt"] = _cpu_variant(
    "cpu_adapt", trainable=mc.TRAIN_ADAPTERS, init_from="runs/train_cpu", steps=300, lr=2e-3,
    warmup=20, number_init=False, model_overrides=CPU_ADAPTERS,
    doc="nice -n 5 python -m experiments.train --config cpu_adapt --data runs/data_cpu --out "
        "runs/train_cpu_adapt (after cpu): stage 2 on the cpu base, 300 steps in 2.7 min on "
        "cpu-2core (2026-12-17); validation contact 8.6 %, z / y / moving 69.9 / 40.6 / "
        "72.3 %, all four 3.1 %: no better than stage 1 (RESULTS.md).")
# Stage 1 with the released code's augmentation: 25 % masked-answer questions
# (released_code.md §2) and prompt noise on 25 % of samples at the paper's tolerance-study
# strength (10-40 %, perp: strokes turn by 5.7-21.8 deg; the share is our choice).
AUGMENT = dict(mask_answer_frac=0.25, prompt_noise_frac=0.25, prompt_noise_low=0.1,
               prompt_noise_high=0.4, prompt_noise_mode="perp")
CONFIGS["cpu_aug"] = _cpu_variant(
    "cpu_aug", **AUGMENT,
    doc="nice -n 5 python -m experiments.train --config cpu_aug --data runs/data_cpu --out "
        "runs/train_cpu_aug: cpu with masked answers (25 %) and prompt noise (25 % of "
        "samples, 10-40 %). Measured 2026-12-17 on cpu-2core: 14.1 min; validation contact "
        "within 5 px 0.8 % (cpu: 7.8 %), z / y / moving 76.2 / 34.8 / 69.1 %; closed loop "
        "0.12 / 0.06 (RESULTS.md).")


# Copy first, then crayons: stage 1 of ``cpu`` on prompted images had not learned to copy the
# question's contact pixel after 2,000 steps (7.8 % within 5 px), while the same run on clean
# images (``no_prompt``) had (88 %, the copy forming between steps 400 and 800). This
# continues the no_prompt model on the prompted images, all params, so the crayons are added
# to a model that already copies.
CONFIGS["cpu_np_then_vp"] = _cpu_variant(
    "cpu_np_then_vp", init_from="runs/train_no_prompt", steps=1000, lr=2e-3, warmup=50,
    number_init=False,
    doc="nice -n 5 python -m experiments.train --config cpu_np_then_vp --data runs/data_cpu "
        "--out runs/train_cpu_np_then_vp (after no_prompt): 1,000 more steps of the no_prompt "
        "model on level-(d) images with the crayons drawn. Measured 2026-12-18 on cpu-2core: "
        "7.4 min (25.0 min with no_prompt); validation contact within 5 px 89.5 %, z / y / "
        "moving within 15 deg 64.8 / 36.3 / 75.4 %; closed loop (large trial set, "
        "strict_clear, level d) 0.81 seen / 0.67 unseen. RESULTS.md, Training.")


# All prompt levels from one model (the paper's Ex1-Ex3 rows evaluate one model, trained on
# every input pattern, at each level): cpu_np_then_vp continued on levels a-d mixed.
CONFIGS["cpu_mixed"] = _cpu_variant(
    "cpu_mixed", init_from="runs/train_cpu_np_then_vp", level="mixed", steps=1000, lr=2e-3,
    warmup=50, number_init=False,
    doc="nice -n 5 python -m experiments.train --config cpu_mixed --data runs/data_cpu --out "
        "runs/train_cpu_mixed (after cpu_np_then_vp): 1,000 more steps on levels a-d mixed, "
        "for the prompt-level study (experiments.studies level). Measured 2026-12-18 on "
        "cpu-2core: 17.4 min (CPU shared); closed loop (large, strict_clear) seen 0.00 / 0.29 "
        "/ 0.10 / 0.81 at levels a / b / c / d: it copies the contact at b and d only "
        "(RESULTS.md, Studies).")


# Stage 1 from scratch on every prompt level with a copy head (model.vla: pointer-generator
# output over the text's number tokens). Without it the copy of the question's contact pixel
# formed in 1 of 4 runs of cpu / no_prompt (seed luck) and cpu_mixed, continued from the one
# that had it, copied at levels b and d only; the copy head is there from step 0.
CONFIGS["cpu_copy"] = _cpu_variant(
    "cpu_copy", level="mixed", model_overrides={"copy_head": True},
    doc="nice -n 5 python -m experiments.train --config cpu_copy --data runs/data_cpu --out "
        "runs/train_cpu_copy: stage 1 of the cpu model with the copy head, from scratch, "
        "levels a-d mixed (validation at d). Measured 2026-12-18 on cpu-2core (shared with "
        "the test suite and other jobs: 60 min training time, not a clean time): validation "
        "contact within 5 px 100 % from step 400, z / y / M within 15 deg 61.7 / 23.8 / "
        "50.0 %; closed loop (large, strict_clear) seen 0.09 / 0.23 / 0.21 / 0.55 at levels "
        "a-d, contact copied at every level (RESULTS.md, The copy head).")


# cpu with the copy head: stage 1 from scratch on level-(d) prompts (the Table 1 policy);
# cpu_copy spends three quarters of its steps on levels a-c.
CONFIGS["cpu_copy_d"] = _cpu_variant(
    "cpu_copy_d", model_overrides={"copy_head": True},
    doc="nice -n 5 python -m experiments.train --config cpu_copy_d --data runs/data_cpu --out "
        "runs/train_cpu_copy_d: stage 1 of the cpu model with the copy head, from scratch, "
        "level-(d) prompts. Measured 2026-12-18 on cpu-2core: 17.6 min (2,000 steps); "
        "validation contact within 5 px 100 %, z / y / M within 15 deg 68.0 / 50.4 / 72.7 %, "
        "all four 26.6 %; closed loop (large trial set, strict_clear, level d) 0.85 seen / "
        "0.72 unseen (RESULTS.md, The copy head).")


# Stage 2 (the paper's method) on the Table 1 base: cpu_adapt's adapters and loss weights on the
# frozen cpu_copy_d (copy head kept).
CONFIGS["cpu_copy_d_adapt"] = _cpu_variant(
    "cpu_copy_d_adapt", base="cpu_copy_d", trainable=mc.TRAIN_ADAPTERS,
    init_from="runs/train_cpu_copy_d", steps=1000, lr=2e-3, warmup=20, number_init=False,
    model_overrides=CPU_ADAPTERS,
    doc="nice -n 5 python -m experiments.train --config cpu_copy_d_adapt --data runs/data_cpu "
        "--out runs/train_cpu_copy_d_adapt (after cpu_copy_d): stage 2, LoRA r4 + 4 prompt "
        "tokens + LM head on the frozen cpu_copy_d, 0.4 L_T + 0.3 L_P + 0.3 L_O, 1,000 "
        "steps. Measured 2026-12-18 on cpu-2core (shared): 9.1 min; validation z / y / M "
        "within 15 deg 69.9 / 46.1 / 71.5 %, all four 25.4 % (base 26.6 %); closed loop "
        "0.85 seen / 0.69 unseen (base 0.85 / 0.72): no gain (RESULTS.md).")


# More steps for the Table 1 base: cpu_copy_d's directions were still improving at step 2,000
# (RESULTS.md); this continues it 1,000 steps, all params, as cpu_np_then_vp continued
# no_prompt.
CONFIGS["cpu_copy_d_more"] = _cpu_variant(
    "cpu_copy_d_more", base="cpu_copy_d", init_from="runs/train_cpu_copy_d", steps=1000,
    lr=2e-3, warmup=50, number_init=False,
    doc="nice -n 5 python -m experiments.train --config cpu_copy_d_more --data runs/data_cpu "
        "--out runs/train_cpu_copy_d_more (after cpu_copy_d): 1,000 more steps of cpu_copy_d "
        "on level-(d) prompts, all params (3,000 in all). Measured 2026-12-18 on cpu-2core "
        "(shared): 9.0 min (26.6 with cpu_copy_d); validation z / y / M within 15 deg 66.8 / "
        "50.0 / 73.0 %, all four 27.0 %; closed loop (large, strict_clear, level d) 0.85 "
        "seen / 0.76 unseen (RESULTS.md).")


# One model for every prompt level (the level study), from the best level-(d) base: the copy
# head copies the question's numbers at every level (cpu_copy), and cpu_copy_d_more's
# directions are the best measured; this continues it 1,000 steps on levels a-d mixed, as
# cpu_mixed continued cpu_np_then_vp.
CONFIGS["cpu_copy_mixed_more"] = _cpu_variant(
    "cpu_copy_mixed_more", base="cpu_copy_d_more", init_from="runs/train_cpu_copy_d_more",
    level="mixed",
    doc="nice -n 5 python -m experiments.train --config cpu_copy_mixed_more --data runs/data_cpu "
        "--out runs/train_cpu_copy_mixed_more (after cpu_copy_d_more): 1,000 more steps on "
        "levels a-d mixed, all params, for the prompt-level study (experiments.studies level). "
        "Measured 2026-12-24 on cpu-2core from cpu_copy_d_more seed 2 (--set init_from=... "
        "--set seed=2): 5.9 min; validation at level d z / y / M within 15 deg 66.8 / 33.6 / "
        "64.5 %, all four 16.0 %; closed loop (large, strict_clear) seen 0.31 / 0.37 / 0.33 / "
        "0.86 and unseen 0.22 / 0.24 / 0.21 / 0.75 at levels a / b / c / d (RESULTS.md, "
        "Studies).")


# More capacity for the Table 1 base: cpu_copy_d's training-sample accuracy equals its
# validation accuracy (underfit, not overfit) and 1,000 more steps do not move it
# (cpu_copy_d_more); this is cpu_copy_d with a ViT twice as wide and one layer deeper.
CONFIGS["cpu_copy_d_wide"] = _cpu_variant(
    "cpu_copy_d_wide", base="cpu_copy_d", max_minutes=60.0,
    model_overrides={"vit_dim": 128, "vit_depth": 3, "vit_heads": 4, "vit_mlp": 256},
    doc="nice -n 5 python -m experiments.train --config cpu_copy_d_wide --data runs/data_cpu "
        "--out runs/train_cpu_copy_d_wide: cpu_copy_d with a 128-wide 3-layer ViT (the "
        "capacity question of issue 17; 927k params). Measured 2026-12-18 on cpu-2core "
        "(shared): 20.2 min; validation z / y / M within 15 deg 70.3 / 41.4 / 74.6 %, all "
        "four 24.2 % (cpu_copy_d 26.6 %); closed loop 0.85 seen / 0.70 unseen: no gain "
        "(RESULTS.md).")


# Loss ablations of stage 1 (the paper's loss table): L_T only, L_T + L_O, all three. Variants
# of cpu_copy (with the copy head, so that no run's contact answer rests on whether a copy
# formed by chance); lt_lo_lp is cpu_copy under its ablation name (one run serves both).
for _name, _mo in (("lt", {"w_proj": 0.0, "w_ortho": 0.0}), ("lt_lo", {"w_proj": 0.0}),
                   ("lt_lo_lp", {})):
    CONFIGS[_name] = _cpu_variant(
        _name, base="cpu_copy", model_overrides=_mo,
        doc=f"nice -n 5 python -m experiments.train --config {_name} --data runs/data_cpu "
            f"--out runs/train_{_name}: loss ablation of cpu_copy ({_mo or 'all losses'}); "
            "python -m experiments.studies losses --lt runs/train_lt --lt-lo runs/train_lt_lo "
            "--lt-lo-lp runs/train_cpu_copy. Not run yet.")


# The paper's "w/o visual prompt" ablation: cpu on the clean renders. The shards store the
# render without crayons ("rgb") and the loader draws the level's prompt per batch, so
# nothing is regenerated: visual_prompt=False skips the drawing (training and validation).
CONFIGS["no_prompt"] = _cpu_variant(
    "no_prompt", visual_prompt=False,
    doc="nice -n 5 python -m experiments.train --config no_prompt --data runs/data_cpu --out "
        "runs/train_no_prompt: cpu without the visual prompt (clean images, the same level-(d) "
        "questions with their numbers). The checkpoint's meta records "
        "train_config.visual_prompt = false (loop.trained_with_visual_prompt): evaluate it as "
        "no-prompt:<dir>. Measured 2026-12-17 on cpu-2core: 17.6 min; validation contact "
        "within 5 px 88.3 % (the copy forms at steps 400-800), z / y / moving 68.0 / 36.7 / "
        "72.3 %; closed loop 0.74 seen / 0.55 unseen (RESULTS.md).")


# -- paper_small (one GPU; run once, 2026-12-23) ---------------------------------------------
# Stage 1 from scratch as cpu_copy (no adapters, the copy head, L_T over the number slots,
# number-token init), on the ``small`` model (bf16 compute, params float32), all prompt
# levels mixed and the released code's augmentation. Stage 2: the preset's adapters (LoRA
# r=16, 10 prompt tokens in all 6 LM layers) and the LM head on the frozen base, the paper's
# weights 0.4 L_T + 0.3 L_P + 0.3 L_O. Step counts are a plan: max_minutes caps each stage so that
# stage 1 + 2 fit the 10-minute goal (train_small_minutes), and a capped run goes on
# when started again with a higher cap.
CONFIGS["paper_small"] = TrainConfig(
    name="paper_small", model="small", stream=True, level="mixed", batch_size=64,
    steps=3000, lr=1e-3, warmup=150, end_lr_frac=0.05, clip_norm=1.0, log_every=50,
    ckpt_every=500, val_every=500, val_samples=512, val_level="d", max_minutes=7.0,
    number_init=True, text_slots_only=True, **AUGMENT,
    model_overrides=STAGE1_OVERRIDES + (("copy_head", True),),
    doc="python -m experiments.train --config paper_small --data runs/data_paper --out "
        "runs/train_paper_small (one GPU): stage 1 of the small model (~35M params, 144 image "
        "tokens, bf16 compute) on mixed levels with masked answers and prompt noise. Measured "
        "2026-12-23 on an H200 with --set max_minutes=4 (benchmarks/gpu_eval.sh train_small): "
        "2,215 steps in 241 s (12-13 steps/s between validations), val all-four 0.31, "
        "contact 1.00 (BENCHMARKS.md). Expected <= 7 min training wall (the cap), plus "
        "compile and data loading. The host loader (one prefetch thread) made 550 samples/s "
        "with this augmentation on cpu-2core (780 without), ~8.6 steps/s of 64: it may bound "
        "the GPU step rate (3,000 steps >= 5.8 min). On cpu-2core 2 steps of batch 2 ran "
        "(--steps 2 --warmup 1 --batch-size 2 --set val_samples=2 --set max_minutes=0, 24 s "
        "incl. compile, 32.8M params); the CPU is far too slow for the run itself. Its "
        "ckpt.npz is ~394 MB (params + Adam state): evaluate on the GPU machine.")
CONFIGS["paper_small_adapt"] = dataclasses.replace(
    CONFIGS["paper_small"], name="paper_small_adapt", trainable=mc.TRAIN_ADAPTERS,
    init_from="runs/train_paper_small", steps=600, lr=5e-4, warmup=30, ckpt_every=200,
    val_every=200, max_minutes=2.5, number_init=False,
    # Augmentation stays on: the released code trains its adapters with --mlm.
    model_overrides=(("w_text", 0.4), ("w_proj", 0.3), ("w_ortho", 0.3), ("copy_head", True)),
    doc="python -m experiments.train --config paper_small_adapt --data runs/data_paper --out "
        "runs/train_paper_small_adapt (after paper_small, one GPU): stage 2, adapters + LM "
        "head on the frozen stage-1 base, loss 0.4 L_T + 0.3 L_P + 0.3 L_O (L_T over the "
        "number slots, as cpu_adapt), augmentation as stage 1. Measured 2026-12-23 on an H200 "
        "after the 4-min stage 1: 600 steps in 77 s, val all-four 0.33; closed loop 0.87 seen "
        "(870 trials, MJX, level d; RESULTS.md). Expected <= 2.5 min training wall (max_minutes).")


def parse_overrides(items) -> dict:
    """``{field: value}`` from ``"field=value"`` strings, each value read as its field's type
    (``crayon_jax.overrides``, the parser every ``--set`` uses).

    Bools read ``true/false/1/0``; ``model_overrides`` reads a JSON list of pairs.

    Raises:
      KeyError: an unknown field (with a did-you-mean); ValueError: a malformed item/value.
    """
    return overrides.parse_overrides(TrainConfig, items, "train config")


def get_config(name: str, **overrides) -> TrainConfig:
    """A named config, optionally with fields replaced (did-you-mean on typos).

    Raises:
      KeyError: unknown name.
    """
    return pick(CONFIGS, name, "train config", **overrides)
