"""The batched interior-point solver of the MPC (`marl_ribppo.mpc.batched`) against cvxpy's
Clarabel solve of the same program, its batch invariance, and `solve_many`."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from marl_ribppo.config import ConfigError
from marl_ribppo.mpc import LongitudinalMPC, MPCParams, solve_many
from marl_ribppo.mpc import batched as batched_module
from marl_ribppo.mpc.batched import BatchedQP
from marl_ribppo.mpc.fast import assign_parameters


def random_inputs(
    rng: np.random.Generator, n: int
) -> list[tuple[float, float, float, float, float]]:
    """MPC inputs over the whole range the env produces: standstill to top speed, full
    braking to full throttle, no front vehicle, far ones, close ones and overlaps."""
    out = []
    for _ in range(n):
        gap = float(rng.uniform(-2.0, 80.0)) if rng.random() < 0.7 else float("inf")
        out.append(
            (
                float(rng.uniform(0.0, 35.0)),
                float(rng.uniform(-6.0, 3.0)),
                float(rng.uniform(0.0, 40.0)),
                gap,
                float(rng.uniform(0.0, 35.0)),
            )
        )
    return out


def parameter_vectors(mpc: LongitudinalMPC, inputs) -> np.ndarray:
    return np.stack([mpc.prepare(*args).p for args in inputs])


def test_the_batched_solution_is_cvxpys() -> None:
    mpc = LongitudinalMPC()
    qp = BatchedQP(mpc._direct)
    p = parameter_vectors(mpc, random_inputs(np.random.default_rng(0), 120))
    converged, accel, speed, iterations = qp.solve(p)
    assert converged.mean() >= 0.95 and iterations.max() <= batched_module.MAX_ITERATIONS
    errors = []
    for row in np.flatnonzero(converged):
        assign_parameters(mpc._parameters, p[row])
        mpc._backup.solve(solver=cp.CLARABEL)
        assert mpc._backup.status == "optimal"
        errors.append(np.abs(accel[row] - mpc._a.value).max())
        np.testing.assert_allclose(speed[row], mpc._v.value, rtol=0, atol=1e-2)
    errors = np.array(errors)
    assert np.median(errors) < 1e-5 and errors.max() < 1e-2, (np.median(errors), errors.max())


def test_a_program_solves_to_the_same_floats_alone_or_in_any_batch() -> None:
    mpc = LongitudinalMPC()
    qp = BatchedQP(mpc._direct)
    p = parameter_vectors(mpc, random_inputs(np.random.default_rng(1), 40))
    together = qp.solve(p)
    order = np.random.default_rng(2).permutation(len(p))
    shuffled = qp.solve(p[order])
    for i in (0, 7, 23, 39):
        alone = qp.solve(p[i : i + 1])
        j = int(np.flatnonzero(order == i)[0])
        for k in range(4):
            assert np.array_equal(alone[k][0], together[k][i])
            assert np.array_equal(shuffled[k][j], together[k][i])


def test_a_controller_on_ipm_gives_what_it_gives_in_a_batch_and_close_to_osqp() -> None:
    ipm = [LongitudinalMPC(MPCParams(solver="ipm")) for _ in range(3)]
    osqp = LongitudinalMPC()
    inputs = random_inputs(np.random.default_rng(3), 3)
    alone = [mpc.solve(*args) for mpc, args in zip(ipm, inputs, strict=True)]
    many = solve_many(ipm, [mpc.prepare(*args) for mpc, args in zip(ipm, inputs, strict=True)])
    for a, b, args in zip(alone, many, inputs, strict=True):
        assert a.acceleration == b.acceleration and np.array_equal(a.speeds, b.speeds)
        assert a.status == "optimal" and not a.used_fallback
        assert abs(a.acceleration - osqp.solve(*args).acceleration) < 1e-3


def test_a_program_the_interior_point_method_gives_up_goes_to_osqp(monkeypatch) -> None:
    monkeypatch.setattr(batched_module, "MAX_ITERATIONS", 1)
    ipm, osqp = LongitudinalMPC(MPCParams(solver="ipm")), LongitudinalMPC()
    for args in random_inputs(np.random.default_rng(4), 5):
        got, want = ipm.solve(*args), osqp.solve(*args)
        assert got.acceleration == want.acceleration and got.status == want.status


def test_solve_many_mixes_solvers_and_refuses_unlike_controllers() -> None:
    mixed = [LongitudinalMPC(), LongitudinalMPC(MPCParams(solver="ipm"))]
    args = (20.0, 0.0, 25.0, 30.0, 18.0)
    results = solve_many(mixed, [m.prepare(*args) for m in mixed])
    assert abs(results[0].acceleration - results[1].acceleration) < 1e-3
    unlike = [
        LongitudinalMPC(MPCParams(solver="ipm")),
        LongitudinalMPC(MPCParams(solver="ipm", w_jerk=1.0)),
    ]
    with pytest.raises(ValueError, match="must share parameters"):
        solve_many(unlike, [m.prepare(*args) for m in unlike])
    with pytest.raises(ConfigError, match="solver"):
        MPCParams(solver="gurobi")
