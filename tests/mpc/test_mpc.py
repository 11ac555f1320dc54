"""Tests of the ego's longitudinal MPC (`marl_ribppo.mpc`).

Every behavioural test runs on both solve paths: the fast path (OSQP called directly on
cvxpy's compiled data) and the reference path (cvxpy on every solve). The agreement of the
two paths is tested in ``test_mpc_fast.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import osqp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo.mpc import FALLBACK_TAU, LongitudinalMPC, MPCParams, MPCResult
from marl_ribppo.mpc import params as mpc_module

P = MPCParams()
TOL = 1e-6


@dataclass
class Trace:
    """Closed-loop record: speeds after each step, applied accelerations, gaps after each step."""

    speeds: list[float] = field(default_factory=list)
    accels: list[float] = field(default_factory=list)
    gaps: list[float] = field(default_factory=list)
    fallbacks: int = 0


def closed_loop(
    mpc: LongitudinalMPC,
    speed: float,
    target: float,
    steps: int,
    gap: float = math.inf,
    front_speed: float = 0.0,
) -> Trace:
    """Apply each first acceleration for one step of the same double integrator.

    The front vehicle (if ``gap`` is finite) drives at constant ``front_speed``.
    """
    dt = mpc.params.dt
    trace = Trace()
    prev = 0.0
    for _ in range(steps):
        result = mpc.solve(speed, prev, target, gap, front_speed)
        trace.fallbacks += result.used_fallback
        a = result.acceleration
        gap += (front_speed - speed) * dt - 0.5 * a * dt * dt
        speed += a * dt
        prev = a
        trace.speeds.append(speed)
        trace.accels.append(a)
        trace.gaps.append(gap)
    return trace


def assert_admissible(accels: list[float], params: MPCParams = P, prev: float = 0.0) -> None:
    a = np.asarray(accels)
    assert np.all(a >= params.a_min - TOL) and np.all(a <= params.a_max + TOL)
    jerks = np.abs(np.diff(np.concatenate([[prev], a])))
    assert np.all(jerks <= params.jerk_max * params.dt + TOL), jerks.max()


def raise_solver_error(*args: object, **kwargs: object) -> None:
    raise cp.error.SolverError("forced by the test")


def break_osqp(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every OSQP solve raise, whichever path calls it (cvxpy or the fast path)."""
    monkeypatch.setattr(osqp.OSQP, "solve", raise_solver_error)


@pytest.fixture(params=[True, False], ids=["fast", "cvxpy"])
def fast(request: pytest.FixtureRequest) -> bool:
    """Which solve path `LongitudinalMPC` uses (its ``fast`` argument)."""
    return bool(request.param)


def test_problem_is_dpp(fast: bool) -> None:
    mpc = LongitudinalMPC(fast=fast)
    assert mpc.fast is fast
    assert mpc.problem.is_dpp()
    short = LongitudinalMPC(MPCParams(horizon=1), fast=fast)
    assert short.fast is fast
    assert short.problem.is_dpp()


@pytest.mark.parametrize(("start", "target"), [(20.0, 25.0), (25.0, 20.0)])
def test_step_response_settles_without_overshoot(start: float, target: float, fast: bool) -> None:
    trace = closed_loop(LongitudinalMPC(fast=fast), start, target, steps=40)
    speeds = np.asarray(trace.speeds)
    assert trace.fallbacks == 0
    assert abs(speeds[-1] - target) < 0.2
    if target > start:
        assert speeds.max() <= target + 0.5
    else:
        assert speeds.min() >= target - 0.5
    assert_admissible(trace.accels)
    assert trace.accels[0] * (target - start) > 1.0  # it does move towards the target at once


def test_zero_acceleration_when_on_target(fast: bool) -> None:
    result = LongitudinalMPC(fast=fast).solve(speed=22.0, prev_acceleration=0.0, target_speed=22.0)
    assert not result.used_fallback
    assert result.status in {cp.OPTIMAL, cp.OPTIMAL_INACCURATE}
    assert abs(result.acceleration) < 1e-4
    assert type(result.acceleration) is float
    assert result.speeds.shape == (P.horizon + 1,)
    np.testing.assert_allclose(result.speeds, 22.0, atol=1e-4)


