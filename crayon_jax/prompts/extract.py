"""Crayon pixels -> typed Prompt: colour classes, dot fit, occlusion-aware stroke fits (host)."""

from __future__ import annotations

import dataclasses

import cv2
import numba
import numpy as np

from crayon_jax import constants
from crayon_jax.types import Prompt

# Element order of Prompt.valid and of the protocol's draw order (PROTOCOL.md §6).
ELEMENTS = ("contact", "up", "forward", "move")
COLOR_NAMES = {"contact": "blue", "up": "red", "forward": "green", "move": "yellow"}
_PALETTE = np.array([constants.COLORS[e] for e in ELEMENTS], np.int16)  # [4, 3]
BACKGROUND = -1
UNKNOWN = 4  # saturated, crayon-like pixel that matches no crayon colour


class PromptExtractionError(ValueError):
    """The image cannot be read as a crayon prompt; the message names the problem."""


class ImageFormatError(PromptExtractionError):
    """Not an ``[H, W, 3]`` uint8 colour image of the expected size."""


class NoDotError(PromptExtractionError):
    """No blue contact dot in the image."""


class MultipleDotsError(PromptExtractionError):
    """More than one blue contact dot."""


@dataclasses.dataclass(frozen=True)
class ExtractConfig:
    """Tolerances of the extractor.

    Attributes:
      image_size: required (height, width); ``None`` accepts any size.
      color_tol: per-channel tolerance around each crayon colour (inclusive); hand-drawn or
        re-encoded crayons within +-20 of the protocol colours are read.
      unknown_saturation: a pixel matching no crayon colour whose channel spread (max - min) is
        at least this is "crayon-like, unknown colour" (reported, never used).
      unknown_min_px: unknown-colour blobs smaller than this near the prompt are ignored.
      dot_radii: disk radii tried for the contact dot (protocol: 3).
      min_dot_px: an isolated blue blob with fewer pixels that touches no stroke is a speck
        (ignored and reported), not a dot.
      max_gap_px: a stroke may start this far from the contact (hand-drawn strokes need not
        touch the dot).
      search_radius_px: strokes are looked for within this distance of the contact.
      min_stroke_px: a colour with fewer visible pixels than this counts as missing.
      widths: stroke widths tried (protocol: 5).
      min_inlier_fraction: a stroke whose best straight-stroke fit explains fewer of its visible
        pixels is reported as not one straight stroke and marked invalid.
      soft_px: edge softness of the stroke model (px); see ``_stroke_loss``.
      width_prior: loss per pixel of width away from the protocol's 5 px.
      protocol_order: the crayons were drawn in the protocol's order (blue, red, green,
        yellow), so a stroke cannot contain pixels of a colour drawn before it. Set False for
        images drawn in another order: only background then bounds a stroke.
    """

    image_size: tuple[int, int] | None = (constants.IMAGE_SIZE, constants.IMAGE_SIZE)
    color_tol: int = 24
    unknown_saturation: int = 150
    unknown_min_px: int = 5
    dot_radii: tuple[int, ...] = (2, 3, 4, 5)
    min_dot_px: int = 5
    max_gap_px: float = 10.0
    search_radius_px: float = 60.0
    min_stroke_px: int = 3
    widths: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    min_inlier_fraction: float = 0.7
    soft_px: float = 0.25
    protocol_order: bool = True
    width_prior: float = 1.0


@dataclasses.dataclass(frozen=True)
class StrokeReport:
    """What was read for one stroke colour.

    Attributes:
      found: the stroke is in Prompt.valid.
      n_pixels: visible pixels of its colour attached to the prompt.
      length_px: fitted length from the contact to the stroke end (0 if not found).
      width_px: fitted width.
      angle_deg: direction atan2(drow, dcol) in degrees.
      inlier_fraction: share of its visible pixels inside the fitted stroke.
      reason: why it is missing or invalid ("" when found).
    """

    found: bool
    n_pixels: int
    length_px: float = 0.0
    width_px: float = 0.0
    angle_deg: float = 0.0
    inlier_fraction: float = 0.0
    reason: str = ""


@dataclasses.dataclass(frozen=True)
class ExtractionReport:
    """Diagnostics of one extraction (host-side, not a pytree).

    Attributes:
      level: the prompt level implied by the strokes found ("a"-"d"), or "" if the strokes
        found are not a protocol level (e.g. green without red).
      contact_source: "dot" (disk fit only) or "dot+strokes" (disk pixel refined by strokes).
      dot_pixels: visible blue pixels of the dot (the strokes hide part of it).
      dot_radius: fitted disk radius.
      strokes: StrokeReport per element name ("up", "forward", "move").
      unknown_colors: ``(mean_rgb, n_pixels, (row, col))`` per unknown-colour blob near the
        prompt; never used for the prompt.
      ignored_specks: centres (row, col) of tiny isolated blue specks that were not dots.
      notes: human-readable remarks.
    """

    level: str
    contact_source: str
    dot_pixels: int
    dot_radius: int
    strokes: dict[str, StrokeReport]
    unknown_colors: tuple[tuple[tuple[int, int, int], int, tuple[float, float]], ...]
    ignored_specks: tuple[tuple[float, float], ...]
    notes: tuple[str, ...]


def single_thread_opencv() -> None:
    """Has OpenCV run its calls in the calling thread, for processes that read many prompts.

    Its thread pool costs more than it gains on one 336 x 336 image: a read alone took 16.9
    ms of CPU with the pool and 14.0 without on a 2-core CPU, 44.1 and 19.0 on a 16-core GPU
    host, with the same outputs (``benchmarks/reader_cpu.py``; BENCHMARKS.md "1,020
    trials/s"). A process-wide OpenCV setting, so callers choose it (the eval's reader
    processes and ``crayon-eval`` do); ``extract_prompt`` itself does not.
    """
    cv2.setNumThreads(1)


