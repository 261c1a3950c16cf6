"""Evaluation policies on one interface: observed view -> world contact pose + reason code.

Every policy maps an ``EvalView`` (renders, drawn prompt, question text, camera) to an
``Answer`` (world Pose, prediction-stage reason per trial). ``make_policy`` resolves a spec:

- ``oracle``: the ground-truth pose itself (replay; ignores the image).
- ``oracle~D``: the ground-truth pose with its contact moved D mm and its approach tilted D
  degrees at random (``geometry.perturb_pose``): the sensitivity curve of the protocol.
- ``geometric``: no learning. The prompt is read back from the pixels (``extract_prompt``) and
  lifted with the observed depth (``lift.lift_prompts``). Rules where the level lacks a
  direction: no red stroke (level a) -> z = -observed normal; no green stroke -> y any
  direction perpendicular to z; no yellow stroke (levels a-c) -> M = -z for pull, +z for push
  (move straight out of / into the surface). With a yellow stroke, M is the direction in the
  stroke's plane closest to that same prior (``lift.move_in_stroke_plane``).
- ``random``: a uniformly random object pixel lifted with depth, uniformly random z, y, M.
- ``vla:<checkpoint dir>``: a trained VLA (greedy constrained decoding of
  ``model.policy.make_policy_fn``) on the prompted image and question, its answer lifted by
  ``lift.pose_from_prediction``. The model itself is loaded by the caller (``experiments/``),
  so ``eval/`` never imports ``train/``.
- ``text-only:<dir>``: the same VLA given the clean render (no crayons drawn) and the full
  question text: how much the drawn prompt adds for a model trained with it.
- ``no-prompt:<dir>``: the paper's "w/o visual prompt" row: a VLA *trained* on clean renders
  with the question text, evaluated the same way (the CLI checks that the checkpoint was
  trained so).
- ``auto:<dir>``: the paper's automatic prompts fed to the VLA. A level-(d) prompt is made
  from the observation alone (``prompts.auto.auto_prompt``: the target part's box centre as
  contact, a learned scorer choosing each stroke among 32 directions from depth-map features;
  the scorer is trained on train-split objects by ``experiments.auto_prompt_eval --save``),
  drawn and written as the question, and the VLA answers it. The GT prompt is not used.
- ``best-of-N:<dir>`` (e.g. ``best-of-16:runs/train_cpu``): inference-time search. The greedy
  answer plus N - 1 constrained samples (temperature 1) are scored by the VLA's own
  log-likelihood (``model.policy.make_best_of_n_fn``) and the best is rolled out.
- ``noise-P:<spec>`` (e.g. ``noise-20:geometric``, ``noise-20:vla:runs/x``): the paper's
  tolerance study. The GT prompt's three 2D directions are each turned by ``atan(P / 100)``
  (``prompts.noise.perturb_prompt``, mode ``perp``, low = high = P %: 5.7, 11.3, 16.7, 21.8
  degrees for 10-40 %; the contact stays exact), redrawn and rewritten into the question, and
  the inner policy answers that. Draws depend on (group, P) only, so every policy at one P
  sees the same noisy prompts.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants, geometry
from crayon_jax.names import did_you_mean
from crayon_jax.padded import jit_padded
from crayon_jax.prompts import extract, lift
from crayon_jax.types import Camera, Observation, Pose, Prompt, tree_index

POLICY_NAMES = ("oracle", "oracle~<mm = deg>", "geometric", "random", "vla:<checkpoint dir>",
                "text-only:<dir>", "no-prompt:<dir>", "auto:<dir>", "best-of-<N>:<dir>",
                "noise-<P>:<policy>")
MODEL_KINDS = ("vla", "text-only", "no-prompt", "auto", "best-of-")  # specs <kind>:<checkpoint dir>
_BEST_OF = re.compile(r"^best-of-([1-9]\d*)$")
_NOISE = re.compile(r"^noise-(\d+):(.+)$")
NOISE_SEED = 20250601  # base key of the noise draws (folded with group index and P)


@dataclasses.dataclass(frozen=True)
class EvalView:
    """What a policy may observe for N trials of one scene group (host numpy).

    Attributes:
      rgb: ``[N, H, W, 3]`` uint8 render (no prompt); depth: ``[N, H, W]`` metric depth;
      object_mask: ``[N, H, W]`` bool pixels of the object; part_mask: ``[N, H, W]`` bool
      pixels of the target link (the detector output ``auto`` starts from); camera: Camera
      ``[N]``.
      level: prompt level; image: ``[N, H, W, 3]`` render with the level's crayons drawn;
      question: N question strings (the level's text, as in training).
      task_sign: ``[N]`` +1 pull / -1 push (in the question text too).
      gt: ground-truth Pose ``[N]`` (world; only ``oracle`` reads it).
      prompt: the GT Prompt ``[N]`` the crayons were drawn from (for error records only).
      group: index of the scene group (keys per-group random draws that must not depend on
        the sweep's order, e.g. ``noise-P``).
    """

    rgb: np.ndarray
    depth: np.ndarray
    object_mask: np.ndarray
    part_mask: np.ndarray
    camera: Camera
    level: str
    image: np.ndarray
    question: list[str]
    task_sign: np.ndarray
    gt: Pose
    prompt: Prompt
    group: int = 0

    @property
    def n(self) -> int:
        """Trials in the view batch."""
        return int(self.task_sign.shape[0])


@dataclasses.dataclass(frozen=True)
class Answer:
    """A policy's answers for N trials (host numpy).

    Attributes:
      pose: world Pose ``[N]`` (NaN where nothing could be lifted).
      reason: ``[N]`` int32 prediction-stage reason (``constants.REASON_ID``; 0 = ok).
      contact_px: ``[N, 2]`` answered contact (row, col), NaN if none.
    """

    pose: Pose
    reason: np.ndarray
    contact_px: np.ndarray


Policy = Callable[[EvalView, jax.Array], Answer]


def draw_prompts(rgb: np.ndarray, prompt: Prompt, level: str, task_sign: np.ndarray
                 ) -> tuple[np.ndarray, list[str]]:
    """The crayons of ``prompt`` drawn at ``level`` and the level's question, per trial.

    Args:
      rgb: ``[N, H, W, 3]`` uint8 clean renders; prompt: Prompt ``[N]`` (host);
      level: "a".."d"; task_sign: ``[N]`` +1 pull / -1 push.

    Returns:
      ``(images [N, H, W, 3] uint8, N question strings)``, as in training (``prompts.draw``,
      ``prompts.text``).
    """
    from crayon_jax.prompts import draw, text

    images, questions = [], []
    for i in range(rgb.shape[0]):
        pr = tree_index(prompt, i)
        images.append(draw.draw_prompt(rgb[i], pr, level))
        questions.append(text.question_for(pr, level, "pull" if float(task_sign[i]) > 0
                                           else "push"))
    return np.stack(images), questions


def oracle(view: EvalView, key: jax.Array) -> Answer:
    """Replays the ground-truth pose."""
    del key
    gt = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), view.gt)
    return Answer(pose=gt, reason=np.zeros(view.n, np.int32),
                  contact_px=np.asarray(view.prompt.contact_px, np.float64))


# Row i of a group is perturbed with fold_in(key, i) (on jax 0.10 the same draws as the earlier
# split(key, n)[i]: the A/B of BENCHMARKS.md gave the same poses), so a
# draw does not depend on the padded size; every oracle~D shares the compiles (D is an input).
_perturb_rows = jit_padded(jax.vmap(lambda k, i, p, dist, ang: geometry.perturb_pose(
    jax.random.fold_in(k, i), p, dist, ang)))


def perturbed_oracle(d: float) -> Policy:
    """The oracle with every pose perturbed by ``d`` mm and ``d`` degrees (module doc)."""

    def policy(view: EvalView, key: jax.Array) -> Answer:
        n = view.n
        pose = _perturb_rows(np.broadcast_to(np.asarray(key), (n, *np.shape(key))),
                             np.arange(n, dtype=np.int32), view.gt, np.full(n, d * 1e-3),
                             np.full(n, np.radians(d)))
        return Answer(pose=jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), pose),
                      reason=np.zeros(view.n, np.int32),
                      contact_px=np.asarray(view.prompt.contact_px, np.float64))

    return policy


def _extract_host(image: np.ndarray) -> Prompt | None:
    """The prompt drawn on one image (numpy leaves), None where it cannot be read."""
    try:
        return extract.extract_prompt(image)[0]
    except extract.PromptExtractionError:
        return None


def _extract_worker_init() -> None:
    """Extraction worker processes compute on the host CPU and never claim an accelerator,
    and run OpenCV on one thread (``extract.single_thread_opencv``)."""
    import os

    os.environ["JAX_PLATFORMS"] = "cpu"
    extract.single_thread_opencv()


_POOLS: dict = {}  # workers -> the process pool reading prompts, made on first use


def _ready() -> int:
    """A no-op task: a worker that ran it has imported this module."""
    return 0


def _extract_pool(workers: int):
    if workers not in _POOLS:
        import concurrent.futures
        import multiprocessing

        extract.warm_kernels()  # the workers then load them from numba's cache
        _POOLS[workers] = concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_extract_worker_init)
    return _POOLS[workers]


def start_extract_pool(workers: int) -> None:
    """Starts ``extract_prompts``' pool of ``workers`` processes now, without waiting for it,
    so that their start-up (a spawned interpreter importing JAX and this package, seconds on a
    busy host) overlaps the caller's set-up instead of its first geometric group."""
    if workers > 0:
        pool = _extract_pool(workers)
        for _ in range(workers):
            pool.submit(_ready)


def read_ahead(images: np.ndarray, workers: int = 0) -> Callable[[], list[Prompt | None]]:
    """``extract_prompts`` started now: with ``workers`` > 0 the images are queued to the
    pool at once and read while the caller goes on; the returned call waits for the results
    (in this process, ``workers`` <= 0, it reads them then)."""
    if workers <= 0 or len(images) < 2:
        return lambda: [_extract_host(im) for im in images]
    it = _extract_pool(workers).map(  # Executor.map queues every chunk here
        _extract_host, list(images), chunksize=max(1, len(images) // (4 * workers)))
    return lambda: list(it)


def extract_prompts(images: np.ndarray, workers: int = 0) -> list[Prompt | None]:
    """``extract.extract_prompt`` of every image ``[N, H, W, 3]`` (None where unreadable), in
    this process or in ``workers`` spawned processes (kept for the process's life); the
    results are the same either way."""
    return read_ahead(images, workers)()


def geometric(view: EvalView, key: jax.Array, workers: int = 0,
              prompts: list[Prompt | None] | None = None) -> Answer:
    """Extracts the drawn prompt from the pixels and lifts it with depth (rules in module doc);
    ``workers`` > 0 reads the images in that many processes (``extract_prompts``), ``prompts``
    (one per view) are the images read already. The lift of all the readable views is one
    batched ``lift.lift_prompts``."""
    del key
    n = view.n
    fields = {f: np.full((n, 3), np.nan) for f in ("contact", "up", "forward", "move_dir")}
    reason = np.zeros(n, np.int32)
    contact_px = np.full((n, 2), np.nan)
    if prompts is None:
        prompts = extract_prompts(view.image, workers)
    h, w = view.depth.shape[1:]
    keep = []
    for i in range(n):
        pr = prompts[i]
        if pr is None:
            reason[i] = constants.REASON_ID["unparsed"]
            continue
        contact_px[i] = pr.contact_px
        ri, ci = (int(np.floor(v)) for v in pr.contact_px)
        if not (0 <= ri < h and 0 <= ci < w) or not view.object_mask[i][ri, ci]:
            reason[i] = constants.REASON_ID["off_object"]
            continue
        keep.append(i)
    if keep:
        idx = np.asarray(keep)
        stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *(prompts[i] for i in keep))
        pose, valid, _ = lift.lift_prompts(
            stacked, view.depth[idx], jax.tree_util.tree_map(lambda x: np.asarray(x)[idx],
                                                             view.camera),
            task_sign=np.asarray(view.task_sign)[idx])
        reason[idx[~valid[:, 0]]] = constants.REASON_ID["no_depth"]
        lifted = idx[valid[:, 0]]
        for f in fields:
            fields[f][lifted] = getattr(pose, f)[valid[:, 0]]
    return Answer(pose=Pose(**fields), reason=reason, contact_px=contact_px)


@dataclasses.dataclass(frozen=True)
class Geometric:
    """``geometric`` reading in ``workers`` processes, as a policy that can start its reading
    ahead: ``harness.evaluate_group`` calls ``read_ahead(view)`` before the group's other rows
    and passes its result back, so the workers read while this process answers those rows.
    The answers are ``geometric``'s."""

    workers: int = 0
    ahead: bool = True  # False: read when answered (the A/B of BENCHMARKS.md)

    def read_ahead(self, view: EvalView) -> Callable[[], list[Prompt | None]] | None:
        """The view's reading started in the pool (None in this process, where there is
        nothing to gain, or with ``ahead`` off)."""
        if self.workers <= 0 or not self.ahead:
            return None
        return read_ahead(view.image, self.workers)

    def __call__(self, view: EvalView, key: jax.Array, ahead=None) -> Answer:
        return geometric(view, key, self.workers, None if ahead is None else ahead())


_lift_points = jit_padded(lambda rc, z, cam: lift.lift_point(rc, z, cam)[1])


def random_policy(view: EvalView, key: jax.Array) -> Answer:
    """A random object pixel lifted with depth; random z, y ⟂ z and M (uniform on the sphere)."""
    n = view.n
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
    rc = np.full((n, 2), np.nan)
    depth = np.ones(n)
    reason = np.zeros(n, np.int32)
    for i in range(n):
        pix = np.argwhere(view.object_mask[i] & np.isfinite(view.depth[i]))
        if not len(pix):
            reason[i] = constants.REASON_ID["off_object"]
            continue
        r, c = pix[rng.integers(len(pix))]
        rc[i] = (r + 0.5, c + 0.5)
        depth[i] = view.depth[i][r, c]
    p_w = _lift_points(np.nan_to_num(rc), depth, view.camera)
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)
    z = unit(rng.normal(size=(n, 3)))
    y = rng.normal(size=(n, 3))
    y = unit(y - np.sum(y * z, 1, keepdims=True) * z)
    m = unit(rng.normal(size=(n, 3)))
    bad = (reason != 0)[:, None]
    nan = lambda x: np.where(bad, np.nan, x)
    return Answer(pose=Pose(contact=nan(np.asarray(p_w, np.float64)), up=nan(z), forward=nan(y),
                            move_dir=nan(m)), reason=reason, contact_px=rc)


def make_vla_policy(model, batch_size: int = 64, *, clean_image: bool = False,
                    best_of: int = 1, temperature: float = 1.0, stepwise: bool = False
                    ) -> Policy:
    """A policy answering with a trained VLA (constrained decoding).

    The jitted decoder is built once (``make_policy_fn``, or ``make_best_of_n_fn`` when
    ``best_of > 1``); questions are tokenised with the model's prompt length and each group is
    padded to a multiple of ``batch_size`` rows, so a sweep compiles once per (batch shape,
    kept prompt length).

    Args:
      model: a ``VLA``; batch_size: rows per policy call.
      clean_image: feed the render without crayons (``text-only`` / ``no-prompt``) instead of
        the prompted image; the question text is the same.
      best_of: candidates per observation (1: greedy decoding); temperature: their sampling
        temperature.
      stepwise: decode one token per ``lax.scan`` step (``decode_candidates_stepwise``)
        instead of jump-forward chunks: the same greedy answers, a program that compiles ~3x
        faster and runs ~1.5x slower (this CPU), for cold starts where the compile dominates;
        best-of-N then encodes each prompt once for its N candidates.
    """
    from crayon_jax.model.policy import make_best_of_n_fn, make_policy_fn
    from crayon_jax.model.tokenizer import get_tokenizer

    if best_of > 1:
        search = make_best_of_n_fn(model, best_of, temperature, stepwise=stepwise)
        fn = lambda obs, key: search(obs, key)[0]  # noqa: E731
    else:
        greedy = make_policy_fn(model, stepwise=stepwise)
        fn = lambda obs, key: greedy(obs)  # noqa: E731
    L = model.cfg.max_prompt_len
    tok = get_tokenizer()

    def policy(view: EvalView, key: jax.Array) -> Answer:
        n = view.n
        tokens, mask = tok.encode_prompts(view.question, L)
        images = view.rgb if clean_image else view.image
        preds = []
        for j, s in enumerate(range(0, n, batch_size)):
            idx = np.arange(s, min(n, s + batch_size))
            pad = np.concatenate([idx, np.full(batch_size - len(idx), idx[-1])])
            obs = Observation(image=jnp.asarray(images[pad]), tokens=jnp.asarray(tokens[pad]),
                              token_mask=jnp.asarray(mask[pad]))
            out = jax.tree_util.tree_map(np.asarray, fn(obs, jax.random.fold_in(key, j)))
            k = len(idx)
            preds.append(jax.tree_util.tree_map(lambda x, k=k: x[:k], out))
        pred = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *preds)
        pose, reason = lift.pose_from_prediction(pred, view.depth, view.object_mask, view.camera)
        return Answer(pose=pose, reason=reason, contact_px=np.asarray(pred.contact_px, np.float64))

    return policy


def make_auto_policy(inner: Policy, scorer: dict) -> Policy:
    """A prompt-reading policy answering automatic level-(d) prompts (module doc, ``auto``).

    Args:
      inner: the policy that reads the prompted view (``make_vla_policy``); it gets the view
        with ``image`` / ``question`` replaced by the automatic prompt's drawing and text.
      scorer: ``prompts.auto`` stroke-scorer params.
    """
    from crayon_jax.prompts import auto

    prompter = auto.make_auto_prompter(scorer)

    def policy(view: EvalView, key: jax.Array) -> Answer:
        prompts, seen = prompter(view.depth, np.asarray(view.camera.K), view.part_mask)
        # where the part is not visible there is nothing to prompt: the GT drawing stands in
        # as a placeholder and the trial fails (reason below)
        stacked = jax.tree_util.tree_map(
            lambda a, g: np.where(seen.reshape((-1,) + (1,) * (a.ndim - 1)), a,
                                  np.asarray(g, a.dtype)), prompts, view.prompt)
        images, questions = draw_prompts(view.rgb, stacked, "d", view.task_sign)
        auto_view = dataclasses.replace(view, level="d", image=images, question=questions)
        ans = inner(auto_view, key)
        reason = np.where(seen, ans.reason, constants.REASON_ID["off_object"]).astype(np.int32)
        return dataclasses.replace(ans, reason=reason)

    return policy


def make_noisy_policy(inner: Policy, percent: int) -> Policy:
    """``inner`` answering the GT prompt with its 2D directions turned by ``atan(percent /
    100)`` (module doc, ``noise-P``): strokes redrawn, question rewritten, contact exact."""
    from crayon_jax.prompts import noise

    frac = percent / 100.0

    def policy(view: EvalView, key: jax.Array) -> Answer:
        k = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(NOISE_SEED), view.group),
                               percent)
        noisy = jax.tree_util.tree_map(np.asarray, noise.perturb_prompt(
            k, jax.tree_util.tree_map(jnp.asarray, view.prompt), frac, frac, "perp"))
        images, questions = draw_prompts(view.rgb, noisy, view.level, view.task_sign)
        return inner(dataclasses.replace(view, image=images, question=questions), key)

    return policy


