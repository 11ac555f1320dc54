"""Samplers behind ask/tell: determinism, the protocol, CEM's weights, the cvxpy program,
and search quality on planted failure regions (no simulator: a synthetic robustness)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo.config import ConfigError
from verification.families import get_family
from verification.samplers import (
    SAMPLERS,
    CEMSampler,
    CvxpySampler,
    Outcome,
    WorstCaseParams,
    WorstCaseProgram,
    make_sampler,
    sampler_class,
)

FAMILY = get_family("brake_check")
BOX_SAMPLERS = ("random", "sobol", "cem", "annealing", "hypothesis")


def planted(centre, radius):
    """Robustness: distance (unit cube) to a ball of failures around ``centre``."""

    def robustness(point):
        u = FAMILY.to_unit(dict(zip(FAMILY.names, point, strict=True)))
        return float(np.linalg.norm(u - np.asarray(centre))) - radius

    return robustness


def drive(name, seed, robustness, budget, batch=4, stop_at_failure=True):
    """Run a sampler against a synthetic robustness; (points asked, first failure or None)."""
    sampler = make_sampler(name, FAMILY, budget, seed)
    points, first = [], None
    try:
        while len(points) < budget:
            proposals = sampler.ask(min(batch, budget - len(points)))
            if not proposals:
                break
            outcomes = []
            for p in proposals:
                points.append(p.point)
                r = robustness(p.point)
                outcomes.append(Outcome(r))
                if r < 0 and first is None:
                    first = len(points)
            if first is not None and stop_at_failure:
                break
            sampler.tell(proposals, outcomes)
    finally:
        sampler.close()
    return points, first


@pytest.mark.parametrize("name", BOX_SAMPLERS)
def test_same_seed_same_proposals_inside_the_box(name):
    f = planted([0.9, 0.8, 0.3], 0.05)
    a, _ = drive(name, 7, f, budget=24, stop_at_failure=False)
    b, _ = drive(name, 7, f, budget=24, stop_at_failure=False)
    c, _ = drive(name, 8, f, budget=24, stop_at_failure=False)
    assert a == b and a != c
    pts = np.asarray(a)
    assert np.all(pts >= FAMILY.low) and np.all(pts <= FAMILY.high)


def test_uniform_samplers_do_not_depend_on_the_batch_size():
    f = planted([0.5, 0.5, 0.5], 0.01)
    for name in ("random", "sobol", "cem"):
        one, _ = drive(name, 3, f, budget=40, batch=1, stop_at_failure=False)
        five, _ = drive(name, 3, f, budget=40, batch=5, stop_at_failure=False)
        assert one == five, name


def test_cem_weights_are_uniform_over_proposal_density():
    from scipy.stats import truncnorm

    sampler = CEMSampler(FAMILY, 40, 0)
    proposals = sampler.ask(20)
    for p in proposals:
        u = FAMILY.to_unit(dict(zip(FAMILY.names, p.point, strict=True)))
        a, b = (0 - sampler.mean) / sampler.std, (1 - sampler.mean) / sampler.std
        log_q = truncnorm.logpdf(u, a, b, loc=sampler.mean, scale=sampler.std).sum()
        assert p.log_weight == pytest.approx(-log_q)
    f = planted([0.9, 0.9, 0.1], 0.2)
    sampler.tell(proposals, [Outcome(f(p.point)) for p in proposals])
    assert sampler.generations == 1
    assert np.all(sampler.std < 0.5)  # refitted to the elite


def test_the_protocol_is_enforced_for_threaded_samplers():
    sampler = make_sampler("annealing", FAMILY, 5, 0)
    (p,) = sampler.ask(3)  # one at a time
    with pytest.raises(RuntimeError, match="before tell"):
        sampler.ask(1)
    sampler.tell([p], [Outcome(1.0)])
    sampler.close()
    assert sampler.ask(1) == []


def test_unknown_sampler_names_the_nearest():
    with pytest.raises(ConfigError, match="did you mean 'sobol'"):
        sampler_class("sobl")
    assert set(SAMPLERS) == {"random", "sobol", "cem", "annealing", "hypothesis", "cvxpy", "bayes"}
    with pytest.raises(ConfigError, match="no longitudinal adversary"):
        CvxpySampler(get_family("cut_in"), 10, 0)


def test_the_worst_case_program_is_dpp_and_feasible():
    params = WorstCaseParams()
    program = WorstCaseProgram(20, 0.5, params)
    assert program.problem.is_dpp()
    weights = np.zeros(20)
    weights[8] = 1.0
    a = program.solve(weights, 1.0, np.zeros(20), 0.25, 22.0, 0.0)
    jerk = params.jerk_max * 0.5
    assert np.all(a >= params.accel_min - 1e-6) and np.all(a <= params.accel_max + 1e-6)
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], a]))) <= jerk + 1e-5)
    assert np.all(22.0 + 0.5 * np.cumsum(a) >= -1e-6)  # never reverses
    assert a[:8].mean() < -1.0  # brakes before the weighted step to shrink its gap
    # re-solving with other parameter values reuses the compiled program
    b = program.solve(weights, -1.0, np.zeros(20), 0.25, 22.0, 0.0)
    assert b[:8].mean() > 0.5  # an adversary behind accelerates instead


@settings(max_examples=15, deadline=None)
@given(st.floats(0.05, 2.0), st.floats(0.0, 35.0), st.integers(0, 19))
def test_the_worst_case_program_respects_its_bounds(w, v0, step):
    params = WorstCaseParams()
    program = WorstCaseProgram(20, 0.5, params)
    weights = np.zeros(20)
    weights[step] = 1.0
    a = program.solve(weights, 1.0, np.zeros(20), w, v0, 0.0)
    speeds = v0 + 0.5 * np.cumsum(a)
    assert np.all(speeds >= -1e-5) and np.all(speeds <= 40.0 + 1e-5)
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], a]))) <= params.jerk_max * 0.5 + 1e-5)


def test_cvxpy_sampler_iterates_against_the_closed_loop_feedback():
    sampler = CvxpySampler(FAMILY, 50, 0)
    (first,) = sampler.ask(1)
    assert first.point == FAMILY.benign
    ego_x = list(np.arange(21) * 11.0)
    feedback = {
        "ego_x": ego_x,
        "hdv_x": [30.0 + 11.0 * k for k in range(21)],
        "hdv_v": [22.0] * 21,
        "hdv_ax": [0.0] * 21,
        "length": [5.0, 5.0],
    }
    sampler.tell([first], [Outcome(5.0, feedback)])
    commands = []
    for _ in range(40):
        proposals = sampler.ask(1)
        if not proposals:
            break
        (p,) = proposals
        commands.append(np.asarray(p.commands))
        sampler.tell([p], [Outcome(5.0, feedback)])
    assert commands and sampler.ask(1) == []  # the rounds end on their own
    assert commands[-1].mean() < commands[0].mean() < 0.0  # less plausible, harsher braking
    assert len(sampler.rounds) >= 3


def mean_first(name, seeds, robustness, budget):
    counts = []
    for seed in seeds:
        _, first = drive(name, seed, robustness, budget)
        counts.append(budget + 1 if first is None else first)
    return float(np.mean(counts)), counts


def test_optimisers_find_a_planted_small_failure_region_faster_than_random():
    """A ball of radius 0.08 (0.2% of the box): random needs about 470 evaluations."""
    f = planted([0.9, 0.8, 0.3], 0.08)
    seeds = range(4)
    random_mean, _ = mean_first("random", seeds, f, 400)
    for name in ("cem", "annealing"):
        mean, counts = mean_first(name, seeds, f, 400)
        assert mean < 0.5 * random_mean, (name, counts, random_mean)
        assert all(c <= 400 for c in counts), (name, counts)


def test_hypothesis_finds_planted_failures_within_its_budget():
    """Hypothesis tries the simplest values (the lower bounds) first, so a failure at that
    corner comes at once; a 1.4% ball inside the box is found within 400 for every seed."""
    corner = planted([0.0, 0.0, 0.0], 0.1)
    ball = planted([0.8, 0.7, 0.3], 0.15)
    for seed in range(4):
        assert drive("hypothesis", seed, corner, 50)[1] <= 5, seed
        first = drive("hypothesis", seed, ball, 400)[1]
        assert first is not None, seed