def warm_kernels() -> None:
    """Compiles this module's numba kernels for the argument types ``extract_prompt`` passes,
    or loads them from numba's on-disk cache (``cache=True``): about 3 s of CPU to compile
    on a 2-core CPU, 0.5 s to load. Call it once before starting processes that read
    prompts, so that they load the kernels instead of each compiling them at its first
    read."""
    classify_pixels(np.full((2, 2, 3), 128, np.uint8))
    z = np.zeros((1, 2))
    _screen(np.zeros((1, 1)), z, z, z, np.ones(1), np.zeros(1), 4.0)


def check_image(rgb, image_size: tuple[int, int] | None = (constants.IMAGE_SIZE,) * 2
                ) -> np.ndarray:
    """Validates an RGB prompt image.

    Args:
      rgb: candidate image (array-like).
      image_size: required (height, width), or None.

    Returns:
      the image as a ``[H, W, 3]`` uint8 numpy array.

    Raises:
      ImageFormatError: naming the problem (dtype, grayscale, alpha channel, size).
    """
    img = np.asarray(rgb)
    if img.dtype != np.uint8:
        raise ImageFormatError(f"expected a uint8 RGB image, got dtype {img.dtype} "
                               "(convert floats in [0, 1] with (x * 255).round().astype(uint8))")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[-1] == 1):
        raise ImageFormatError(f"grayscale image of shape {img.shape}: crayon prompts are read "
                               "by colour, so an [H, W, 3] RGB image is needed")
    if img.ndim != 3:
        raise ImageFormatError(f"expected an [H, W, 3] RGB image, got shape {img.shape}")
    if img.shape[-1] == 4:
        raise ImageFormatError(f"RGBA image of shape {img.shape}: drop the alpha channel "
                               "(img[..., :3]) first")
    if img.shape[-1] != 3:
        raise ImageFormatError(f"expected 3 colour channels, got shape {img.shape}")
    if image_size is not None and tuple(img.shape[:2]) != tuple(image_size):
        raise ImageFormatError(f"wrong image size {img.shape[0]}x{img.shape[1]} (HxW), "
                               f"expected {image_size[0]}x{image_size[1]}")
    i16 = img.astype(np.int16)
    if not np.any(i16[..., 0] != i16[..., 1]) and not np.any(i16[..., 1] != i16[..., 2]):
        raise ImageFormatError("grayscale image stored as RGB (R == G == B everywhere): it "
                               "cannot hold coloured crayons")
    return img


def classify_pixels(rgb: np.ndarray, tol: int = 24, unknown_saturation: int = 150
                    ) -> np.ndarray:
    """Crayon colour class of every pixel.

    Args:
      rgb: ``[H, W, 3]`` uint8.
      tol: per-channel tolerance (inclusive) around each crayon colour.
      unknown_saturation: channel spread from which an unmatched pixel is ``UNKNOWN``.

    Returns:
      ``[H, W]`` int8: index into ``ELEMENTS`` (0 blue, 1 red, 2 green, 3 yellow),
      ``BACKGROUND`` (-1) or ``UNKNOWN`` (4).
    """
    cls = np.empty(rgb.shape[:2], np.int8)
    _classify_kernel(np.ascontiguousarray(rgb, np.uint8), _PALETTE, int(tol),
                     int(unknown_saturation), cls)
    return cls


@numba.njit(cache=True, nogil=True)
def _classify_kernel(rgb, palette, tol, unknown_saturation, out):
    """``classify_pixels`` into ``out [H, W]`` int8: per pixel the Chebyshev-nearest palette
    colour (ties: the first), kept within ``tol``, else ``UNKNOWN`` from a channel spread of
    ``unknown_saturation``, else ``BACKGROUND``.

    A pixel within ``tol`` of a palette colour ``p`` has a channel spread of at least
    ``spread(p) - 2 tol`` (its largest channel is >= max(p) - tol, its smallest <= min(p) +
    tol), so one whose spread is below every such bound and below ``unknown_saturation`` is
    ``BACKGROUND`` without the palette loop (most pixels of a render: the same classes).
    """
    plain = unknown_saturation  # spreads below this are background
    for e in range(palette.shape[0]):
        lo = min(palette[e, 0], palette[e, 1], palette[e, 2])
        plain = min(plain, max(palette[e, 0], palette[e, 1], palette[e, 2]) - lo - 2 * tol)
    for i in range(rgb.shape[0]):
        for j in range(rgb.shape[1]):
            r, g, b = np.int32(rgb[i, j, 0]), np.int32(rgb[i, j, 1]), np.int32(rgb[i, j, 2])
            spread = max(r, g, b) - min(r, g, b)
            if spread < plain:
                out[i, j] = BACKGROUND
                continue
            best, least = 0, 1 << 30
            for e in range(palette.shape[0]):
                d = max(abs(r - palette[e, 0]), abs(g - palette[e, 1]), abs(b - palette[e, 2]))
                if d < least:
                    best, least = e, d
            if least <= tol:
                out[i, j] = best
            elif spread >= unknown_saturation:
                out[i, j] = UNKNOWN
            else:
                out[i, j] = BACKGROUND


# ---------------------------------------------------------------------------------------------
# Contact dot


def _disk_offsets(r: int) -> np.ndarray:
    rr, cc = np.mgrid[-r:r + 1, -r:r + 1]
    keep = rr ** 2 + cc ** 2 <= r * r
    return np.stack([rr[keep], cc[keep]], -1)


