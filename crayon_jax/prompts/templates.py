"""Question/answer text templates and direction binning: the one source of truth for texts.

Wording follows the paper's appendix (Input (a)-(d) and Ground truth,
``reference/crayonrobo_paper.tex``); numbers follow PROTOCOL.md §6:

- the contact point is written as integer pixel ``(row, col)``;
- 2D directions are unit ``(dcol, drow)`` vectors of the drawn strokes (from the contact pixel
  toward the stroke end), each component binned;
- 3D directions are unit vectors in the camera frame (OpenCV axes), each component binned;
- a bin is ``floor(v / 0.02)`` clipped to ``[-50, 49]`` (100 bins); its value is the bin centre
  ``(b + 0.5) * 0.02``.

Deviations from the released code (``reference/released_code.md`` §2, bug 6-7), chosen so that
training and test texts are identical: one punctuation everywhere, binning of full floats (no
string slicing), and every 2D vector is the direction of its drawn stroke (the released code
negates the moving direction's text relative to its yellow line).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from crayon_jax import constants

BIN_WIDTH = 0.02
BIN_MIN = -50
BIN_MAX = 49
N_BINS = BIN_MAX - BIN_MIN + 1  # 100
PIXEL_MAX = 335  # largest row/col index at 336 x 336

LEVELS = constants.LEVELS  # paper's Input (a)-(d): contact, +z, +y, +moving direction
TASK_VERBS = {"pull": "pulling", "push": "pushing"}

_PREFIX = "Predict the contact point and orientation for {verb} the object."
_HINTS = {
    "a": " The hints in the image include the contact point with a blue dot.",
    "b": " The hints in the image include a blue dot for the contact point and a red line for the"
         " gripper z-axis 2D direction.",
    "c": " The hints in the image include a blue dot for the contact point, a red line for the"
         " gripper z-axis 2D direction, and a green line for the gripper y-axis 2D direction.",
    "d": " The hints in the image include a blue dot for the contact point, a red line for the"
         " gripper z-axis 2D direction, a green line for the gripper y-axis 2D direction, and a"
         " yellow line for the moving 2D direction.",
}
_SPEC = {
    "a": " Specifically, the contact point is at {contact}.",
    "b": " Specifically, the contact point is at {contact}, and the gripper z-axis 2D direction"
         " is {up}.",
    "c": " Specifically, the contact point is at {contact}, the gripper z-axis 2D direction is"
         " {up}, and the gripper y-axis 2D direction is {left}.",
    "d": " Specifically, the contact point is at {contact}, the gripper z-axis 2D direction is"
         " {up}, the gripper y-axis 2D direction is {left}, and the gripper moving 2D direction"
         " is {move}.",
}
ANSWER_TEMPLATE = ("The contact point is at {contact}, the gripper z-axis 3D direction is {up}, "
                   "the gripper y-axis 3D direction is {left}, and the moving 3D direction is "
                   "{move}.")
MASK = "<mask>"  # a masked answer number (``masked_answer``): one token of its own
WRAPPER = ("Below is an instruction that describes a task. Write a response that appropriately "
           "completes the request.\n\n### Instruction:\n{q}\n\n### Response:")

_INT = r"(-?\d+)"
_ANSWER_RE = re.compile(
    re.escape(ANSWER_TEMPLATE)
    .replace(r"\{contact\}", rf"\({_INT}, {_INT}\)")
    .replace(r"\{up\}", rf"\[{_INT}, {_INT}, {_INT}\]")
    .replace(r"\{left\}", rf"\[{_INT}, {_INT}, {_INT}\]")
    .replace(r"\{move\}", rf"\[{_INT}, {_INT}, {_INT}\]")
)


class AnswerParseError(ValueError):
    """Raised when a text is not a well-formed answer."""


def bin_value(v) -> np.ndarray:
    """Bins direction components: ``floor(v / 0.02)`` clipped to ``[-50, 49]``.

    Args:
      v: array-like of floats (any shape), nominally in [-1, 1].

    Returns:
      int64 array of the same shape. Hand-worked: 1.0 -> 49 (clipped), -1.0 -> -50, 0.5 -> 25,
      0.013 -> 0, -0.001 -> -1.
    """
    v = np.asarray(v, np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"bin_value: non-finite direction component in {v}")
    # A tiny relative nudge keeps exact multiples of 0.02 (0.5, 0.3) in their own bin despite
    # binary rounding (0.5 / 0.02 = 24.999999999999996 in floats).
    return np.clip(np.floor(v / BIN_WIDTH + 1e-9), BIN_MIN, BIN_MAX).astype(np.int64)


def bin_center(b) -> np.ndarray:
    """Value of bin(s) ``b``: ``(b + 0.5) * 0.02`` (float64, same shape)."""
    return (np.asarray(b, np.float64) + 0.5) * BIN_WIDTH


def bin_centers() -> np.ndarray:
    """All bin centres ``[100]`` from bin -50 to 49 (for expectations under bin distributions)."""
    return bin_center(np.arange(BIN_MIN, BIN_MAX + 1))


def _fmt_contact(rc) -> str:
    r, c = (int(x) for x in rc)
    if not (0 <= r <= PIXEL_MAX and 0 <= c <= PIXEL_MAX):
        raise ValueError(f"contact pixel {(r, c)} outside [0, {PIXEL_MAX}]")
    return f"({r}, {c})"


def _fmt_bins(b, n: int) -> str:
    b = [int(x) for x in np.asarray(b).reshape(-1)]
    if len(b) != n:
        raise ValueError(f"expected {n} bins, got {len(b)}: {b}")
    if any(x < BIN_MIN or x > BIN_MAX for x in b):
        raise ValueError(f"bins {b} outside [{BIN_MIN}, {BIN_MAX}]")
    return "[" + ", ".join(str(x) for x in b) + "]"


def question_text(level: str, contact_rc, up2=None, left2=None, move2=None,
                  task: str = "pull") -> str:
    """The question for prompt level (a)-(d) (without the instruction wrapper).

    Args:
      level: one of ``LEVELS``.
      contact_rc: integer contact pixel (row, col).
      up2, left2, move2: binned 2D directions ``[2]`` (dcol, drow) of the red, green and yellow
        strokes; only those the level uses are read.
      task: "pull" or "push".

    Returns:
      the question string.
    """
    if level not in LEVELS:
        raise ValueError(f"unknown prompt level {level!r}; expected one of {LEVELS}")
    if task not in TASK_VERBS:
        raise ValueError(f"unknown task {task!r}; expected one of {tuple(TASK_VERBS)}")
    fields = dict(contact=_fmt_contact(contact_rc))
    for name, val, used in (("up", up2, "bcd"), ("left", left2, "cd"), ("move", move2, "d")):
        if level in used:
            if val is None:
                raise ValueError(f"level {level!r} needs the {name} 2D direction")
            fields[name] = _fmt_bins(val, 2)
    return (_PREFIX.format(verb=TASK_VERBS[task]) + _HINTS[level]
            + _SPEC[level].format(**fields))


def answer_text(contact_rc, up3, left3, move3) -> str:
    """The ground-truth answer: contact pixel and binned camera-frame 3D directions ``[3]``."""
    return ANSWER_TEMPLATE.format(contact=_fmt_contact(contact_rc), up=_fmt_bins(up3, 3),
                                  left=_fmt_bins(left3, 3), move=_fmt_bins(move3, 3))


def masked_answer(answer: str, slots) -> str:
    """The answer text with the numbers at ``slots`` replaced by ``MASK``.

    The released code's masked-answer question (``reference/released_code.md`` §2, ``--mlm``):
    the binned ground-truth answer, some of its numbers masked, asked in place of the hint
    question; the target stays the full answer.

    Args:
      answer: an ``answer_text`` string.
      slots: indices into its 11 numbers (0, 1 contact row/col; 2-4 z, 5-7 y, 8-10 moving
        direction); repeats allowed.

    Returns:
      the text, e.g. slots (1, 4): "The contact point is at (12, <mask>), the gripper z-axis 3D
      direction is [3, -4, <mask>], ...".

    Raises:
      AnswerParseError: ``answer`` is not an answer text; IndexError: a slot outside 0..10.
    """
    m = _ANSWER_RE.fullmatch(answer)
    if m is None:
        raise AnswerParseError(f"answer does not match the template: {answer[:120]!r}")
    slots = sorted({int(s) for s in slots})
    if slots and not 0 <= slots[0] <= slots[-1] < 11:
        raise IndexError(f"answer number slots {slots} outside 0..10")
    out, end = [], 0
    for s in slots:
        a, b = m.span(s + 1)
        out += [answer[end:a], MASK]
        end = b
    return "".join(out) + answer[end:]


def wrap(question: str) -> str:
    """The no-input Alpaca instruction wrapper used by the released code."""
    return WRAPPER.format(q=question)


@dataclass(frozen=True)
class Answer:
    """A parsed answer: contact ``(row, col)`` and integer bins ``[3]`` per direction."""

    contact_rc: tuple[int, int]
    up: tuple[int, int, int]
    left: tuple[int, int, int]
    move: tuple[int, int, int]

    def directions(self) -> np.ndarray:
        """Bin-centre values ``[3, 3]`` (rows: up, left, move; camera frame, not normalised)."""
        return bin_center(np.array([self.up, self.left, self.move]))


def parse_answer(text: str) -> Answer:
    """Parses an answer written by ``answer_text``.

    Raises:
      AnswerParseError: naming what is wrong, if the text does not match the template or a
        number is out of range.
    """
    m = _ANSWER_RE.fullmatch(text.strip())
    if m is None:
        raise AnswerParseError(f"answer does not match the template: {text[:120]!r}")
    v = [int(x) for x in m.groups()]
    if not all(0 <= x <= PIXEL_MAX for x in v[:2]):
        raise AnswerParseError(f"contact pixel {tuple(v[:2])} outside [0, {PIXEL_MAX}]")
    if not all(BIN_MIN <= x <= BIN_MAX for x in v[2:]):
        raise AnswerParseError(f"direction bin outside [{BIN_MIN}, {BIN_MAX}] in {text[:120]!r}")
    return Answer((v[0], v[1]), tuple(v[2:5]), tuple(v[5:8]), tuple(v[8:11]))


def template_texts() -> list[str]:
    """Every template rendered once with sample numbers (for tokenizers and round-trip tests)."""
    out = [question_text(lv, (0, 335), [-50, 49], [0, -1], [12, -7], task=t)
           for lv in LEVELS for t in TASK_VERBS]
    out.append(answer_text((167, 3), [-50, 0, 49], [1, -1, 2], [33, -20, 0]))
    out.append(wrap(out[-2]))
    return out
