"""Teacher-forced training step: loader batch -> TrainBatch, per-term losses, jitted update
(data parallel over a 1-D device mesh)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx, struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from crayon_jax import constants, losses
from crayon_jax.model import decode, heads
from crayon_jax.model.config import ModelConfig
from crayon_jax.model.freeze import split_trainable
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.types import Observation, Prompt

if TYPE_CHECKING:  # the annotation only: step.py needs no loader at run time
    from crayon_jax.data.loader import Batch


@struct.dataclass
class TrainBatch:
    """One teacher-forcing batch (B examples).

    Attributes:
      image: ``[B, S, S, 3]`` uint8, crayons drawn.
      tokens: ``[B, L + N]`` int32: left-padded prompt (L = ``max_prompt_len``), then the N
        answer tokens (EOS last).
      token_mask: ``[B, L + N]`` bool (False on prompt padding).
      answer: ``[B, N]`` int32 target answer tokens.
      contact_cam: ``[B, 3]`` ground-truth contact point, camera frame (for L_P).
      K: ``[B, 3, 3]`` intrinsics.
      prompt: batched Prompt; ``valid`` cleared for strokes the example's level does not show.
      valid: ``[B]`` bool, False for padding examples (excluded from every mean).
    """

    image: jax.Array
    tokens: jax.Array
    token_mask: jax.Array
    answer: jax.Array
    contact_cam: jax.Array
    K: jax.Array
    prompt: Prompt
    valid: jax.Array

    @property
    def prompt_len(self) -> int:
        """L (static: from shapes)."""
        return self.tokens.shape[1] - self.answer.shape[1]

    def observation(self) -> Observation:
        """The model input without the answer (what the policy sees)."""
        L = self.prompt_len
        return Observation(image=self.image, tokens=self.tokens[:, :L],
                           token_mask=self.token_mask[:, :L])


def batch_from_loader(batch: Batch, max_prompt_len: int) -> TrainBatch:
    """TrainBatch from one ``data.loader.Batch`` (host numpy -> jnp).

    Reads ``image``, ``question``, ``answer``, ``level``, ``valid``, ``K``, ``pose_cam`` (row
    0 = contact), ``contact_px``, ``up_px``, ``forward_px``, ``move_px`` and ``prompt_valid``
    (by name, so any record with these fields will do).

    Args:
      batch: the loader Batch (B examples).
      max_prompt_len: L, the model's fixed prompt length.

    Raises:
      TokenizeError: a question or answer the tokenizer cannot encode.
    """
    tok = get_tokenizer()
    ptok, pmask = tok.encode_prompts([str(q) for q in batch["question"]], max_prompt_len)
    ans = tok.encode_answers([str(a) for a in batch["answer"]])
    tokens = np.concatenate([ptok, ans], 1)
    mask = np.concatenate([pmask, np.ones_like(ans, bool)], 1)
    # Level (a) shows the dot only, (b) + red, (c) + green, (d) + yellow: L_P compares only
    # the strokes that were drawn.
    shown = np.array([[True] + [s in constants.LEVEL_STROKES[str(lv)] for s in constants.STROKES]
                      for lv in batch["level"]])
    f32 = lambda k: jnp.asarray(np.asarray(batch[k], np.float32))  # noqa: E731
    prompt = Prompt(contact_px=f32("contact_px"), up_px=f32("up_px"),
                    forward_px=f32("forward_px"), move_px=f32("move_px"),
                    valid=jnp.asarray(np.asarray(batch["prompt_valid"], bool) & shown))
    return TrainBatch(image=jnp.asarray(batch["image"]), tokens=jnp.asarray(tokens),
                      token_mask=jnp.asarray(mask), answer=jnp.asarray(ans),
                      contact_cam=jnp.asarray(np.asarray(batch["pose_cam"], np.float32)[:, 0]),
                      K=f32("K"), prompt=prompt,
                      valid=jnp.asarray(np.asarray(batch["valid"], bool)))


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the total ``text L_T + proj L_P + ortho L_O`` (paper: 0.4, 0.3, 0.3).

    ``slots_only``: L_T averages over the 11 number slots only instead of all N answer tokens.
    Constrained decoding forces the other N - 11 = 57 tokens, so their cross-entropy teaches
    the policy nothing, and averaged in it leaves the contact pixel 2/68 of L_T.
    """

    text: float = 0.4
    proj: float = 0.3
    ortho: float = 0.3
    slots_only: bool = False

    @classmethod
    def from_config(cls, cfg: ModelConfig) -> LossWeights:
        """The weights a ModelConfig carries (``w_text``, ``w_proj``, ``w_ortho``)."""
        return cls(text=cfg.w_text, proj=cfg.w_proj, ortho=cfg.w_ortho)


