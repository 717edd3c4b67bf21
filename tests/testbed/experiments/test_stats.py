"""Intervals and verdicts: the numbers every report's "met" rests on."""

import math

import numpy as np
import pytest

from testbed.experiments.stats import (
    Goal,
    Interval,
    Samples,
    check,
    combine,
    mean_std,
    sample_std,
    t_interval,
    verdict,
)


def test_sample_std_is_ddof_1():
    assert sample_std([1.0, 3.0]) == pytest.approx(math.sqrt(2.0))
    assert mean_std([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx((3.0, math.sqrt(2.5)))
    assert math.isnan(sample_std([4.0])) and math.isnan(mean_std([])[0])
    assert mean_std([1.0, float("nan"), 3.0]) == pytest.approx((2.0, math.sqrt(2.0)))  # NaN: undefined on a unit


def test_t_interval_by_hand():
    # 1..5: mean 3, s = sqrt(2.5), t(0.975, 4) = 2.776445 -> half-width 1.963243
    iv = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    assert (iv.mean, iv.n) == (3.0, 5)
    assert iv.lo == pytest.approx(3.0 - 1.963243, abs=1e-6) and iv.hi == pytest.approx(3.0 + 1.963243, abs=1e-6)
    assert iv.fmt() == "3.00 [1.04, 4.96]" and iv.fmt_std() == "3.00 ± 1.58"
    one = t_interval([2.5])
    assert one.n == 1 and one.lo == -math.inf and one.fmt() == "2.50 [n = 1]"
    assert t_interval([]).fmt() == "—"


@pytest.mark.parametrize(
    ("op", "bound", "interval", "expected"),
    [
        ("<=", 3.0, (2.0, 2.9), "met"),
        ("<=", 3.0, (2.9, 3.1), "undecided"),
        ("<=", 3.0, (3.1, 3.5), "missed"),
        (">=", 0.95, (0.951, 0.99), "met"),
        (">=", 0.95, (0.82, 0.99), "undecided"),  # the mean may be above 0.95; the interval is not
        (">=", 0.95, (0.80, 0.94), "missed"),
        ("within", (-1.0, 1.0), (-0.5, 0.4), "met"),
        ("within", (-1.0, 1.0), (-1.3, -0.2), "undecided"),
        ("within", (-1.0, 1.0), (-1.8, -1.1), "missed"),
    ],
)
def test_verdict_reads_the_whole_interval(op, bound, interval, expected):
    lo, hi = interval
    assert verdict(Interval((lo + hi) / 2, lo, hi, 0.1, 20), op, bound) == expected


def test_no_interval_is_never_met():
    assert verdict(t_interval([0.1]), "<=", 3.0) == "undecided"
    assert verdict(t_interval([]), "<=", 3.0) == "not measured"
    with pytest.raises(ValueError, match="unknown goal operator"):
        verdict(t_interval([1.0, 2.0]), "<", 3.0)


def test_paired_difference_removes_the_shared_spread():
    rng = np.random.default_rng(0)
    trial = rng.normal(0, 2.0, 20)  # trials differ a lot from each other
    a = Samples(dict(enumerate(3.0 + trial + rng.normal(0, 0.05, 20))), "a")
    b = Samples(dict(enumerate(2.7 + trial + rng.normal(0, 0.05, 20))), "b")
    paired = (a - b).interval()
    assert 0.2 < paired.lo and paired.hi < 0.4  # a is worse than b by 0.3, and the pairing shows it
    assert a.interval().lo < b.interval().hi  # unpaired, the two rows' intervals overlap
    with pytest.raises(ValueError, match="same units"):
        _ = a - Samples({0: 1.0, 1: 2.0})
    assert (2.0 * a - a).interval().mean == pytest.approx(a.interval().mean)


def test_goals_check_parts_and_missing_rows():
    rows = {"x": Samples({0: 1.0, 1: 1.1, 2: 0.9}), "y": Samples({0: 5.0, 1: 5.2, 2: 4.8})}

    def lookup(name):
        return rows[name]

    goals = [
        Goal("x alone", lambda c: c("x"), "<=", 2.0),
        Goal("each", lambda c: {"x": c("x"), "y": c("y")}, "<=", 2.0, issue=15),
        Goal("a row we do not have", lambda c: c("z") - c("x"), ">=", 1.0, issue=11),
    ]
    met, each, missing = check(goals, lookup)
    assert met.verdict == "met" and "x alone (at most 2 deg): 1.00 [" in met.line() and met.line().endswith(": met.")
    assert each.verdict == "missed" and "x 1.00" in each.line() and "**missed**" in each.line()
    assert missing.verdict == "not measured" and "not measured (no z in this run)" in missing.line()
    assert combine(["met", "undecided", "met"]) == "undecided" and combine(["met", "missed"]) == "missed"
    assert combine(["not measured"]) == "not measured" and combine(["met", "not measured"]) == "met"