def noise_spec(spec: str) -> tuple[int, str] | None:
    """``(P, inner spec)`` of a ``noise-P:<spec>`` policy, None for the others.

    Raises:
      ValueError: P over 100, or an inner policy that does not read the drawn prompt.
    """
    m = _NOISE.match(spec)
    if m is None:
        return None
    percent, inner = int(m.group(1)), m.group(2)
    if percent > 100:
        raise ValueError(f"policy {spec!r}: noise-P takes P in percent, 0-100")
    if is_level_free(inner) or inner.startswith(("text-only:", "no-prompt:")):
        raise ValueError(f"policy {spec!r}: {inner} does not read the drawn prompt; noise-P "
                         "wraps geometric, vla:<dir> or best-of-N:<dir>")
    return percent, inner


def reads_drawn_prompt(spec: str) -> bool:
    """True for the policies that read the drawn GT prompt themselves: ``geometric``,
    ``vla:<dir>`` and ``best-of-N:<dir>`` (not ``text-only`` / ``no-prompt``, which see the
    clean render, ``auto``, which draws its own, or the ``noise-P`` wrapper).

    Raises:
      ValueError: a malformed model spec (``model_spec``).
    """
    if spec == "geometric":
        return True
    ms = model_spec(spec)
    return (ms is not None and noise_spec(spec) is None
            and (ms[0] == "vla" or _BEST_OF.match(ms[0]) is not None))


