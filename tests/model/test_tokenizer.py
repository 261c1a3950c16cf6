"""Tokenizer: lossless on every template and on random numbers; one token per integer."""

import numpy as np
import pytest

from crayon_jax.model import tokenizer as tk
from crayon_jax.prompts import templates


@pytest.fixture(scope="module")
def tok():
    return tk.get_tokenizer()


def test_round_trip_every_template(tok):
    for s in templates.template_texts():
        ids = tok.encode(s)
        assert tok.decode(ids) == s
        assert all(0 <= i < tok.n_used for i in ids)


def test_round_trip_random_numbers(tok):
    rng = np.random.default_rng(0)
    for i in range(200):
        rc = rng.integers(0, templates.PIXEL_MAX + 1, 2)
        b = rng.integers(templates.BIN_MIN, templates.BIN_MAX + 1, (3, 2))
        d = rng.integers(templates.BIN_MIN, templates.BIN_MAX + 1, 9)
        lv = templates.LEVELS[i % 4]
        q = templates.question_text(lv, rc, b[0], b[1], b[2], task=("pull", "push")[i % 2])
        a = templates.answer_text(rc, d[:3], d[3:6], d[6:])
        for s in (q, templates.wrap(q), a):
            assert tok.decode(tok.encode(s)) == s
        ids = tok.answer_ids(a)
        assert len(ids) == tok.grammar.length and ids[-1] == tk.EOS
        # every answer number is exactly one token, at its grammar slot
        vals = [int(tok.number_value(ids[p])) for p in tok.grammar.slot_pos]
        assert vals == [*rc, *d]


def test_every_integer_is_one_token(tok):
    for n in range(tk.NUM_MIN, tk.NUM_MAX + 1):
        ids = tok.encode(str(n))
        assert len(ids) == 1 and tok.number_value(ids[0]) == n and tok.decode(ids) == str(n)
    # pixel and bin ranges share the overlap 0..49: same token, kind chosen by the grammar
    assert tok.number_range(tk.SLOT_PIXEL) == (tok.number_id(0), tok.number_id(335))
    assert tok.number_range(tk.SLOT_BIN) == (tok.number_id(-50), tok.number_id(49))


def test_grammar_layout(tok):
    g = tok.grammar
    assert len(g.slot_pos) == 11
    assert list(g.slot_kind[g.slot_pos]) == [tk.SLOT_PIXEL] * 2 + [tk.SLOT_BIN] * 9
    assert np.all(g.forced[g.slot_pos] == -1) and np.all(g.forced[g.slot_kind == 0] >= 0)
    assert g.forced[-1] == tk.EOS


def test_unknown_pieces_raise(tok):
    with pytest.raises(tk.TokenizeError):
        tok.encode("The contact point is banana")
    with pytest.raises(tk.TokenizeError):
        tok.encode("(336, 2)")  # outside the integer tokens
    with pytest.raises(tk.TokenizeError):
        tok.answer_ids("The contact point is at (1, 2).")


def test_prompt_batch_left_padded(tok):
    qs = [templates.question_text("a", (1, 2)),
          templates.question_text("d", (3, 4), [1, 2], [3, 4], [5, 6])]
    L = tok.max_prompt_len()
    t, m = tok.encode_prompts(qs, L)
    assert t.shape == m.shape == (2, L) and t.dtype == np.int32
    assert m[:, -1].all() and not m[0, 0] and m[1].all()
    for row, mrow, q in zip(t, m, qs, strict=True):
        assert row[mrow][0] == tk.BOS and tok.decode(row[mrow]) == templates.wrap(q)
    with pytest.raises(tk.TokenizeError):
        tok.encode_prompts(qs, L - 1)
