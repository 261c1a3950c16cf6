"""Automatic prompts from observations: a mask-based contact and a learned 32-line scorer.

An honest substitute for the paper's Grounded-DINO box centre + GPT-4 choosing among 32
candidate lines (neither model is available here):

- contact: the centre of the target part's box in the image (the detector's output, here the
  part mask, e.g. a segmentation render), moved to the nearest pixel of the mask;
- directions: for each stroke (red -z, green -y, yellow M) a small MLP scores the 32 image
  directions ``k * 360/32`` degrees from per-candidate features computed only from the depth
  map and the mask (observed normal at the contact, the mask's principal axis, the direction
  to the mask centre); trained with softmax cross-entropy on simulated ground truth.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from crayon_jax import padded
from crayon_jax.prompts import lift
from crayon_jax.types import Prompt

N_CANDIDATES = 32
STROKES = ("up", "forward", "move")
N_FEATURES = 13


def candidate_directions(n: int = N_CANDIDATES) -> np.ndarray:
    """Unit 2D directions (drow, dcol) ``[n, 2]`` at angles ``k * 360 / n`` from +col."""
    a = np.arange(n) * 2 * np.pi / n
    return np.stack([np.sin(a), np.cos(a)], -1)


def contact_from_mask(mask: np.ndarray) -> np.ndarray:
    """The part's box centre, moved to the nearest mask pixel (continuous (row, col) ``[2]``).

    Raises:
      ValueError: empty mask.
    """
    m = np.asarray(mask, bool)
    pix = np.argwhere(m)
    if len(pix) == 0:
        raise ValueError("empty part mask: no contact can be proposed")
    centre = (pix.min(0) + pix.max(0) + 1) / 2.0
    r, c = np.floor(centre).astype(int)
    if not m[r, c]:
        d = np.hypot(pix[:, 0] + 0.5 - centre[0], pix[:, 1] + 0.5 - centre[1])
        r, c = pix[int(np.argmin(d))]
    return np.array([r + 0.5, c + 0.5])


def candidate_features(depth: np.ndarray, K: np.ndarray, mask: np.ndarray,
                       contact_px: np.ndarray) -> np.ndarray:
    """Per-candidate features ``[32, N_FEATURES]`` from observations only.

    For candidate direction d: d itself; the image projection of the observed normal n at
    the contact (unit, and its length = how much the surface is turned away); n's camera z;
    cos / |cos| / sin of the angle between d and that projection; the same against the mask's
    principal axis (its elongation too) and against the direction to the mask centroid.
    """
    d = candidate_directions()
    n = lift.normal_at(depth, contact_px, K)  # depth_normals' value there, from 3 x 3 pixels
    n_img = np.array([n[1], n[0]])  # (drow, dcol) ~ (y, x) of the camera-frame normal
    n_len = np.linalg.norm(n_img)
    n_u = n_img / max(n_len, 1e-9)
    pix = np.argwhere(np.asarray(mask, bool)) + 0.5
    cen = pix.mean(0)
    cov = np.cov((pix - cen).T) if len(pix) > 2 else np.eye(2)
    evals, evecs = np.linalg.eigh(cov)
    axis = evecs[:, -1]
    elong = 1.0 - evals[0] / max(evals[-1], 1e-9)
    to_c = cen - contact_px
    to_c = to_c / max(np.linalg.norm(to_c), 1e-9)

    def rel(v):
        cos = d @ v
        sin = d[:, 0] * v[1] - d[:, 1] * v[0]
        return [cos, np.abs(cos), sin]

    one = np.ones(len(d))
    f = [d[:, 0], d[:, 1], n_len * one, n[2] * one, *rel(n_u), *rel(axis), elong * one,
         *rel(to_c)[:2]]
    return np.stack(f, -1).astype(np.float32)


def nearest_candidate(offset_px: np.ndarray) -> np.ndarray:
    """Index ``[...]`` of the candidate direction nearest to (drow, dcol) offsets ``[..., 2]``."""
    return np.argmax(np.asarray(offset_px) @ candidate_directions().T, -1)


@dataclasses.dataclass(frozen=True)
class ScorerConfig:
    """MLP scorer: hidden width, Adam learning rate, full-batch steps, L2 weight."""

    hidden: int = 32
    lr: float = 3e-3
    steps: int = 400
    weight_decay: float = 1e-4


def init_scorer(key: jax.Array, cfg: ScorerConfig = ScorerConfig()) -> dict:
    """Parameters of one scorer per stroke: ``{stroke: {w1, b1, w2}}``."""
    out = {}
    for s, k in zip(STROKES, jax.random.split(key, len(STROKES)), strict=True):
        k1, k2 = jax.random.split(k)
        out[s] = dict(w1=jax.random.normal(k1, (N_FEATURES, cfg.hidden)) / np.sqrt(N_FEATURES),
                      b1=jnp.zeros(cfg.hidden),
                      w2=jax.random.normal(k2, (cfg.hidden,)) / np.sqrt(cfg.hidden))
    return out


def score(params: dict, feats: jax.Array) -> jax.Array:
    """Logits ``[..., 32]`` of one stroke's scorer for features ``[..., 32, N_FEATURES]``."""
    h = jax.nn.gelu(feats @ params["w1"] + params["b1"])
    return h @ params["w2"]