def model_spec(spec: str) -> tuple[str, str] | None:
    """``(kind, checkpoint dir)`` of a model-backed spec (``vla:``, ``text-only:``,
    ``no-prompt:``, ``best-of-N:``, or one of those inside ``noise-P:``), None for the others;
    kind keeps its N (``best-of-16``).

    Raises:
      ValueError: a model kind with no folder, or a malformed ``best-of-N`` / ``noise-P``.
    """
    noisy = noise_spec(spec)
    if noisy is not None:
        return model_spec(noisy[1])
    kind, sep, path = spec.partition(":")
    if not sep or not (kind in MODEL_KINDS or kind.startswith("best-of")):
        return None
    if kind.startswith("best-of") and not _BEST_OF.match(kind):
        raise ValueError(f"policy {spec!r}: write best-of-N:<checkpoint dir> with N >= 1, e.g. "
                         "best-of-16:runs/train_cpu")
    if not path:
        raise ValueError(f"policy {spec!r}: name the checkpoint folder after the colon")
    return kind, path


LEVEL_FREE = ("oracle", "random", "auto")  # policies that ignore the drawn GT prompt


def is_level_free(spec: str) -> bool:
    """True for policies that ignore the drawn prompt (evaluated once, level ``-``)."""
    m = _NOISE.match(spec)
    if m is not None:
        return is_level_free(m.group(2))
    return spec.split(":")[0].split("~")[0] in LEVEL_FREE


