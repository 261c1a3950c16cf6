"""The one "did you mean" lookup."""

from crayon_jax.names import did_you_mean


def test_did_you_mean_picks_the_closest_or_nothing():
    assert did_you_mean("oracel", ["random", "oracle", "geometric"]) == "; did you mean 'oracle'?"
    assert did_you_mean("strict_clr", {"strict", "strict_clear"}) == (
        "; did you mean 'strict_clear'?")
    assert did_you_mean("zzz", ["oracle", "random"]) == ""


def test_pick_returns_the_entry_replaces_fields_and_names_a_typo():
    import dataclasses

    import pytest

    from crayon_jax.names import pick

    @dataclasses.dataclass(frozen=True)
    class Cfg:
        name: str
        steps: int = 10

    table = {"small": Cfg("small"), "large": Cfg("large", 99)}
    assert pick(table, "large", "thing") is table["large"]
    assert pick(table, "small", "thing", steps=3) == Cfg("small", 3)
    with pytest.raises(KeyError, match=r"unknown thing 'smal'; did you mean 'small'\? known: "
                                       r"\['large', 'small'\]"):
        pick(table, "smal", "thing")