def _dot_clusters(cls: np.ndarray, cfg: ExtractConfig):
    """Groups blue pixels into dot candidates; returns (dots, specks) as lists of [n, 2] ints."""
    blue = (cls == 0).astype(np.uint8)
    if not blue.any():
        return [], []
    # Pieces of one dot cut apart by 5-px strokes lie within a 7x7 box: merge across gaps <= 6.
    merged = cv2.dilate(blue, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
    n, lab = cv2.connectedComponents(merged, connectivity=8)
    crayon = ((cls >= 1) & (cls <= 3)).astype(np.uint8)
    near_stroke = cv2.dilate(crayon, np.ones((3, 3), np.uint8)).astype(bool)
    dots, specks = [], []
    for k in range(1, n):
        px = np.argwhere((lab == k) & (blue > 0))
        attached = near_stroke[px[:, 0], px[:, 1]].any()
        (dots if (len(px) >= cfg.min_dot_px or attached) else specks).append(px)
    return dots, specks


def _fit_dot(px: np.ndarray, cls: np.ndarray, cfg: ExtractConfig):
    """Disk centres (integer pixels) and radius consistent with the visible blue pixels.

    A candidate disk must contain every visible blue pixel, and each of its pixels must be blue
    or covered by a later crayon; the cost counts violations of both. Returns all candidates of
    least cost (ties are broken by the strokes) and that radius.
    """
    h, w = cls.shape
    lo, hi = px.min(0), px.max(0)
    covered = cls >= 0  # blue, strokes, unknown colours may lie on the dot; background may not
    best_cost, best = None, []
    for r in cfg.dot_radii:
        off = _disk_offsets(r)
        r_lo, r_hi = min(hi[0] - r, lo[0]), max(lo[0] + r, hi[0])
        c_lo, c_hi = min(hi[1] - r, lo[1]), max(lo[1] + r, hi[1])
        rr, cc = np.mgrid[r_lo:r_hi + 1, c_lo:c_hi + 1]
        cand = np.stack([rr.ravel(), cc.ravel()], -1)
        if len(cand) == 0:
            continue
        disk = cand[:, None, :] + off[None]  # [C, D, 2]
        inside = ((disk >= 0) & (disk < np.array([h, w]))).all(-1)
        dr = np.clip(disk[..., 0], 0, h - 1)
        dc = np.clip(disk[..., 1], 0, w - 1)
        bad_cover = (~covered[dr, dc] | ~inside).sum(-1)
        d2 = ((px[None, :, :] - cand[:, None, :]) ** 2).sum(-1)
        outside_blue = (d2 > r * r).sum(-1)
        cost = bad_cover + outside_blue
        m = cost.min()
        # Ties across radii go to the radius nearest the protocol's (3 px).
        key = (int(m), abs(r - constants.DOT_RADIUS_PX))
        if best_cost is None or key < best_cost:
            best_cost, best = key, [(tuple(c), r) for c in cand[cost == m]]
    return best, best_cost[0]


# ---------------------------------------------------------------------------------------------
# Strokes


def _near(shape: tuple[int, int], contact: np.ndarray, radius: float):
    """Pixels whose centres lie within ``radius`` of ``contact``, and the box around them.

    Returns:
      (``[H, W]`` bool mask, (row slice, col slice) of a box that holds them with a 3-px
      border, the box's distances ``[h, w]`` of pixel centres to the contact).
    """
    lo = np.maximum(np.floor(np.asarray(contact) - radius).astype(int) - 3, 0)
    hi = np.minimum(np.ceil(np.asarray(contact) + radius).astype(int) + 3, shape)
    box = (slice(lo[0], max(hi[0], lo[0])), slice(lo[1], max(hi[1], lo[1])))
    rr, cc = np.mgrid[box]
    dist = np.hypot(rr + 0.5 - contact[0], cc + 0.5 - contact[1])
    mask = np.zeros(shape, bool)
    mask[box] = dist <= radius
    return mask, box, dist


def _select_stroke_pixels(cls: np.ndarray, contact: np.ndarray, cfg: ExtractConfig
                          ) -> dict[int, np.ndarray]:
    """Pixels of each stroke colour that belong to the prompt.

    A connected piece of a colour belongs to the prompt if it comes within ``max_gap_px`` of the
    contact, or touches a piece already accepted (a stroke cut in two by a later stroke), and
    lies within ``search_radius_px``. Pieces are handled in the box around that disk (a blue
    pixel outside it cannot touch them).
    """
    region, box, dist = _near(cls.shape, contact, cfg.search_radius_px)
    pieces = []  # (colour, mask in the box, min distance)
    for k in (1, 2, 3):
        m = ((cls == k) & region).astype(np.uint8)
        n, lab = cv2.connectedComponents(m, connectivity=8)
        lab = lab[box]
        for i in range(1, n):
            pm = lab == i
            pieces.append([k, pm, float(dist[pm].min()), False])
    accepted = (cls[box] == 0).astype(np.uint8)  # the dot itself
    changed = True
    while changed:
        changed = False
        grown = cv2.dilate(accepted, np.ones((3, 3), np.uint8)).astype(bool)
        for p in pieces:
            if p[3]:
                continue
            if p[2] <= cfg.max_gap_px or (grown & p[1]).any():
                p[3] = True
                accepted[p[1]] = 1
                changed = True
    out = {}
    origin = np.array([box[0].start, box[1].start])
    for k in (1, 2, 3):
        masks = [p[1] for p in pieces if p[0] == k and p[3]]
        out[k] = (np.argwhere(np.any(masks, axis=0)) + origin if masks
                  else np.zeros((0, 2), int))
    return out


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))


# A sigmoid argument beyond +-_SATURATE is taken as exactly 1 or 0 by the screen: the value
# it stands for is within exp(-16.5) = 6.8e-8 of that (and for x > 16.6 float32 rounds it to
# 1 anyway), below the 2e-7 of the computed ones.
_SATURATE = 16.5