def make_policy(spec: str, load_model: Callable[[str], object] | None = None,
                batch_size: int = 64, auto_scorer: dict | None = None,
                extract_workers: int = 0, stepwise: bool = False,
                read_ahead: bool = True) -> Policy:
    """Resolves a policy spec (module doc).

    Args:
      spec: ``oracle`` | ``oracle~D`` | ``geometric`` | ``random`` | ``<kind>:<checkpoint dir>``
        with kind ``vla``, ``text-only``, ``no-prompt``, ``auto`` or ``best-of-N`` |
        ``noise-P:<spec>``.
      load_model: ``dir -> VLA`` used for model specs (supplied by the CLI).
      auto_scorer: ``prompts.auto`` scorer params, needed by ``auto:`` specs.
      batch_size: VLA rows per call.
      extract_workers: processes ``geometric`` reads the drawn prompts in (0: this one).
      read_ahead: ``geometric`` in worker processes starts reading a group's images before
        its other rows (``Geometric``).
      stepwise: VLA decoding one token a step (``make_vla_policy``).

    Raises:
      ValueError: unknown spec (with a did-you-mean), or ``vla:`` without a loader.
    """
    noisy = noise_spec(spec)
    if noisy is not None:
        return make_noisy_policy(make_policy(noisy[1], load_model, batch_size, auto_scorer,
                                             extract_workers, stepwise, read_ahead), noisy[0])
    fixed = {"oracle": oracle, "random": random_policy,
             "geometric": (geometric if extract_workers <= 0
                           else Geometric(extract_workers, read_ahead))}
    if spec in fixed:
        return fixed[spec]
    if spec.startswith("oracle~"):
        try:
            d = float(spec[7:])
        except ValueError:
            raise ValueError(f"policy {spec!r}: write oracle~D with D in mm (= degrees), e.g. "
                             "oracle~3") from None
        return perturbed_oracle(d)
    ms = model_spec(spec)
    if ms is not None:
        kind, path = ms
        if load_model is None:
            raise ValueError(f"policy {spec!r} needs a model loader (use the crayon-eval CLI)")
        if kind == "auto":
            if auto_scorer is None:
                raise ValueError(f"policy {spec!r} needs an auto-prompt scorer (crayon-eval "
                                 "--auto-scorer FILE)")
            return make_auto_policy(make_vla_policy(load_model(path), batch_size,
                                                    stepwise=stepwise), auto_scorer)
        m = _BEST_OF.match(kind)  # model_spec has checked its N
        best_of = int(m.group(1)) if m else 1
        return make_vla_policy(load_model(path), batch_size,
                               clean_image=kind in ("text-only", "no-prompt"), best_of=best_of,
                               stepwise=stepwise)
    hint = did_you_mean(spec.partition(":")[0],
                        list(fixed) + [k.rstrip("-") for k in MODEL_KINDS] + ["noise"])
    raise ValueError(f"unknown policy {spec!r}{hint} known: {', '.join(POLICY_NAMES)}")


