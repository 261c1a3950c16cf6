"""report.paired_comparison against hand-counted outcomes of two sweeps."""

import numpy as np
import pytest

from crayon_jax.eval import metrics, report


def _rec(group, split, success, px, dirs, policy="vla:x", contact_dz=0.0):
    """A record of ``len(success)`` trials; pred_pose [n, 4, 3] = contact, z, y, M."""
    n = len(success)
    pose = np.zeros((n, 4, 3), np.float32)
    pose[:, 0, 2] = contact_dz
    pose[:, 1:, :] = np.asarray(dirs, np.float32)[:, None, None]
    return dict(policy=policy, level="d", group=group, split=split, n=n, view=np.arange(n),
                success_strict_clear=np.asarray(success), pred_px=np.asarray(px, np.float32),
                pred_pose=pose)


def test_counts_by_hand():
    # group 0 (seen, 4 trials): A = T T F F, B = T F T F -> agree 2, a_only 1, b_only 1;
    # trial 3's direction answers differ (0.0 vs 0.5), trial 1's pixel differs.
    a = [_rec(0, "test_seen", [1, 1, 0, 0], [[1, 1], [2, 2], [3, 3], [4, 4]], [0, 0, 0, 0]),
         _rec(1, "test_unseen", [0, 0], [[5, 5], [6, 6]], [0, 0]),
         _rec(2, "test_seen", [1], [[7, 7]], [0])]            # only A finished group 2
    b = [_rec(0, "test_seen", [1, 0, 1, 0], [[1, 1], [9, 9], [3, 3], [4, 4]], [0, 0, 0, 0.5],
              contact_dz=0.002),
         _rec(1, "test_unseen", [1, 0], [[5, 5], [6, 6]], [0, 0], contact_dz=0.002)]
    rows = {r["split"]: r for r in report.paired_comparison(a, b, "strict_clear")}
    seen, unseen, both = rows["test_seen"], rows["test_unseen"], rows["both"]
    assert (seen["trials"], seen["a_only"], seen["b_only"], seen["agree"]) == (4, 1, 1, 0.5)
    assert seen["same_px"] == 0.75 and seen["same_dirs"] == 0.75
    # differing success at the same answer: trial 2 only (trial 1's pixel differs)
    assert seen["differ_same_answer"] == 1
    assert (unseen["a_only"], unseen["b_only"], unseen["differ_same_answer"]) == (0, 1, 1)
    assert (both["trials"], both["groups"]) == (6, 2)
    assert both["a_rate"] == pytest.approx(2 / 6) and both["b_rate"] == pytest.approx(3 / 6)
    assert both["b_rate"] - both["a_rate"] == pytest.approx(
        (both["b_only"] - both["a_only"]) / both["trials"])
    assert both["pose_diff_p50"] == pytest.approx(0.002) and both["pose_diff_max"] == 0.5
    # 1 against 2 discordant trials: 2 * (C(3,0) + C(3,1)) / 2^3 = 1.0
    assert both["sign_p"] == 1.0 and unseen["sign_p"] == 1.0  # 0 against 1: 2 * 1 / 2 = 1


def test_no_pixel_in_both_sweeps_is_the_same_pixel():
    """A trial neither sweep could read (NaN pixel, e.g. ``unparsed``) has the same answer in
    both; NaN in one sweep only does not."""
    nan = [np.nan, np.nan]
    a = [_rec(0, "test_seen", [0, 0, 1], [nan, nan, [3, 3]], [0, 0, 0])]
    b = [_rec(0, "test_seen", [0, 0, 1], [nan, [2, 2], [3, 3]], [0, 0, 0])]
    both = {r["split"]: r for r in report.paired_comparison(a, b, "strict_clear")}["both"]
    assert both["same_px"] == pytest.approx(2 / 3)


def test_sign_test_by_hand():
    assert metrics.sign_test(0, 5) == pytest.approx(2 / 32)         # 2 * C(5,0) / 2^5
    assert metrics.sign_test(4, 1) == pytest.approx(2 * 6 / 32)     # 2 * (1 + 5) / 2^5
    assert metrics.sign_test(2, 10) == pytest.approx(2 * 79 / 4096)  # 1 + 12 + 66 = 79
    assert metrics.sign_test(3, 3) == 1.0 and metrics.sign_test(0, 0) == 1.0
    # n > 1,023 (2^n is no float): 600 against 500 is uneven beyond chance, 550 / 550 is not
    assert 0 < metrics.sign_test(600, 500) < 0.01 and metrics.sign_test(550, 550) == 1.0


def test_common_groups_and_mismatch():
    a = [_rec(0, "test_seen", [1], [[1, 1]], [0]), _rec(1, "test_seen", [1], [[1, 1]], [0]),
         _rec(0, "test_seen", [0], [[1, 1]], [0], policy="geometric")]
    b = [_rec(0, "test_seen", [1], [[1, 1]], [0]), _rec(1, "test_seen", [0], [[1, 1]], [0]),
         _rec(0, "test_seen", [0], [[1, 1]], [0], policy="geometric")]
    per_row = {r["policy"]: r for r in report.paired_comparison(a, b, "strict_clear")
               if r["split"] == "both"}
    assert per_row["vla:x"]["trials"] == 2 and per_row["vla:x"]["a_only"] == 1
    common = {r["policy"]: r for r in report.paired_comparison(a, b, "strict_clear", common=True)
              if r["split"] == "both"}
    assert common["vla:x"]["trials"] == 1 and common["vla:x"]["a_only"] == 0  # group 1 dropped
    # no group in common for a shared row: that row is left out, not an error
    assert report.paired_comparison(a[:1], [_rec(3, "test_seen", [1], [[1, 1]], [0])],
                                    "strict_clear") == []
    b[0]["view"] = np.array([5])
    with pytest.raises(ValueError, match="group 0"):
        report.paired_comparison(a, b, "strict_clear")