def test_gap_constraint_keeps_time_headway_in_closed_loop(fast: bool) -> None:
    steps = round(20.0 / P.dt)
    trace = closed_loop(LongitudinalMPC(fast=fast), 25.0, 25.0, steps, gap=30.0, front_speed=15.0)
    gaps = np.asarray(trace.gaps)
    assert trace.fallbacks == 0
    assert gaps.min() >= P.gap_min
    assert abs(gaps[-1] - (P.gap_min + P.time_headway * 15.0)) < 1.5
    assert abs(trace.speeds[-1] - 15.0) < 0.5
    assert_admissible(trace.accels)


def test_switching_the_gap_constraint_off_removes_the_safety_layer(fast: bool) -> None:
    steps = round(20.0 / P.dt)
    mpc = LongitudinalMPC(front_gap_constraint=False, fast=fast)
    trace = closed_loop(mpc, 25.0, 25.0, steps, gap=30.0, front_speed=15.0)
    np.testing.assert_allclose(trace.speeds, 25.0, atol=1e-3)
    assert trace.gaps[-1] < 0.0
    # The attribute can be switched back on at any time.
    mpc.front_gap_constraint = True
    assert mpc.solve(25.0, 0.0, 25.0, 30.0, 15.0).acceleration < -1.0


def test_no_front_vehicle_equals_constraint_off(fast: bool) -> None:
    args = (24.0, 0.5, 27.0)
    free = LongitudinalMPC(fast=fast).solve(*args)
    off = LongitudinalMPC(front_gap_constraint=False, fast=fast).solve(
        *args, front_gap=12.0, front_speed=5.0
    )
    assert free.acceleration == pytest.approx(off.acceleration, abs=1e-9)


@pytest.mark.parametrize("front_gap", [3.0, -2.0])
def test_cut_in_brakes_as_hard_as_the_bounds_allow(front_gap: float, fast: bool) -> None:
    mpc = LongitudinalMPC(fast=fast)
    prev = -1.0
    result = mpc.solve(25.0, prev, 25.0, front_gap=front_gap, front_speed=20.0)
    assert not result.used_fallback
    assert result.acceleration == pytest.approx(max(P.a_min, prev - P.jerk_step), abs=1e-6)
    # ... and keeps braking fully on the next step.
    nxt = mpc.solve(25.0 + result.acceleration * P.dt, result.acceleration, 25.0, 1.0, 20.0)
    assert nxt.acceleration == pytest.approx(P.a_min, abs=1e-6)


def test_planned_speed_stays_nonnegative_near_standstill(fast: bool) -> None:
    result = LongitudinalMPC(fast=fast).solve(speed=2.0, prev_acceleration=-2.0, target_speed=0.0)
    assert not result.used_fallback
    assert result.speeds.min() >= -1e-5
    assert result.acceleration >= -2.0 / P.dt - TOL


def test_solver_error_falls_back_to_speed_tracking(
    monkeypatch: pytest.MonkeyPatch, fast: bool
) -> None:
    mpc = LongitudinalMPC(fast=fast)
    break_osqp(monkeypatch)
    speed, prev, target = 20.0, 1.0, 21.0
    result = mpc.solve(speed, prev, target, front_gap=60.0, front_speed=20.0)
    assert result.used_fallback
    assert result.status.startswith("fallback: solver error")
    expected = (target - speed) / FALLBACK_TAU  # 1.667, inside the accel and jerk bounds
    assert result.acceleration == pytest.approx(expected)
    np.testing.assert_allclose(result.speeds, speed + expected * P.dt * np.arange(P.horizon + 1))

    # Far from the target the rule saturates at a_max and at the jerk bound around prev.
    assert mpc.solve(10.0, 0.0, 30.0).acceleration == pytest.approx(P.a_max)
    assert mpc.solve(30.0, 0.0, 10.0).acceleration == pytest.approx(-P.jerk_step)


def test_solver_error_with_short_gap_falls_back_to_full_braking(
    monkeypatch: pytest.MonkeyPatch, fast: bool
) -> None:
    mpc = LongitudinalMPC(fast=fast)
    break_osqp(monkeypatch)
    speed = 20.0
    short = P.gap_min + P.time_headway * speed - 1.0  # 24 m < 25 m
    result = mpc.solve(speed, 1.0, 25.0, front_gap=short, front_speed=18.0)
    assert result.used_fallback and result.status.startswith("fallback")
    assert result.acceleration == P.a_min  # not jerk-limited (that would stop at 1 - 4 = -3)
    # With the gap constraint off the same gap only gets speed tracking.
    mpc.front_gap_constraint = False
    result = mpc.solve(speed, 1.0, 25.0, front_gap=short, front_speed=18.0)
    assert result.acceleration == pytest.approx(P.a_max)


