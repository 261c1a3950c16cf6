"""Task tokenizer: template words and punctuation plus one token per answer integer.

Scheme (one shared integer range): every integer from ``-50`` to ``335`` is ONE token, whatever
its role. Pixel rows/cols use ``0..335`` and direction bins ``-50..49``; the overlap ``0..49``
shares tokens, and the answer grammar (``AnswerGrammar``), not the vocabulary, decides which
subset a slot may take. One range keeps "the number 7" a single embedding the model can copy
from the question (a bin) to the answer (a bin) or read as a pixel, and makes decoding a masked
argmax over a contiguous id range.

Text is pre-split losslessly by one regex into: integers (``-?\\d+``), words with an optional
leading space (`` ?[A-Za-z]+``), a punctuation mark with an optional trailing space, and single
whitespace characters. The word/punctuation vocabulary is every piece of
``templates.template_texts()`` (plus ``templates.MASK``, one token after the integers), so all
template texts and masked answers encode; anything else raises
``TokenizeError`` (no silent ``<unk>``), and ``decode(encode(s)) == s`` exactly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from crayon_jax.prompts import templates

PAD, BOS, EOS = 0, 1, 2
SPECIALS = ("<pad>", "<bos>", "<eos>")
NUM_MIN = templates.BIN_MIN  # -50
NUM_MAX = templates.PIXEL_MAX  # 335
N_NUMBERS = NUM_MAX - NUM_MIN + 1  # 386

_PIECE_RE = re.compile(re.escape(templates.MASK) + r"|-?\d+| ?[A-Za-z]+|[^\sA-Za-z0-9] ?|\s")
_INT_RE = re.compile(r"-?\d+")

# Slot kinds of the answer grammar.
SLOT_PIXEL = 1
SLOT_BIN = 2


class TokenizeError(ValueError):
    """Raised when a text contains a piece or an integer outside the vocabulary."""


def split_pieces(text: str) -> list[str]:
    """Lossless pre-tokenisation: ``"".join(split_pieces(s)) == s`` for every string."""
    return _PIECE_RE.findall(text)


@dataclass(frozen=True)
class AnswerGrammar:
    """The answer as a fixed token template with 11 number slots (plus EOS).

    Attributes:
      forced: ``[N]`` int32 token id at each answer position (``-1`` at number slots).
      slot_kind: ``[N]`` int32, 0 for forced positions, ``SLOT_PIXEL`` or ``SLOT_BIN``.
      slot_pos: ``[11]`` int32 answer positions of the slots in order (row, col, z xyz, y xyz,
        moving xyz).
    """

    forced: np.ndarray
    slot_kind: np.ndarray
    slot_pos: np.ndarray

    @property
    def length(self) -> int:
        """Number of answer tokens, EOS included."""
        return int(self.forced.shape[0])


class Tokenizer:
    """Encodes/decodes the project's question and answer texts (see module docstring).

    Ids: ``0..2`` specials, then word/punctuation pieces (sorted), then the integers
    ``NUM_MIN..NUM_MAX`` in order, then ``templates.MASK`` (``mask_id``, masked-answer
    questions only). ``vocab_size`` is rounded up to a multiple of 64 (unused
    ids never appear in encodings).
    """

    def __init__(self):
        words = set()
        for text in templates.template_texts():
            words.update(p for p in split_pieces(text) if not _INT_RE.fullmatch(p))
        self.words = tuple(sorted(words))
        self.num_offset = len(SPECIALS) + len(self.words)
        self.num_end = self.num_offset + N_NUMBERS  # one past the last number id
        # The mask token comes after the numbers, so adding it moved no earlier id (models
        # trained before it exist) and kept vocab_size (451 -> 452 used of 512).
        self.mask_id = self.num_end
        self.n_used = self.num_end + 1
        self.vocab_size = -(-self.n_used // 64) * 64
        self._word_id = {w: len(SPECIALS) + i for i, w in enumerate(self.words)}
        self._id_piece = list(SPECIALS) + list(self.words) + [
            str(n) for n in range(NUM_MIN, NUM_MAX + 1)] + [templates.MASK]
        self.grammar = self._build_grammar()

    # -- numbers -------------------------------------------------------------------------------
    def number_id(self, n: int) -> int:
        """Token id of integer ``n`` in ``[NUM_MIN, NUM_MAX]``."""
        if not NUM_MIN <= n <= NUM_MAX:
            raise TokenizeError(f"integer {n} outside the number tokens [{NUM_MIN}, {NUM_MAX}]")
        return self.num_offset + n - NUM_MIN

    def number_value(self, ids):
        """Integer value of number token ids (array-like, any shape; numpy or jnp)."""
        return ids - self.num_offset + NUM_MIN

    def number_range(self, kind: int) -> tuple[int, int]:
        """Inclusive token-id range ``(lo, hi)`` allowed for a slot kind."""
        lo, hi = (0, NUM_MAX) if kind == SLOT_PIXEL else (templates.BIN_MIN, templates.BIN_MAX)
        return self.number_id(lo), self.number_id(hi)

    # -- text ----------------------------------------------------------------------------------
    def encode(self, text: str) -> list[int]:
        """Token ids of ``text`` (no BOS/EOS). Raises ``TokenizeError`` on unknown pieces."""
        pieces = split_pieces(text)
        if "".join(pieces) != text:  # cannot happen with this regex; kept as a guard
            raise TokenizeError(f"pre-tokenisation is not lossless for {text[:80]!r}")
        out = []
        for p in pieces:
            if p == templates.MASK:
                out.append(self.mask_id)
            elif _INT_RE.fullmatch(p):
                out.append(self.number_id(int(p)))
            elif p in self._word_id:
                out.append(self._word_id[p])
            else:
                raise TokenizeError(f"piece {p!r} is not in the template vocabulary")
        return out

    def decode(self, ids, strip_special: bool = True) -> str:
        """Text of token ids; specials are dropped (``strip_special``) or written as names."""
        out = []
        for i in np.asarray(ids).reshape(-1).tolist():
            if not 0 <= i < self.n_used:
                raise TokenizeError(f"token id {i} outside the vocabulary")
            if i < len(SPECIALS) and strip_special:
                continue
            out.append(self._id_piece[i])
        return "".join(out)

    def prompt_ids(self, question: str) -> list[int]:
        """BOS + the wrapped (Alpaca) question: what the model reads before answering."""
        return [BOS] + self.encode(templates.wrap(question))

    def answer_ids(self, answer: str) -> list[int]:
        """Answer tokens + EOS; always ``grammar.length`` long for a well-formed answer."""
        ids = self.encode(answer) + [EOS]
        if len(ids) != self.grammar.length or not self.matches_grammar(ids):
            raise TokenizeError(f"answer does not follow the answer grammar: {answer[:120]!r}")
        return ids

    def matches_grammar(self, ids) -> bool:
        """True if answer ids fit the grammar (forced tokens and in-range slot numbers)."""
        ids = np.asarray(ids)
        g = self.grammar
        if ids.shape != g.forced.shape:
            return False
        forced_ok = np.all((g.slot_kind != 0) | (ids == g.forced))
        ok = bool(forced_ok)
        for kind in (SLOT_PIXEL, SLOT_BIN):
            lo, hi = self.number_range(kind)
            sel = g.slot_kind == kind
            ok &= bool(np.all((ids[sel] >= lo) & (ids[sel] <= hi)))
        return ok

    def _build_grammar(self) -> AnswerGrammar:
        # Two answers with different numbers must give the same template tokens; the slots are
        # where they differ (numbers are always single pieces, so positions line up).
        a = self.encode(templates.answer_text((1, 2), [3, 4, 5], [6, 7, 8], [9, 10, 11]))
        b = self.encode(templates.answer_text((300, 40), [-50, 49, -1], [0, 12, -13],
                                              [-20, 21, 33]))
        if len(a) != len(b):
            raise AssertionError("answer token count depends on the numbers")
        a, b = np.array(a + [EOS]), np.array(b + [EOS])
        is_num = a != b  # the "3" of "3D" is a number token too, but a forced one
        slot_pos = np.flatnonzero(is_num).astype(np.int32)
        if len(slot_pos) != 11 or np.any(a[is_num] < self.num_offset):
            raise AssertionError("answer template does not have 11 aligned number slots")
        kind = np.zeros(len(a), np.int32)
        kind[slot_pos[:2]] = SLOT_PIXEL
        kind[slot_pos[2:]] = SLOT_BIN
        forced = np.where(is_num, -1, a).astype(np.int32)
        return AnswerGrammar(forced=forced, slot_kind=kind, slot_pos=slot_pos)

    # -- batches -------------------------------------------------------------------------------
    def encode_prompts(self, questions, max_len: int) -> tuple[np.ndarray, np.ndarray]:
        """Left-padded prompt batch (all prompts end at column ``max_len - 1``).

        Args:
          questions: sequence of B question strings (unwrapped).
          max_len: L, fixed prompt length.

        Returns:
          tokens ``[B, L]`` int32 (PAD on the left) and token_mask ``[B, L]`` bool.
        """
        toks = np.full((len(questions), max_len), PAD, np.int32)
        mask = np.zeros((len(questions), max_len), bool)
        for i, q in enumerate(questions):
            ids = self.prompt_ids(q)
            if len(ids) > max_len:
                raise TokenizeError(f"prompt of {len(ids)} tokens exceeds max_len {max_len}")
            toks[i, max_len - len(ids):] = ids
            mask[i, max_len - len(ids):] = True
        return toks, mask

    def encode_answers(self, answers) -> np.ndarray:
        """Answer batch ``[B, N]`` int32 (N = ``grammar.length``, EOS last)."""
        return np.array([self.answer_ids(a) for a in answers], np.int32).reshape(
            len(answers), self.grammar.length)

    def max_prompt_len(self) -> int:
        """Longest prompt (BOS + wrapped question) over all templates, in tokens."""
        return max(len(self.prompt_ids(q)) for q in templates.template_texts()[:-2])


@lru_cache(maxsize=1)
def get_tokenizer() -> Tokenizer:
    """The (deterministic) project tokenizer, built once."""
    return Tokenizer()