def scorer_loss(params: dict, feats: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """Masked mean cross-entropy; feats ``[N, 32, F]``, target ``[N]`` int, mask ``[N]``."""
    logp = jax.nn.log_softmax(score(params, feats), -1)
    nll = -jnp.take_along_axis(logp, target[:, None], -1)[:, 0]
    return jnp.sum(nll * mask) / jnp.maximum(mask.sum(), 1)


def train_scorer(key: jax.Array, feats: np.ndarray, targets: dict[str, np.ndarray],
                 masks: dict[str, np.ndarray], cfg: ScorerConfig = ScorerConfig()
                 ) -> tuple[dict, dict]:
    """Trains the three stroke scorers full-batch with Adam.

    Args:
      feats: ``[N, 32, N_FEATURES]``; targets: stroke -> ``[N]`` candidate index;
      masks: stroke -> ``[N]`` bool (the stroke exists in that sample).

    Returns:
      (params, {stroke: [first loss, last loss]}).
    """
    params = init_scorer(key, cfg)
    opt = optax.adamw(cfg.lr, weight_decay=cfg.weight_decay)
    x = jnp.asarray(feats)
    hist = {}
    for s in STROKES:
        t, m = jnp.asarray(targets[s]), jnp.asarray(masks[s], jnp.float32)
        p, st = params[s], opt.init(params[s])

        @jax.jit
        def step(p, st, t=t, m=m):
            loss, g = jax.value_and_grad(scorer_loss)(p, x, t, m)
            up, st = opt.update(g, st, p)
            return optax.apply_updates(p, up), st, loss

        first = None
        for _ in range(cfg.steps):
            p, st, loss = step(p, st)
            first = float(loss) if first is None else first
        params[s] = p
        hist[s] = [first, float(loss)]
    return params, hist


def _picks(params: dict, feats: jax.Array) -> jax.Array:
    """The best-scored candidate of each stroke: ``[..., 3]`` int (``STROKES`` order) for
    features ``[..., 32, N_FEATURES]``."""
    return jnp.stack([jnp.argmax(score(params[s], feats), -1) for s in STROKES], -1)


def _prompts(pick, depth: np.ndarray, K: np.ndarray, mask: np.ndarray, length_px: float
             ) -> tuple[Prompt, np.ndarray]:
    """``auto_prompt`` of ``n`` views with ``pick(features [n, 32, F]) -> [n, 3]``; views with an
    empty mask get a zero row and ``seen`` False."""
    n = len(depth)
    seen = np.ones(n, bool)
    contact = np.zeros((n, 2))
    feats = np.zeros((n, N_CANDIDATES, N_FEATURES), np.float32)
    for i in range(n):
        try:
            contact[i] = contact_from_mask(mask[i])
        except ValueError:
            seen[i] = False
            continue
        feats[i] = candidate_features(depth[i], K[i], mask[i], contact[i])
    idx = np.asarray(pick(feats)) if n else np.zeros((0, len(STROKES)), np.int32)
    off = (length_px * candidate_directions()[idx]).astype(np.float32)  # [n, 3, 2]
    return Prompt(contact_px=contact.astype(np.float32), up_px=off[:, 0], forward_px=off[:, 1],
                  move_px=off[:, 2], valid=np.ones((n, 4), bool)), seen


def make_auto_prompter(params: dict, length_px: float = 10.0):
    """``auto_prompt`` for a batch of views, the scorer jitted once per padded batch size.

    Returns:
      ``prompts(depth [n, H, W], K [n, 3, 3], mask [n, H, W]) -> (Prompt, seen)``: numpy leaves
      ``[n, ...]``; ``seen [n]`` is False where the mask is empty (that row is zeros).
    """
    pick = padded.jit_padded(lambda f: _picks(params, f))
    return lambda depth, K, mask: _prompts(pick, depth, K, mask, length_px)


def auto_prompt(params: dict, depth: np.ndarray, K: np.ndarray, mask: np.ndarray,
                length_px: float = 10.0) -> Prompt:
    """A full level-(d) prompt from observations: mask contact + best-scored candidates.

    Stroke offsets are ``length_px`` long along the chosen directions (the scorer picks
    directions only). One view, the scorer run eagerly; ``make_auto_prompter`` batches views.

    Raises:
      ValueError: empty mask (no contact can be proposed).
    """
    pr, seen = _prompts(lambda f: _picks(params, jnp.asarray(f)), np.asarray(depth)[None],
                        np.asarray(K)[None], np.asarray(mask)[None], length_px)
    if not seen[0]:
        contact_from_mask(mask)  # raises its ValueError
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x[0]), pr)


def scorer_to_arrays(params: dict, meta: dict | None = None) -> dict[str, np.ndarray]:
    """The three stroke scorers as flat arrays ``<stroke>/<name>`` plus a JSON ``meta`` (what
    they were trained on), for an ``.npz`` file (``scorer_from_arrays`` reads it back)."""
    import json

    flat = {f"{s}/{k}": np.asarray(v) for s in STROKES for k, v in params[s].items()}
    flat["meta"] = np.array(json.dumps(meta or {}))
    return flat


def scorer_from_arrays(arrays, name: str = "scorer") -> tuple[dict, dict]:
    """``(params, meta)`` from ``scorer_to_arrays``'s arrays (a dict or an open ``.npz``).

    Raises:
      ValueError: not a scorer (names what is missing), or made for other features.
    """
    import json

    keys = set(arrays.keys())
    need = [f"{s}/{k}" for s in STROKES for k in ("w1", "b1", "w2")]
    missing = [k for k in need if k not in keys]
    if missing:
        raise ValueError(f"{name} is not an auto-prompt scorer (missing {missing[0]})")
    params = {s: {k: jnp.asarray(arrays[f"{s}/{k}"]) for k in ("w1", "b1", "w2")}
              for s in STROKES}
    meta = json.loads(str(arrays["meta"])) if "meta" in keys else {}
    if params["up"]["w1"].shape[0] != N_FEATURES:
        raise ValueError(f"{name}: scorer for {params['up']['w1'].shape[0]} features, this code "
                         f"computes {N_FEATURES}; retrain it (experiments.auto_prompt_eval)")
    return params, meta