# _exp_screen's constants (float32): e^x = 2^(n/8) e^r, n = rint(x 8 / ln 2). ln 2 / 8 is split
# into _EXP_STEP_HI (ln 2 to 15 significant bits, float32 0x3f317200, over 8: n * hi is exact
# for |n| < 512) and _EXP_STEP_LO (the rest); _EXP_C2, _EXP_C3: e^r ~ 1 + r + c2 r^2 + c3 r^3,
# the minimax of the relative error on |r| <= 0.043324 (linear programming on 1e5 points),
# rounded to float32; _EXP_EIGHTHS[n + _EXP_N] = 2^(n/8) rounded to float32 (relative error
# <= 2^-24), |n| <= _EXP_N for |x| <= _SATURATE.
_EXP_INV_STEP = np.float32(8.0 / np.log(2.0))
_EXP_STEP_HI = np.float32(0.693145751953125 / 8.0)
_EXP_STEP_LO = np.float32((np.log(2.0) - 0.693145751953125) / 8.0)
_EXP_C2, _EXP_C3 = np.float32(0.5000645), np.float32(0.16666858)
_EXP_N = int(np.ceil(_SATURATE * 8.0 / np.log(2.0)))  # 191
_EXP_EIGHTHS = (2.0 ** (np.arange(-_EXP_N, _EXP_N + 1) / 8.0)).astype(np.float32)  # [383]


@numba.njit(fastmath={"contract"})
def _exp_screen(x):
    """``exp`` of a float32 ``x``, ``|x| <= _SATURATE`` (not checked), in float32 within a
    relative 2.2e-7: ``_sigmoid_screen``'s, a few inlined instructions in place of a call to
    libm's ``expf``.

    ``x = n ln2/8 + r`` (Cody-Waite): ``|x 8/ln2 - n| <= 1/2 + 1.1e-5`` (the rounded product),
    so ``|r| <= a = 0.043324``; ``x - n hi`` is exact (``n hi`` is, and for ``n != 0`` the
    difference is a multiple of 2^-28 below 2^-4), ``- n lo`` errs by ``<= 2^-24 a + 4e-12``.
    Relative errors in units of ``u = 2^-24``: that 0.043, the polynomial's truncation 0.432
    (float64, on 4e6 points of ``|r| <= a``), its Horner steps with every product and sum
    rounded 1.091 (running error bound, its maximum on the same points), the table entry 1
    (plus float64's 2^-52) and the final product 1: 3.57 u = 2.13e-7 < 2.2e-7 (measured on
    every float32 of the range: 1.64e-7). ``contract`` lets LLVM fuse its products and sums
    (FMA: fewer roundings, the same bound); the flag holds for this function's instructions
    only, which is why LLVM inlines it, not numba (``inline="always"`` would compile it with
    its caller's flags). ``_exp_screen(0) == 1`` exactly; the result is > 0.
    """
    n = np.rint(x * _EXP_INV_STEP)
    r = (x - n * _EXP_STEP_HI) - n * _EXP_STEP_LO
    p = np.float32(1.0) + r * (np.float32(1.0) + r * (_EXP_C2 + r * _EXP_C3))
    return p * _EXP_EIGHTHS[int(n) + _EXP_N]


@numba.njit(inline="always")
def _sigmoid_screen(x):
    """``_sigmoid`` of a float64 ``x`` in float32 through ``_exp_screen``, for ``_screen``
    only.

    Error against ``_sigmoid``: rounding ``x`` to float32 moves the value by at most
    ``max |x sigmoid'(x)| 2^-24 = 1.4e-8``, ``_exp_screen`` (relative 2.2e-7, times
    ``max sigmoid (1 - sigmoid) = 1/4``) by 5.5e-8, ``1 + e`` and the division by 6e-8 each;
    beyond ``+-_SATURATE`` (no ``exp``) by 6.8e-8: < 2e-7.
    """
    if x > _SATURATE:
        return np.float32(1.0)
    if not x >= -_SATURATE:  # (a NaN too: _exp_screen's table index needs a number)
        return np.float32(0.0)
    return np.float32(1.0) / (np.float32(1.0) + _exp_screen(np.float32(-x)))


@numba.njit(inline="always")
def _membership_screen(a, ax, start, end, half, k):
    """``_membership`` of one pixel through ``_sigmoid_screen`` (float32 product, 0 as soon as
    a factor is)."""
    m = _sigmoid_screen(k * (half - ax))
    if m == 0.0:
        return m
    m = m * _sigmoid_screen(k * (a - start))
    if m == 0.0:
        return m
    return m * _sigmoid_screen(k * (end - a))


@numba.njit(cache=True, nogil=True, error_model="numpy")  # (no zero-division checks: 1 + e > 0)
def _screen_kernel(cos, sin, d0v, d1v, d0b, d1b, half, k, out):
    """Screened stroke loss (no prior) of every (contact, width, direction), fused: no
    ``[C, W, T, P]`` temporaries.

    Args:
      cos, sin: ``[C, T]`` direction cosines; d0v, d1v: ``[C, V]`` row and column offsets of
        the visible pixels from each contact, d0b, d1b: ``[C, B]`` of the background pixels;
      half: ``[W]`` half widths; k: 1 / edge softness; out: ``[C, W, T]`` float64, written.

    The across-stroke coordinate is ``sin * -d0 + cos * d1`` in ``_stroke_frames``' order of
    operations (the same strips), the along-stroke one ``cos * d0 + sin * d1`` (within ~1e-14
    px of its matrix product); start and end as ``_stroke_loss``; ``1 - m`` in float32, sums
    in float64.
    """
    n_c, n_t = cos.shape
    n_v, n_b = d0v.shape[1], d0b.shape[1]
    av, axv = np.empty(n_v), np.empty(n_v)
    ab, axb = np.empty(n_b), np.empty(n_b)
    widest = half.max()
    for c in range(n_c):
        for t in range(n_t):
            u0, u1 = cos[c, t], sin[c, t]
            for p in range(n_v):
                av[p] = u0 * d0v[c, p] + u1 * d1v[c, p]
                x = u1 * -d0v[c, p]
                axv[p] = abs(x + u0 * d1v[c, p])
            near = 0  # background pixels whose across sigmoid is not 0 at the widest strip
            for p in range(n_b):  # (the others add exactly 0 at every width)
                x = u1 * -d0b[c, p]
                ax = abs(x + u0 * d1b[c, p])
                if k * (widest - ax) >= -_SATURATE:
                    ab[near] = u0 * d0b[c, p] + u1 * d1b[c, p]
                    axb[near] = ax
                    near += 1
            for w in range(half.shape[0]):
                h = half[w]
                hi, lo = -1e9, 1e9
                for p in range(n_v):
                    if axv[p] <= h:
                        hi = max(hi, av[p])
                        lo = min(lo, av[p])
                start = max(lo - 0.5, 0.0)
                end = max(hi + 0.5, start)
                loss = 0.0
                for p in range(n_v):
                    loss += np.float32(1.0) - _membership_screen(av[p], axv[p], start, end, h, k)
                for p in range(near):
                    loss += _membership_screen(ab[p], axb[p], start, end, h, k)
                out[c, w, t] = loss


