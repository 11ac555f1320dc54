"""Confidence intervals every report uses: Student's t for means, Clopper-Pearson for
proportions, a percentile bootstrap for ratios of sums over episodes. One implementation
for `marl_ribppo.ppo.evaluate`, the adversary's and the matrix's reports and the
campaigns' failure rates (`verification.report`)."""

from __future__ import annotations

import math

import numpy as np

BOOTSTRAP_SAMPLES = 2000


UNBOUNDED = (-math.inf, math.inf)
NONNEGATIVE = (0.0, math.inf)
FRACTION = (0.0, 1.0)


def mean_interval(
    values: np.ndarray, level: float = 0.95, bounds: tuple[float, float] = UNBOUNDED
) -> dict[str, float]:
    """Mean with Student's t interval (a point interval for one sample), cut to ``bounds``,
    the values the quantity can take (`NONNEGATIVE` for a spread or a count, `FRACTION`
    for a share of time): with a few episodes far from the rest the t interval of a
    variance would otherwise reach below 0."""
    from scipy import stats

    mean = float(values.mean())
    if values.size < 2 or float(values.std()) == 0.0:
        return {"mean": mean, "ci_low": mean, "ci_high": mean}
    half = (
        float(stats.t.ppf(0.5 + level / 2, values.size - 1))
        * float(values.std(ddof=1))
        / math.sqrt(values.size)
    )
    low, high = bounds
    return {"mean": mean, "ci_low": max(mean - half, low), "ci_high": min(mean + half, high)}


def clopper_pearson(successes: int, trials: int, level: float = 0.95) -> dict[str, float]:
    """A proportion with its exact (Clopper-Pearson) interval: the beta quantiles in
    closed form (``scipy.stats.binomtest(...).proportion_ci(method="exact")`` finds the
    same bounds by root finding, to about 1e-13). No trials: mean nan, interval [0, 1]."""
    from scipy import stats

    if trials < 1:
        return {"mean": math.nan, "ci_low": 0.0, "ci_high": 1.0}
    alpha = 1.0 - level
    low = (
        0.0
        if successes == 0
        else float(stats.beta.ppf(alpha / 2, successes, trials - successes + 1))
    )
    high = (
        1.0
        if successes == trials
        else float(stats.beta.ppf(1 - alpha / 2, successes + 1, trials - successes))
    )
    return {"mean": successes / trials, "ci_low": low, "ci_high": high}


def ratio_interval(
    numerator: np.ndarray, denominator: np.ndarray, scale: float, seed: int, level: float = 0.95
) -> dict[str, float]:
    """scale * sum(num) / sum(den) with a percentile bootstrap interval over episodes."""
    total = float(denominator.sum())
    value = scale * float(numerator.sum()) / total if total > 0 else 0.0
    if numerator.size < 2:
        return {"mean": value, "ci_low": value, "ci_high": value}
    rng = np.random.default_rng(seed)
    idx = rng.integers(numerator.size, size=(BOOTSTRAP_SAMPLES, numerator.size))
    den = denominator[idx].sum(axis=1)
    boot = scale * numerator[idx].sum(axis=1) / np.where(den > 0, den, np.inf)
    low, high = np.quantile(boot, [(1 - level) / 2, 0.5 + level / 2])
    return {"mean": value, "ci_low": float(min(low, value)), "ci_high": float(max(high, value))}


__all__ = [
    "BOOTSTRAP_SAMPLES",
    "FRACTION",
    "NONNEGATIVE",
    "UNBOUNDED",
    "clopper_pearson",
    "mean_interval",
    "ratio_interval",
]
