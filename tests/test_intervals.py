"""The one implementation of the reports' intervals (marl_ribppo.intervals)."""

import math

import pytest
from scipy import stats

from marl_ribppo import intervals
from marl_ribppo.ppo import evaluate
from verification import report


def test_clopper_pearson_by_hand_and_against_scipys_exact_interval():
    # 0 of 10: the upper bound solves (1 - p)^10 = 0.025
    none = intervals.clopper_pearson(0, 10)
    assert none["mean"] == 0.0 and none["ci_low"] == 0.0
    assert none["ci_high"] == pytest.approx(1.0 - 0.025 ** (1 / 10), abs=1e-12)
    for k, n in [(1, 7), (17, 200), (574, 10_000), (9, 9)]:
        ours = intervals.clopper_pearson(k, n)
        ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        assert ours["ci_low"] == pytest.approx(ref.low, abs=1e-9)
        assert ours["ci_high"] == pytest.approx(ref.high, abs=1e-9)
    empty = intervals.clopper_pearson(0, 0)
    assert math.isnan(empty["mean"]) and (empty["ci_low"], empty["ci_high"]) == (0.0, 1.0)


def test_the_reports_share_it():
    assert evaluate.clopper_pearson is report.clopper_pearson is intervals.clopper_pearson
    assert evaluate.mean_interval is intervals.mean_interval