# Bound on |screened - exact| stroke loss per pixel: the screen's error is at most
# 3 * 2e-7 (the three sigmoids) + 1.8e-7 (float32 products and 1 - m) < 1e-6 a pixel (its
# sums are float64; its along-stroke coordinates differ from the exact ones by ~1e-14 px, its
# across-stroke ones not at all, so it sees the same strips); this allows five times that.
_SCREEN_ERR_PER_PX = 5e-6


def _screen_err(*pixel_sets: np.ndarray) -> float:
    """Bound on |screened - exact| loss of a stroke scored on these pixel sets."""
    return _SCREEN_ERR_PER_PX * (sum(len(px) for px in pixel_sets) + 1)


def _membership(a, ax, start, end, half, k):
    """Soft membership of pixels in flat-ended strokes (see ``_stroke_loss``).

    Args:
      a, ax: ``[..., P]`` along-stroke coordinate and absolute across-stroke coordinate.
      start, end: ``[...]`` stroke start and end along it; half: ``[...]`` half widths
        (each broadcast against ``a[..., 0]``).
      k: edge sharpness (1 / soft px).

    Returns:
      ``[..., P]`` membership in (0, 1).
    """
    return (_sigmoid(k * (half[..., None] - ax)) * _sigmoid(k * (a - start[..., None]))
            * _sigmoid(k * (end[..., None] - a)))


