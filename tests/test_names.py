"""The one "did you mean" lookup."""

from crayon_jax.names import did_you_mean


def test_did_you_mean_picks_the_closest_or_nothing():
    assert did_you_mean("oracel", ["random", "oracle", "geometric"]) == "; did you mean 'oracle'?"
    assert did_you_mean("strict_clr", {"strict", "strict_clear"}) == (
        "; did you mean 'strict_clear'?")
    assert did_you_mean("zzz", ["oracle", "random"]) == ""