def make_vla_scorer(model, batch_size: int = 16) -> Callable[[EvalView, np.ndarray], np.ndarray]:
    """``scorer(view, answers [N, K, A]) -> [N, K]``: log-likelihoods of candidate answers
    under a VLA (``decode.answer_log_likelihood``, jitted once per (batch, K, prompt length)),
    on the view's prompted images and questions."""
    from flax import nnx

    from crayon_jax.model import decode
    from crayon_jax.model.tokenizer import get_tokenizer

    graphdef, state = nnx.split(model)

    @jax.jit
    def score(state, obs, answers):
        return decode.answer_log_likelihood(nnx.merge(graphdef, state), obs, answers)

    L = model.cfg.max_prompt_len
    tok = get_tokenizer()

    def scorer(view: EvalView, answers: np.ndarray) -> np.ndarray:
        tokens, mask = tok.encode_prompts(view.question, L)
        out = []
        for s in range(0, view.n, batch_size):
            idx = np.arange(s, min(view.n, s + batch_size))
            pad = np.concatenate([idx, np.full(batch_size - len(idx), idx[-1])])
            obs = Observation(image=jnp.asarray(view.image[pad]), tokens=jnp.asarray(tokens[pad]),
                              token_mask=jnp.asarray(mask[pad]))
            out.append(np.asarray(score(state, obs, jnp.asarray(answers[pad])))[:len(idx)])
        return np.concatenate(out)

    return scorer
