"""Tests of the MPC's fast path: OSQP called directly on the data cvxpy compiled.

The reference is the same controller solving through cvxpy (``fast=False``).
"""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace
from typing import Any

import cvxpy as cp
import numpy as np
import osqp
import pytest

from marl_ribppo.mpc import FALLBACK_TAU, LongitudinalMPC, MPCParams
from marl_ribppo.mpc import fast as mpc_fast
from marl_ribppo.mpc import params as mpc_module

P = MPCParams()


def random_inputs(rng: np.random.Generator, count: int) -> list[tuple[float, ...]]:
    """``count`` inputs of `LongitudinalMPC.solve`: speed, prev, target, gap, front speed."""
    inputs = []
    for _ in range(count):
        gap = math.inf if rng.random() < 0.25 else float(rng.uniform(-5.0, 200.0))
        inputs.append(
            (
                float(rng.uniform(0.0, 40.0)),
                float(rng.uniform(P.a_min, P.a_max)),
                float(rng.uniform(0.0, 40.0)),
                gap,
                float(rng.uniform(0.0, 40.0)),
            )
        )
    return inputs


def test_fast_path_is_the_default_and_can_be_switched_off() -> None:
    assert LongitudinalMPC().fast
    assert not LongitudinalMPC(fast=False).fast
    assert LongitudinalMPC(MPCParams(horizon=1, dt=0.1)).fast


@pytest.mark.parametrize("gap_constraint", [True, False], ids=["gap-on", "gap-off"])
def test_fast_and_cvxpy_paths_agree_on_random_inputs(gap_constraint: bool) -> None:
    rng = np.random.default_rng(20240611 + gap_constraint)
    fast = LongitudinalMPC(front_gap_constraint=gap_constraint)
    reference = LongitudinalMPC(front_gap_constraint=gap_constraint, fast=False)
    assert fast.fast and not reference.fast
    for k, args in enumerate(random_inputs(rng, 200)):
        if k % 50 == 0:  # both cold and warm solves
            fast.reset()
            reference.reset()
        got = fast.solve(*args)
        want = reference.solve(*args)
        assert got.used_fallback == want.used_fallback, (args, got.status, want.status)
        assert not want.used_fallback, (args, want.status)
        assert got.status == want.status or {got.status, want.status} <= {
            cp.OPTIMAL,
            cp.OPTIMAL_INACCURATE,
        }
        assert got.acceleration == pytest.approx(want.acceleration, abs=1e-5), args
        np.testing.assert_allclose(got.speeds, want.speeds, rtol=0.0, atol=1e-4, err_msg=str(args))
        assert got.speeds.shape == (P.horizon + 1,)
        assert got.speeds[0] == pytest.approx(args[0], abs=1e-6)


def test_paths_agree_for_other_params() -> None:
    # With these params OSQP's polishing fails for some inputs on both paths (prev at an
    # acceleration bound), so there the two agree to OSQP's tolerance only, not to the
    # polished solution; hence the looser tolerance.
    params = MPCParams(horizon=6, dt=0.2, a_min=-4.0, a_max=2.0, jerk_max=5.0, time_headway=1.5)
    rng = np.random.default_rng(7)
    fast = LongitudinalMPC(params)
    reference = LongitudinalMPC(params, fast=False)
    assert fast.fast
    for args in random_inputs(rng, 60):
        args = (args[0], float(np.clip(args[1], params.a_min, params.a_max)), *args[2:])
        got, want = fast.solve(*args), reference.solve(*args)
        assert not got.used_fallback and not want.used_fallback, (got.status, want.status)
        assert got.acceleration == pytest.approx(want.acceleration, abs=5e-4), args
        assert got.speeds.shape == (params.horizon + 1,)
        np.testing.assert_allclose(got.speeds, want.speeds, atol=1e-3)