def _offsets(contacts: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column offsets ``[C, P]`` of pixel centres ``pts [P, 2]`` from each of
    ``contacts [C, 2]`` (the frames' inputs in ``_stroke_frames`` and ``_screen_kernel``)."""
    return pts[:, 0] - contacts[:, 0:1], pts[:, 1] - contacts[:, 1:2]


def _stroke_frames(theta: np.ndarray, contacts: np.ndarray, pts: np.ndarray, rows=None):
    """Pixel coordinates in the frames of strokes from each contact.

    Args:
      theta: ``[C, T]`` directions (rad), ``(drow, dcol) = (cos, sin)``.
      contacts: ``[C, 2]`` (row, col).
      pts: ``[P, 2]`` pixel centres.
      rows: ``[R]`` indices of the directions wanted (default all).

    Returns:
      a ``[C, R, P]`` along the stroke, x ``[C, R, P]`` across it (+90 degrees). ``a`` is one
      ``[T, 2] @ [2, P]`` product per contact whatever ``rows``: its last bits depend on the
      product's shape.
    """
    u = np.stack([np.cos(theta), np.sin(theta)], -1)  # [C, T, 2]
    d0, d1 = _offsets(contacts, pts)  # [C, P]
    d = np.stack([d0, d1], -1)  # [C, P, 2]
    a = np.empty(theta.shape + (len(pts),))
    for c in range(len(contacts)):
        np.matmul(u[c], d[c].T, out=a[c])
    if rows is not None:
        a, u = a[:, rows], u[:, rows]
    x = u[..., 1:2] * -d0[:, None]
    x += u[..., 0:1] * d1[:, None]
    return a, x


def _stroke_loss(a_v, x_v, a_b, x_b, half, k):
    """Soft disagreement between straight stroke models and the observed pixels.

    The model is the flat-ended rectangle ``2 half`` wide from the contact along the
    direction, its start and end taken from the visible pixels inside it. A visible pixel
    outside the model costs ``1 - m``, a background pixel inside costs ``m``, where ``m`` is a
    sigmoid membership with edge softness ``1 / k``; pixels of other crayons cost nothing (they
    may hide this stroke or lie under it). The soft edge puts the optimum in the middle of the
    range of directions that explain the pixels equally well.

    Args:
      a_v, x_v: ``[..., V]`` frame coordinates (``_stroke_frames``) of this stroke's visible
        pixels; a_b, x_b: ``[..., B]`` of the background pixels near it.
      half: ``[...]`` half widths (px, broadcast against ``a_v[..., 0]``).
      k: 1 / edge softness (px).

    Returns:
      loss ``[...]`` (float64), end ``[...]`` (contact to end), inliers ``[...]`` (visible
      pixels inside).
    """
    ax_v = np.abs(x_v)
    in_strip = ax_v <= half[..., None]
    big = 1e9
    end = np.where(in_strip, a_v, -big).max(-1) + 0.5
    start = np.maximum(np.where(in_strip, a_v, big).min(-1) - 0.5, 0.0)
    end = np.maximum(end, start)
    loss = (1.0 - _membership(a_v, ax_v, start, end, half, k)).sum(-1, np.float64)
    if a_b.shape[-1]:
        loss = loss + _membership(a_b, np.abs(x_b), start, end, half, k).sum(
            -1, np.float64)
    inl = (in_strip & (a_v >= start[..., None] - 0.5) & (a_v <= end[..., None])).sum(-1)
    return loss, end, inl


def _screen(theta, contacts, vis, bg, half, prior, k):
    """Screened stroke loss (``_screen_kernel``) plus width prior of every (width, direction).

    Args:
      theta: ``[C, T]`` directions; contacts: ``[C, 2]``; vis: ``[V, 2]``; bg: ``[B, 2]``.
      half, prior: ``[W]`` half widths and the loss added to each.
      k: 1 / edge softness.

    Returns:
      ``[C, W, T]`` float64, within ``_SCREEN_ERR_PER_PX * (V + B)`` of the exact loss plus
      prior.
    """
    theta = np.asarray(theta, np.float64)
    score = np.empty((len(theta), len(half), theta.shape[1]))
    _screen_kernel(np.cos(theta), np.sin(theta), *_offsets(contacts, vis),
                   *_offsets(contacts, bg), np.asarray(half, np.float64), float(k), score)
    return score + prior[:, None]


def _screen_pruned(theta, contacts, vis, bg, half, prior, k):
    """``_screen`` where it can matter to ``_screened_argmin``, +inf where it cannot.

    The visible pixels' part of the loss (plus prior) is screened first for every (width,
    direction), at ``V`` pixels instead of ``V + B``; the full screen at each contact's best
    such direction bounds the least screened loss from above. The loss is that part plus the
    background's non-negative part, so an entry whose visible part alone exceeds the bound by
    the screens' errors would be screened more than twice the error above the least: it is
    never a candidate, and only the others get the full screen. For scans of many directions
    of which few fit (the full-circle scan).

    Returns:
      ``[C, W, T]`` as ``_screen``, +inf where pruned.
    """
    e, e_vis = _screen_err(vis, bg), _screen_err(vis)
    part = _screen(theta, contacts, vis, np.zeros((0, 2)), half, prior, k)  # [C, W, T]
    seed_t = part.min(1).argmin(-1)  # [C]
    seed = _screen(theta[np.arange(len(theta)), seed_t][:, None], contacts, vis, bg, half,
                   prior, k)  # [C, W, 1]
    keep = part <= (seed.min((1, 2)) + 3 * e + e_vis)[:, None, None]
    score = np.full(part.shape, np.inf)
    for c in range(len(theta)):
        ts = np.flatnonzero(keep[c].any(0))
        score[c][:, ts] = _screen(theta[c:c + 1, ts], contacts[c:c + 1], vis, bg, half, prior,
                                  k)[0]
    return score


def _screened_argmin(theta, contacts, vis, bg, widths, prior, k, prune=False):
    """Per contact, the (width, direction) of least stroke loss plus width prior, as a loop
    over widths (first least loss wins, then the first width) over ``_stroke_loss`` finds it.

    Every (width, direction) is screened (``_screen``); only those screened within twice the
    screen's error of the least get the exact loss, so the exact winner is among them and wins
    there. The exact losses are computed when a contact's result is asked for.

    Args:
      theta: ``[C, T]`` directions; contacts: ``[C, 2]``; vis: ``[V, 2]``; bg: ``[B, 2]``.
      widths, prior: ``[W]`` stroke widths and the loss added to each.
      k: 1 / edge softness.
      prune: screen through ``_screen_pruned`` (the same candidates, so the same result).

    Returns:
      (least screened loss ``[C]``, its error bound, ``best``, ``where``): ``best(c)`` gives
      contact ``c``'s exact (loss, width index, direction index, end, inliers), ``where(c)``
      its (width index, direction index) only (without exact losses when one candidate is
      left).
    """
    half = np.asarray(widths, np.float64) / 2.0
    err = _screen_err(vis, bg)
    score = (_screen_pruned if prune else _screen)(theta, contacts, vis, bg, half, prior,
                                                   k).reshape(len(theta), -1)
    least = score.min(-1)
    cache = {}

    def candidates(c: int):
        return np.divmod(np.nonzero(score[c] <= least[c] + 2 * err)[0], theta.shape[1])

    def best(c: int):
        if c not in cache:
            wi, ti = candidates(c)
            a_v, x_v = _stroke_frames(theta[c:c + 1], contacts[c:c + 1], vis, ti)
            a_b, x_b = _stroke_frames(theta[c:c + 1], contacts[c:c + 1], bg, ti)
            loss, end, inl = _stroke_loss(a_v[0], x_v[0], a_b[0], x_b[0], half[wi], k)
            loss = loss + prior[wi]
            j = int(np.argmin(loss))  # candidates in (width, direction) order
            cache[c] = (float(loss[j]), int(wi[j]), int(ti[j]), float(end[j]), int(inl[j]))
        return cache[c]

    def where(c: int):
        wi, ti = candidates(c)
        return (int(wi[0]), int(ti[0])) if len(wi) == 1 else best(c)[1:3]

    return least, err, best, where


def _fit_strokes(contacts, vis, bg, cfg: ExtractConfig, theta0=None, span_deg=2.0,
                 step_deg=0.1, widths=None):
    """Best (loss, direction, width, length, inliers) of one stroke through each contact.

    Without ``theta0`` a 1-degree scan of the full circle (protocol width) picks the start;
    then directions within ``span_deg`` of it at ``step_deg`` are tried for each width (a
    width other than the protocol's must explain enough extra pixels to be chosen:
    ``width_prior`` a pixel of width).

    Args:
      contacts: ``[C, 2]``; vis: ``[V, 2]`` visible pixel centres; bg: ``[B, 2]`` background
        pixel centres near the stroke; theta0: ``[C]`` start directions or None.

    Returns:
      (screened least loss ``[C]``, its error bound, ``fit``): ``fit(c)`` gives contact
      ``c``'s fit ``(loss, theta, width, length, inliers)`` (Python numbers, exact).
    """
    k = 1.0 / cfg.soft_px
    widths = cfg.widths if widths is None else widths
    n_c = len(contacts)
    if theta0 is None:
        theta = np.broadcast_to(np.deg2rad(np.arange(0.0, 360.0, 1.0)), (n_c, 360))
        p5 = np.array([float(constants.STROKE_WIDTH_PX)])
        where = _screened_argmin(theta, contacts, vis, bg, p5, np.zeros(1), k, prune=True)[3]
        theta0 = theta[0, [where(c)[1] for c in range(n_c)]]
    span, step = np.deg2rad(span_deg), np.deg2rad(step_deg)
    fine = np.asarray(theta0, np.float64)[:, None] + np.arange(-span, span + step / 2, step)
    prior = np.array([cfg.width_prior * abs(wd - constants.STROKE_WIDTH_PX) for wd in widths])
    least, err, best, _ = _screened_argmin(fine, contacts, vis, bg, widths, prior, k)

    def fit(c: int):
        loss, wi, ti, end, inl = best(c)
        return loss, float(fine[c, ti]), float(widths[wi]), end, inl

    return least, err, fit


def _refine_contact(centres: np.ndarray, strokes: dict, cfg: ExtractConfig):
    """Contact where the fitted strokes agree best, inside one candidate dot pixel.

    Stage 1 scores each candidate pixel centre with freshly fitted strokes; stage 2 searches a
    5x5 sub-pixel grid of the best three pixels (the protocol dot is centred on the pixel that
    contains the contact, so the contact lies in that pixel). Each stage fits every stroke at
    all its contacts at once (``_fit_strokes``); stage 2 compares summed losses on their
    screened values where these decide, and on the exact ones otherwise.

    Args:
      centres: ``[C, 2]`` candidate pixel centres.
      strokes: name -> (visible ``[V, 2]``, background ``[B, 2]``).

    Returns:
      (contact ``[2]``, {name: fit}) with fits as returned by ``_fit_strokes``'s ``fit``.
    """
    def fitted(cs, init=None, span=2.0, step=0.5, widths=None):
        """{name: ``_fit_strokes`` at contacts ``cs [N, 2]``}; ``init`` gives each contact's
        start directions ({name: [N] fits})."""
        return {n: _fit_strokes(cs, v, b, cfg, None if init is None else
                                np.array([f[1] for f in init[n]]), span, step, widths)
                for n, (v, b) in strokes.items()}

    def total(fits, i):  # summed exact loss at contact i
        return sum(f[2](i)[0] for f in fits.values())

    p5 = (constants.STROKE_WIDTH_PX,)
    s1 = fitted(centres, widths=p5)
    tot1 = [total(s1, i) for i in range(len(centres))]
    keep = sorted(range(len(centres)), key=lambda i: tot1[i])[:3]  # stable: first of ties
    sub = (np.arange(5) + 0.5) / 5.0 - 0.5
    grid = np.stack(np.meshgrid(sub, sub, indexing="ij"), -1).reshape(-1, 2)
    cs = np.concatenate([centres[i] + grid for i in keep])  # [3 * 25, 2]
    s2 = fitted(cs, {n: [f[2](i) for i in keep for _ in grid] for n, f in s1.items()},
                span=3.0, step=0.25, widths=p5)
    approx = sum(f[0] for f in s2.values())  # [3 * 25] screened sums
    err = 1.01 * sum(f[1] for f in s2.values())

    def below(j, b):  # exact total[j] < total[b] - 1e-9, screened where that decides
        if approx[j] + err < approx[b] - err - 1e-9:
            return True
        if approx[j] - err > approx[b] + err - 1e-9:
            return False
        return total(s2, j) < total(s2, b) - 1e-9

    best = 0
    for j in range(1, len(cs)):
        if below(j, best):
            best = j
    c = cs[best]
    s3 = fitted(c[None], {n: [f[2](best)] for n, f in s2.items()}, span=1.5, step=0.1)
    return c, {n: f[2](0) for n, f in s3.items()}


def _forbidden_near(cls: np.ndarray, vis: np.ndarray, k: int, protocol_order: bool,
                    margin: int = 6) -> np.ndarray:
    """Pixels near a stroke that it cannot cover: background, and with the protocol's draw
    order (blue, red, green, yellow) also crayons drawn before it (it would hide them)."""
    lo = np.maximum(vis.min(0) - margin, 0)
    hi = np.minimum(vis.max(0) + margin + 1, cls.shape)
    sub = cls[lo[0]:hi[0], lo[1]:hi[1]]
    bad = sub == BACKGROUND
    if protocol_order:
        bad |= (sub >= 0) & (sub < k)
    return np.argwhere(bad) + lo


def _level_of(found: dict[str, bool]) -> str:
    shown = tuple(s for s in constants.STROKES if found[s])
    return next((lv for lv, st in constants.LEVEL_STROKES.items() if st == shown), "")


def extract_prompt(rgb, cfg: ExtractConfig = ExtractConfig()) -> tuple[Prompt, ExtractionReport]:
    """Reads the crayon prompt drawn on an RGB image.

    The blue dot gives the contact pixel (a disk fit that tolerates strokes hiding most of it);
    each of red, green and yellow is fitted as one straight stroke through the contact
    (occlusion-aware: pixels of other crayons may hide it, background may not lie in it), and
    the contact is refined inside the dot pixel to the point the strokes agree on. Strokes that
    are absent, too small or not straight are reported and left invalid, never guessed.

    Args:
      rgb: ``[H, W, 3]`` uint8 image with crayons (levels (a)-(d), machine- or hand-drawn).
      cfg: tolerances.

    Returns:
      (Prompt, ExtractionReport). Prompt leaves (numpy float32, ``valid`` bool):
      ``contact_px [2]`` (continuous (row, col)),
      ``up_px``/``forward_px``/``move_px [2]`` (drow, dcol) offsets from the contact to each
      stroke's end (zero where invalid), ``valid [4]``.

    Raises:
      ImageFormatError: bad dtype, grayscale, alpha channel or wrong size.
      NoDotError: no blue dot.
      MultipleDotsError: more than one blue dot.
    """
    img = check_image(rgb, cfg.image_size)
    cls = classify_pixels(img, cfg.color_tol, cfg.unknown_saturation)
    dots, specks = _dot_clusters(cls, cfg)
    notes = []
    if len(dots) > 1:
        where = ", ".join(f"({p[:, 0].mean():.0f}, {p[:, 1].mean():.0f})" for p in dots)
        raise MultipleDotsError(f"{len(dots)} blue contact dots found at (row, col) {where}; a "
                                "prompt has exactly one")
    names = ("up", "forward", "move")
    if dots:
        px = dots[0]
        cands, dot_cost = _fit_dot(px, cls, cfg)
        if dot_cost > 0:
            notes.append(f"dot is not a clean disk ({dot_cost} pixels disagree with the best "
                         "disk)")
        radius = cands[0][1]
    else:
        px = np.zeros((0, 2), int)
        cands, radius = _hidden_dot_candidates(cls), constants.DOT_RADIUS_PX
    centres = np.unique(np.array([c for c, _ in cands], np.float64).reshape(-1, 2), axis=0) + 0.5
    rough = centres.mean(0) if len(centres) else np.zeros(2)
    pieces = _select_stroke_pixels(cls, rough, cfg) if len(centres) else {
        k: np.zeros((0, 2), int) for k in (1, 2, 3)}
    strokes = {}
    for k, name in zip((1, 2, 3), names, strict=True):
        if len(pieces[k]) >= cfg.min_stroke_px:
            strokes[name] = (pieces[k] + 0.5, _forbidden_near(cls, pieces[k], k,
                                                               cfg.protocol_order) + 0.5)
    if not dots:
        if len(strokes) < 2:
            extra = f" ({len(specks)} tiny blue speck(s) ignored)" if specks else ""
            raise NoDotError(f"no blue contact dot (RGB {constants.COLORS['contact']} "
                             f"+-{cfg.color_tol}) found{extra}, and no two strokes meet "
                             "over a hidden one")
        notes.append("the dot is hidden under the strokes; contact from their common start")
    if strokes:
        contact, fit = _refine_contact(centres, strokes, cfg)
        fits = {n: (strokes[n][0], fit[n]) for n in strokes}
        source = "dot+strokes" if dots else "strokes"
    else:
        contact, fits, source = rough, {}, "dot"
    offsets = {n: np.zeros(2) for n in names}
    reports = {}
    found = {}
    for k, name in zip((1, 2, 3), names, strict=True):
        n_px = len(pieces[k])
        if name not in fits:
            reason = "absent" if n_px == 0 else f"only {n_px} visible pixel(s)"
            reports[name] = StrokeReport(False, n_px, reason=reason)
            found[name] = False
            continue
        vis, (_, th, wd, length, inl) = fits[name]
        frac = inl / max(n_px, 1)
        ok = frac >= cfg.min_inlier_fraction and length > 0.5
        reason = "" if ok else (f"not one straight stroke ({frac:.0%} of its pixels fit)"
                                if frac < cfg.min_inlier_fraction else "zero length")
        reports[name] = StrokeReport(ok, n_px, length, wd, float(np.rad2deg(
            np.arctan2(np.cos(th), np.sin(th)))), frac, reason)
        found[name] = ok
        if ok:
            offsets[name] = length * np.array([np.cos(th), np.sin(th)])
    unknown = _unknown_blobs(img, cls, contact, cfg)
    if unknown:
        notes.append(f"{len(unknown)} blob(s) of an unknown crayon-like colour near the prompt "
                     "were ignored")
    level = _level_of(found)
    if not level:
        notes.append("the strokes found do not form a protocol level (a)-(d)")
    report = ExtractionReport(
        level=level, contact_source=source, dot_pixels=len(px), dot_radius=radius,
        strokes=reports, unknown_colors=tuple(unknown),
        ignored_specks=tuple((float(s[:, 0].mean() + 0.5), float(s[:, 1].mean() + 0.5))
                             for s in specks),
        notes=tuple(notes))
    prompt = Prompt(  # numpy leaves: a host result (no device transfer per image)
        contact_px=np.asarray(contact, np.float32),
        up_px=np.asarray(offsets["up"], np.float32),
        forward_px=np.asarray(offsets["forward"], np.float32),
        move_px=np.asarray(offsets["move"], np.float32),
        valid=np.asarray([True, found["up"], found["forward"], found["move"]]))
    return prompt, report


def _hidden_dot_candidates(cls: np.ndarray):
    """Pixels whose protocol disk lies entirely under crayon strokes (a fully hidden dot)."""
    crayon = ((cls >= 1) & (cls <= 3)).astype(np.uint8)
    r = constants.DOT_RADIUS_PX
    k = np.zeros((2 * r + 1, 2 * r + 1), np.uint8)
    off = _disk_offsets(r) + r
    k[off[:, 0], off[:, 1]] = 1
    inside = cv2.erode(crayon, k, borderValue=0)
    return [(tuple(p), r) for p in np.argwhere(inside > 0)]


def _unknown_blobs(img, cls, contact, cfg: ExtractConfig):
    near, _, _ = _near(cls.shape, contact, cfg.search_radius_px)
    m = ((cls == UNKNOWN) & near).astype(np.uint8)
    n, lab = cv2.connectedComponents(m, connectivity=8)
    out = []
    for i in range(1, n):
        pm = lab == i
        cnt = int(pm.sum())
        if cnt >= cfg.unknown_min_px:
            rgb = tuple(int(v) for v in img[pm].mean(0).round())
            pos = np.argwhere(pm).mean(0) + 0.5
            out.append((rgb, cnt, (float(pos[0]), float(pos[1]))))
    return out