def test_cvxpy_path_solver_error_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    mpc = LongitudinalMPC(fast=False)
    monkeypatch.setattr(mpc.problem, "solve", raise_solver_error)
    result = mpc.solve(20.0, 1.0, 21.0)
    assert result.used_fallback and result.status.startswith("fallback: solver error")
    assert result.acceleration == pytest.approx(1.0 / FALLBACK_TAU)


def test_iteration_limit_is_rescued_by_the_second_solver(
    monkeypatch: pytest.MonkeyPatch, fast: bool
) -> None:
    args = (25.0, 0.0, 25.0, 30.0, 15.0)
    reference = LongitudinalMPC(fast=fast).solve(*args)
    monkeypatch.setitem(mpc_module.OSQP_SETTINGS, "max_iter", 1)
    mpc = LongitudinalMPC(fast=fast)
    rescued = mpc.solve(*args)
    assert mpc._first_status == cp.USER_LIMIT  # OSQP gave up ...
    if not fast:
        assert mpc.problem.status == cp.USER_LIMIT
    assert not rescued.used_fallback  # ... and Clarabel solved the same program
    assert rescued.acceleration == pytest.approx(reference.acceleration, abs=1e-5)


def test_failed_status_falls_back(monkeypatch: pytest.MonkeyPatch, fast: bool) -> None:
    monkeypatch.setitem(mpc_module.OSQP_SETTINGS, "max_iter", 1)
    mpc = LongitudinalMPC(fast=fast)
    monkeypatch.setattr(mpc._backup, "solve", lambda *a, **k: None)  # leaves it unsolved
    result = mpc.solve(20.0, 0.0, 21.2)
    assert result.used_fallback
    assert result.status.startswith("fallback: solver status")
    assert result.acceleration == pytest.approx(1.2 / FALLBACK_TAU)


def test_same_inputs_give_identical_accelerations(fast: bool) -> None:
    inputs = [(20.0, 0.0, 25.0), (25.0, 0.0, 25.0, 30.0, 15.0), (31.0, -2.5, 18.0, 9.0, 12.0)]
    mpc = LongitudinalMPC(fast=fast)
    first = [mpc.solve(*x).acceleration for x in inputs]
    again = [mpc.solve(*x).acceleration for x in inputs]
    fresh = [LongitudinalMPC(fast=fast).solve(*x).acceleration for x in inputs]
    mpc.reset()
    after_reset = [mpc.solve(*x).acceleration for x in inputs]
    assert first == again == fresh == after_reset


SHARED = {fast: LongitudinalMPC(fast=fast) for fast in (True, False)}


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "cvxpy"])
@settings(max_examples=40, deadline=None)
@given(
    speed=st.floats(0.0, 40.0),
    prev=st.floats(-6.0, 3.0),
    target=st.floats(0.0, 40.0),
    gap=st.one_of(st.just(math.inf), st.floats(-5.0, 120.0)),
    front_speed=st.floats(0.0, 40.0),
)
def test_any_input_gives_an_admissible_acceleration(
    fast: bool, speed: float, prev: float, target: float, gap: float, front_speed: float
) -> None:
    result = SHARED[fast].solve(speed, prev, target, gap, front_speed)
    assert isinstance(result, MPCResult)
    assert not result.used_fallback, result.status
    assert P.a_min - TOL <= result.acceleration <= P.a_max + TOL
    assert abs(result.acceleration - prev) <= P.jerk_step + TOL
    assert np.all(np.isfinite(result.speeds))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"horizon": 0}, "horizon"),
        ({"a_min": 1.0}, "a_min"),
        ({"a_max": 0.0}, "a_max"),
        ({"dt": 0.0}, "dt"),
        ({"jerk_max": -1.0}, "jerk_max"),
        ({"gap_min": -0.1}, "gap_min"),
        ({"w_slack": math.nan}, "w_slack"),
    ],
)
def test_invalid_params_name_the_field(kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(ValueError, match=rf"MPCParams\.{name}\b"):
        MPCParams(**kwargs)


@pytest.mark.parametrize(
    "args",
    [
        (math.nan, 0.0, 20.0),
        (20.0, math.inf, 20.0),
        (20.0, 0.0, 20.0, math.nan),
        (20.0, 0.0, 20.0, 10.0, math.nan),
    ],
)
def test_invalid_inputs_raise(args: tuple[float, ...], fast: bool) -> None:
    with pytest.raises(ValueError, match=r"LongitudinalMPC\.solve"):
        LongitudinalMPC(fast=fast).solve(*args)