def test_affine_map_reproduces_cvxpys_osqp_data() -> None:
    """``base + M p`` gives cvxpy's q, l, u (as its OSQP interface forms them) at any p."""
    mpc = LongitudinalMPC()
    direct = mpc._direct
    assert direct is not None
    rng = np.random.default_rng(3)
    for args in random_inputs(rng, 10):
        mpc._set_parameters(*args[:3], min(args[3], mpc_module.FAR_GAP), args[4])
        q, lower, upper = direct.vectors(mpc._p)
        data, _, _ = mpc.problem.get_problem_data(cp.OSQP)  # `problem` holds the values
        n_ineq = data["G"].size
        np.testing.assert_allclose(q, data["q"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(upper, np.concatenate([data["b"], data["G"]]), atol=1e-9)
        np.testing.assert_allclose(
            lower, np.concatenate([data["b"], np.full(n_ineq, -np.inf)]), atol=1e-9
        )
        # ... and P and A are cvxpy's (they do not depend on the parameters).
        assert (direct.P != data["P"]).nnz == 0
        assert direct.A.shape == (data["A"].shape[0] + n_ineq, data["A"].shape[1])


def test_primal_map_matches_the_cvxpy_solution() -> None:
    """The acceleration and speed entries of OSQP's primal vector are the cvxpy variables."""
    mpc = LongitudinalMPC()
    direct = mpc._direct
    assert direct is not None
    args = (22.0, -1.0, 28.0, 35.0, 18.0)
    mpc.solve(*args)
    assert direct._warm is not None  # the last optimal primal vector, kept for warm starting
    x = direct._warm[0]
    problem = mpc.problem
    problem.solve(solver=cp.CLARABEL)
    variables = {v.name(): v for v in problem.variables()}
    np.testing.assert_allclose(x[direct.accel_index], variables["acceleration"].value, atol=1e-5)
    np.testing.assert_allclose(x[direct.speed_index], variables["speed"].value, atol=1e-4)


def test_the_fast_path_builds_on_the_installed_cvxpy() -> None:
    """Fails loudly (naming what changed) where a cvxpy release breaks the internals the
    fast path reads; the controller itself would only warn and fall back to cvxpy."""
    mpc = LongitudinalMPC(fast=False)
    try:
        direct = mpc_fast.DirectQP(mpc._program, mpc._p_idle.copy())
    except mpc_fast.FastPathUnavailable as exc:  # pragma: no cover - a cvxpy change
        pytest.fail(f"the MPC fast path no longer builds on this cvxpy: {exc}")
    assert direct.M.shape == (direct.base.size, mpc._p.size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "fast path disabled" warning either
        assert LongitudinalMPC().fast


def test_problem_parameters_hold_the_last_fast_solve() -> None:
    mpc = LongitudinalMPC()
    mpc.solve(21.0, 0.5, 50.0, 33.0, 12.0)
    values = {prm.name(): prm.value for prm in mpc.problem.parameters()}
    assert values["speed"] == 21.0
    assert values["prev_acceleration"] == 0.5
    assert values["target_speed"] == P.v_max  # clipped
    assert values["front_gap"] == 33.0
    assert values["front_speed"] == 12.0


def test_fast_path_is_disabled_when_the_matrices_depend_on_the_parameters(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(mpc_fast, "_same_matrix", lambda first, second: False)
    monkeypatch.setattr(mpc_fast, "_COMPILED", {})  # compile afresh: no cached program
    with pytest.warns(RuntimeWarning, match="fast path disabled"):
        mpc = LongitudinalMPC()
    assert not mpc.fast
    result = mpc.solve(20.0, 0.0, 22.0)  # ... and it still solves, through cvxpy
    assert not result.used_fallback
    assert result.acceleration == pytest.approx(
        LongitudinalMPC(fast=False).solve(20.0, 0.0, 22.0).acceleration, abs=1e-9
    )


def test_reset_gives_bit_identical_closed_loops() -> None:
    def loop(mpc: LongitudinalMPC) -> list[float]:
        speed, prev, gap, accels = 28.0, 0.0, 40.0, []
        for k in range(60):
            result = mpc.solve(speed, prev, 22.0 + 4.0 * math.sin(k / 5.0), gap, 20.0)
            a = result.acceleration
            gap += (20.0 - speed) * P.dt - 0.5 * a * P.dt * P.dt
            speed += a * P.dt
            prev = a
            accels.append(a)
        return accels

    mpc = LongitudinalMPC()
    first = loop(mpc)
    mpc.reset()
    after_reset = loop(mpc)
    fresh = loop(LongitudinalMPC())
    assert first == after_reset == fresh
    reference = loop(LongitudinalMPC(fast=False))
    np.testing.assert_allclose(first, reference, atol=1e-5)


def test_reset_sets_osqp_up_again() -> None:
    mpc = LongitudinalMPC()
    assert mpc._direct is not None
    before = mpc._direct.solver
    mpc.solve(20.0, 0.0, 25.0)
    assert mpc._direct.solver is before  # warm: the same OSQP object
    mpc.reset()
    mpc.solve(20.0, 0.0, 25.0)
    assert mpc._direct.solver is not before


def failing_results(status_val: int) -> Any:
    """What ``osqp.OSQP.solve`` returns when OSQP stops with ``status_val``."""
    return lambda *args, **kwargs: SimpleNamespace(
        x=np.full(3, np.nan),
        y=np.full(3, np.nan),
        info=SimpleNamespace(status_val=status_val, status="forced by the test"),
    )


def test_fast_path_failure_status_is_rescued_by_clarabel(monkeypatch: pytest.MonkeyPatch) -> None:
    args = (25.0, 0.0, 25.0, 30.0, 15.0)
    reference = LongitudinalMPC(fast=False).solve(*args)
    mpc = LongitudinalMPC()
    assert mpc._direct is not None
    max_iter = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)
    monkeypatch.setattr(mpc._direct.solver, "solve", failing_results(max_iter))
    rescued = mpc.solve(*args)
    assert mpc._first_status == cp.USER_LIMIT
    assert not rescued.used_fallback and rescued.status in {cp.OPTIMAL, cp.OPTIMAL_INACCURATE}
    assert rescued.acceleration == pytest.approx(reference.acceleration, abs=1e-5)
    np.testing.assert_allclose(rescued.speeds, reference.speeds, atol=1e-4)

    # With Clarabel failing too, the fallback rule applies.
    mpc = LongitudinalMPC()
    assert mpc._direct is not None
    monkeypatch.setattr(mpc._direct.solver, "solve", failing_results(max_iter))
    monkeypatch.setattr(mpc._backup, "solve", lambda *a, **k: None)  # leaves it unsolved
    result = mpc.solve(20.0, 0.0, 21.2)
    assert result.used_fallback and result.status.startswith("fallback: solver status")
    assert result.acceleration == pytest.approx(1.2 / FALLBACK_TAU)


def raise_osqp_exception(*args: object, **kwargs: object) -> None:
    raise osqp.OSQPException(int(osqp.SolverStatus.OSQP_UNSOLVED))


@pytest.mark.parametrize(
    "failure",
    [
        failing_results(int(osqp.SolverStatus.OSQP_UNSOLVED)),  # cvxpy: solver_error
        raise_osqp_exception,
    ],
    ids=["solver-error-status", "osqp-exception"],
)
def test_fast_path_solver_error_falls_back(monkeypatch: pytest.MonkeyPatch, failure: Any) -> None:
    mpc = LongitudinalMPC()
    assert mpc._direct is not None
    monkeypatch.setattr(mpc._direct.solver, "solve", failure)
    speed = 20.0
    short = P.gap_min + P.time_headway * speed - 1.0
    result = mpc.solve(speed, 1.0, 25.0, front_gap=short, front_speed=18.0)
    assert result.used_fallback and result.status.startswith("fallback: solver error")
    assert result.acceleration == P.a_min
    result = mpc.solve(20.0, 1.0, 21.0)
    assert result.used_fallback
    assert result.acceleration == pytest.approx(1.0 / FALLBACK_TAU)
    # A reset sets up a new (working) OSQP object.
    mpc.reset()
    assert not mpc.solve(20.0, 1.0, 21.0).used_fallback


def test_controller_pickles_as_its_construction_arguments():
    """Vector-env libraries pickle environments; the copy solves exactly like a fresh one."""
    import pickle

    from marl_ribppo.mpc import LongitudinalMPC, MPCParams

    mpc = LongitudinalMPC(MPCParams(horizon=8), front_gap_constraint=False)
    mpc.solve(20.0, 0.0, 25.0)
    copy = pickle.loads(pickle.dumps(mpc))
    assert copy.params == mpc.params and copy.front_gap_constraint is False
    mpc.reset()
    assert copy.solve(22.0, 1.0, 25.0).acceleration == mpc.solve(22.0, 1.0, 25.0).acceleration


def test_controllers_of_one_program_share_its_compiled_data(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(mpc_fast, "_COMPILED", {})
    calls = []
    compile_ = mpc_fast.DirectQP._compile
    monkeypatch.setattr(
        mpc_fast.DirectQP, "_compile", lambda self, *a: (calls.append(1), compile_(self, *a))
    )
    first, second = LongitudinalMPC(), LongitudinalMPC()
    other = LongitudinalMPC(MPCParams(w_jerk=1.0))
    assert len(calls) == 2  # once for the default program, once for the other weights
    assert first._direct.M is second._direct.M and first._direct.M is not other._direct.M
    assert first._direct.solver is not second._direct.solver  # each its own OSQP (warm start)
    assert second._built is None  # from the cache: its cvxpy program is never written
    for args in ((20.0, 0.0, 25.0, 30.0, 18.0), (5.0, -2.0, 0.0), (30.0, 1.0, 30.0, 8.0, 25.0)):
        a, b = first.solve(*args), second.solve(*args)
        assert a.acceleration == b.acceleration and np.array_equal(a.speeds, b.speeds)
    assert second._built is None  # the fast solves read only the compiled data
    assert second.problem.is_dpp()  # built when asked for
