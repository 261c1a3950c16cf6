"""Templates: hand-worked binning, round trips of every template, errors."""

import numpy as np
import pytest

from crayon_jax.prompts import templates as T


def test_bin_hand_worked():
    v = [1.0, -1.0, 0.5, 0.3, 0.06, 0.013, -0.001, 0.0, 0.999, -0.02]
    assert T.bin_value(v).tolist() == [49, -50, 25, 15, 3, 0, -1, 0, 49, -1]
    np.testing.assert_allclose(T.bin_center([0, -1, 49, -50]), [0.01, -0.01, 0.99, -0.99])
    assert T.bin_centers().shape == (100,)
    with pytest.raises(ValueError, match="non-finite"):
        T.bin_value([np.nan])


def test_bin_round_trip_error_bounded():
    v = np.random.default_rng(0).uniform(-0.999, 0.999, 10_000)
    err = np.abs(T.bin_center(T.bin_value(v)) - v)
    assert err.max() <= 0.01 + 1e-12


@pytest.mark.parametrize("level", T.LEVELS)
@pytest.mark.parametrize("task", ["pull", "push"])
def test_question_uses_exactly_its_numbers(level, task):
    q = T.question_text(level, (12, 300), [-50, 49], [7, -8], [3, 4], task=task)
    assert "(12, 300)" in q and T.TASK_VERBS[task] in q
    assert ("[-50, 49]" in q) == (level in "bcd")
    assert ("[7, -8]" in q) == (level in "cd")
    assert ("[3, 4]" in q) == (level == "d")
    assert ("yellow" in q) == (level == "d")


def test_answer_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        rc = tuple(int(x) for x in rng.integers(0, 336, 2))
        b = rng.integers(-50, 50, (3, 3))
        a = T.parse_answer(T.answer_text(rc, *b))
        assert a.contact_rc == rc
        assert np.array_equal([a.up, a.left, a.move], b)


def test_parse_errors():
    good = T.answer_text((1, 2), [1, 2, 3], [4, 5, 6], [7, 8, 9])
    assert T.parse_answer(good + "  ").contact_rc == (1, 2)
    for bad in (good.replace("[1, 2, 3]", "[1, 2]"), good[:-1] + "!", "",
                good.replace("(1, 2)", "(1, 400)"), good.replace("[4,", "[60,")):
        with pytest.raises(T.AnswerParseError):
            T.parse_answer(bad)
    with pytest.raises(ValueError, match="level"):
        T.question_text("e", (0, 0))
    with pytest.raises(ValueError, match="needs the up"):
        T.question_text("b", (0, 0))
    with pytest.raises(ValueError, match="outside"):
        T.answer_text((0, 336), [0] * 3, [0] * 3, [0] * 3)