def loss_terms(model, batch: TrainBatch, weights: LossWeights
               ) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Per-example losses of a teacher-forced forward pass.

    L_T is the cross-entropy of all N answer tokens; L_O and L_P use the expected directions
    under the bin distributions at the 9 direction slots (``heads.direction_bin_logits``).

    Returns:
      total ``[B]`` and ``{"total", "text", "proj", "ortho"}`` (each ``[B]``, unreduced).
    """
    total, terms, _ = _losses_and_logits(model, batch, weights)
    return total, terms


def _losses_and_logits(model, batch: TrainBatch, weights: LossWeights):
    al = model(batch.image, batch.tokens, batch.token_mask, batch.prompt_len - 1)
    al = al[:, :batch.answer.shape[1]]
    if weights.slots_only:
        slot = np.zeros(batch.answer.shape[1], bool)
        slot[get_tokenizer().grammar.slot_pos] = True
        tmask = jnp.broadcast_to(jnp.asarray(slot), batch.answer.shape)
    else:
        tmask = jnp.ones(batch.answer.shape, bool)
    l_t = losses.text_loss(al, batch.answer, tmask)
    d = losses.expected_direction(heads.direction_bin_logits(al))
    l_o = losses.orthogonality_loss(d[:, 0], d[:, 1])
    l_p = losses.projection_loss(d[:, 0], d[:, 1], d[:, 2], batch.contact_cam, batch.K,
                                 batch.prompt)
    total, terms = losses.total_loss(l_t, l_p, l_o, w_text=weights.text, w_proj=weights.proj,
                                     w_ortho=weights.ortho)
    return total, terms, al


def slot_hits(ans_logits: jax.Array, answer: jax.Array) -> jax.Array:
    """``[B, 11]`` bool: the grammar-constrained argmax at each number slot is the target.

    Under teacher forcing; where every slot of an example hits, greedy constrained decoding
    (``decode.decode_jump``) reproduces the target answer exactly, since forced tokens are forced.

    Args:
      ans_logits: ``[B, N, V]`` logits predicting the answer tokens.
      answer: ``[B, N]`` target ids.
    """
    allow = jnp.asarray(decode.allowed_table())
    slots = jnp.asarray(get_tokenizer().grammar.slot_pos)
    lg = jnp.where(allow[slots], ans_logits[:, slots], -jnp.inf)
    return jnp.argmax(lg, -1) == answer[:, slots]


def masked_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of ``x [B]`` over ``valid [B]`` examples (0 when none is valid)."""
    v = valid.astype(jnp.float32)
    return jnp.sum(x * v) / jnp.maximum(jnp.sum(v), 1.0)


@struct.dataclass
class TrainState:
    """What a training step updates, plus the frozen rest of the model.

    Attributes:
      trainable: params the freeze filter selects (differentiated and updated).
      frozen: every other leaf (passed through unchanged).
      opt_state: optimizer state of ``trainable``.
      step: scalar int32 count of steps taken.
      graphdef: the model structure (static).
    """

    trainable: nnx.State
    frozen: nnx.State
    opt_state: optax.OptState
    step: jax.Array
    graphdef: nnx.GraphDef = struct.field(pytree_node=False)

    def model(self):
        """The current model (``nnx.merge`` of graphdef, trainable and frozen)."""
        return nnx.merge(self.graphdef, self.trainable, self.frozen)


DATA_AXIS = "data"


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh (axis ``"data"``) over ``devices`` (default: every visible device)."""
    devs = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devs.reshape(-1), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array (params, optimizer state, logged terms)."""
    return NamedSharding(mesh, PartitionSpec())


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over the mesh's ``"data"`` axis."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def host(x) -> np.ndarray:
    """An array's value on this process: the whole array, or for one that spans processes
    (replicated: params, optimizer state, logged terms) this process's copy."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        x = x.addressable_data(0)
    return np.asarray(x)


def host_tree(tree):
    """``host`` on every leaf (a TrainState keeps its static graphdef)."""
    return jax.tree_util.tree_map(host, tree)


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> bool:
    """Joins a ``jax.distributed`` job of ``num_processes`` processes (one per host) whose
    process 0 listens at ``coordinator`` (``HOST:PORT``); call before any computation.

    On CPUs the collectives across processes run over gloo (GPUs use NCCL). Returns whether
    this process is the writer (process 0): every process computes, one writes.
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)
    return jax.process_index() == 0


def from_writer(x):
    """``x`` as process 0 holds it, on every process (a decision the processes must share:
    a wall-time cap, a stop); ``x`` itself with one process. ``x``: a host scalar or array."""
    if jax.process_count() == 1:
        return x
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(x)))


class ProcessMismatchError(ValueError):
    """Processes of one ``jax.distributed`` job disagree on what they must share."""


def check_same(value: int, what: str) -> None:
    """Raises unless every process holds the same integer ``value`` (no-op with one).

    Raises:
      ProcessMismatchError: naming ``what`` and each process's value.
    """
    if jax.process_count() == 1:
        return
    from jax.experimental import multihost_utils

    got = np.asarray(multihost_utils.process_allgather(np.int64(value))).ravel()
    if (got != got[0]).any():
        raise ProcessMismatchError(f"{what} differs across processes: "
                         + ", ".join(f"process {i}: {int(v)}" for i, v in enumerate(got)))


def put_global(tree, sharding: NamedSharding):
    """``jax.device_put(tree, sharding)``, also for a mesh that spans processes.

    With several processes (``jax.distributed``, one per host) every process holds the same
    host values of the whole tree (the same seeds, the same data order) and gives the shards
    its own devices hold (``jax.make_array_from_callback``); no bytes cross hosts here.
    """
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def one(x):
        x = host(x)  # a replicated leaf already placed: its copy here
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(one, tree)


def shard_batch(batch: TrainBatch, mesh: Mesh) -> TrainBatch:
    """``batch`` placed with its B examples split over the mesh (every leaf is ``[B, ...]``;
    on a mesh spanning processes each process passes the whole global batch, ``put_global``).

    Raises:
      ValueError: B not divisible by the number of devices.
    """
    B, n = int(batch.valid.shape[0]), mesh.size
    if B % n:
        raise ValueError(f"batch of {B} does not split over {n} devices; use a batch size "
                         f"divisible by {n}")
    return put_global(batch, batch_sharding(mesh))


def make_train_step(model, tx: optax.GradientTransformation, *, weights: LossWeights,
                    trainable: str, mesh: Mesh | None = None
                    ) -> tuple[Callable[[TrainState, TrainBatch], tuple[TrainState, dict]],
                               TrainState]:
    """Splits ``model`` by the freeze filter and builds a jitted training step.

    Data parallel: with a ``mesh`` the state is replicated on its devices and the step
    expects a batch split over them (``shard_batch``); XLA turns the masked batch means into
    one all-reduce, so the update is that of the whole batch on one device (up to float
    summation order). The same call runs on 1 or N devices.

    Args:
      model: ``VLA`` (its current params are the initial state).
      tx: optax optimizer (schedules included).
      weights: loss weights.
      trainable: regex over param paths (e.g. ``config.TRAIN_ALL``, ``TRAIN_ADAPTERS``);
        only the params it selects are differentiated and changed.
      mesh: 1-D ``"data"`` mesh (``data_mesh``); None: a plain jit on the default device.

    Returns:
      ``(step, state)``: ``step(state, batch) -> (state, terms)`` is jitted (one compile per
      batch shape); ``terms`` holds the masked batch means (scalars, for logging) of the
      losses ``total``, ``text``, ``proj``, ``ortho`` and, computed before the update, of
      ``slot_acc`` (number slots right under teacher forcing) and ``exact`` (examples with
      every slot right, see ``slot_hits``).
    """
    graphdef, tr, fr = split_trainable(model, trainable)

    def loss(tr, fr, batch):
        _, terms, al = _losses_and_logits(nnx.merge(graphdef, tr, fr), batch, weights)
        hits = jax.lax.stop_gradient(slot_hits(al, batch.answer))
        terms = dict(terms, slot_acc=jnp.mean(hits, -1), exact=jnp.all(hits, -1))
        means = {k: masked_mean(v.astype(jnp.float32), batch.valid) for k, v in terms.items()}
        return means["total"], means

    def step(state: TrainState, batch: TrainBatch):
        grads, terms = jax.grad(loss, has_aux=True)(state.trainable, state.frozen, batch)
        updates, opt_state = tx.update(grads, state.opt_state, state.trainable)
        return state.replace(trainable=optax.apply_updates(state.trainable, updates),
                             opt_state=opt_state, step=state.step + 1), terms

    state = TrainState(trainable=tr, frozen=fr, opt_state=tx.init(tr),
                       step=jnp.zeros((), jnp.int32), graphdef=graphdef)
    if mesh is None:
        return jax.jit(step), state
    rep = replicated(mesh)
    return (jax.jit(step, in_shardings=(rep, batch_sharding(mesh)), out_shardings=(rep, rep)),
            put_global(state, rep))
