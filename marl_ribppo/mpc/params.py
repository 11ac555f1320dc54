"""Parameters and results of the ego's longitudinal MPC, and the solver settings.

This module imports neither cvxpy nor a solver, so that scenario files (which hold an
``[mpc]`` table) load fast; `marl_ribppo.mpc.program` builds the controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import check_bounds, param
from marl_ribppo.vehicle import MAX_SPEED

FloatArray = NDArray[np.float64]

FAR_GAP = 1.0e4
"""Gap [m] fed to the program when there is no front vehicle or the gap constraint is off."""

FALLBACK_TAU = 0.6
"""Time constant [s] of the fallback's proportional speed tracking."""

COST_SCALE = 1.0e-3
"""Constant factor [-] on the objective; it does not move the minimiser (see `marl_ribppo.mpc.program`)."""

OSQP_SETTINGS: dict[str, float | int | bool] = {
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    "polishing": True,
}
"""Options passed to OSQP: on every solve through cvxpy; the fast path reads them when it
sets OSQP up (at construction and at the first solve after `LongitudinalMPC.reset`)."""

ACCEPTED_STATUSES = frozenset({"optimal", "optimal_inaccurate"})
"""cvxpy statuses whose solution is used (cvxpy.OPTIMAL, OPTIMAL_INACCURATE)."""


@dataclass(frozen=True)
class MPCParams:
    """Horizon, bounds and weights of `LongitudinalMPC` (the scenario's ``[mpc]`` table).

    A field of the wrong type or outside its range raises one `ConfigError` naming it.
    """

    horizon: int = param(10, lo=1, hi=200)
    """Number of steps of the prediction horizon [-]."""
    dt: float = param(0.5, lo=0.0, lo_open=True, hi=10.0, unit="s")
    """Length of one step [s]; the environment passes ``1 / policy_frequency``."""
    a_min: float = param(-6.0, lo=-50.0, hi=0.0, hi_open=True, unit="m/s^2")
    """Lowest acceleration, i.e. strongest braking [m/s^2]; < 0."""
    a_max: float = param(3.0, lo=0.0, lo_open=True, hi=50.0, unit="m/s^2")
    """Highest acceleration [m/s^2]; > 0."""
    jerk_max: float = param(8.0, lo=0.0, lo_open=True, hi=1000.0, unit="m/s^3")
    """Largest jerk [m/s^3]: ``|a_k - a_{k-1}| <= jerk_max * dt``."""
    v_max: float = param(MAX_SPEED, lo=0.0, lo_open=True, hi=MAX_SPEED, unit="m/s")
    """Highest planned speed [m/s] (at most the vehicles' top speed)."""
    gap_min: float = param(5.0, lo=0.0, hi=1000.0, unit="m")
    """Bumper-to-bumper standstill distance of the front-gap constraint [m]."""
    time_headway: float = param(1.0, lo=0.0, hi=100.0, unit="s")
    """Time headway [s]: the constraint is ``gap_k >= gap_min + time_headway * v_k``."""
    front_prediction: str = param("braking", choices=("constant_speed", "braking"))
    """How the front vehicle's motion over the horizon is predicted: at its current speed
    (``constant_speed``, the paper's controller), or (``braking``, the default) at the mean
    speed its current deceleration gives it over the horizon (`effective_front_speed`), and
    at a standstill once it has crashed. The paper does not say which; ``constant_speed``
    leaves the ego blind to a front vehicle that brakes hard or crashes after a safe
    cut-in (docs/adversarial.md, "A hole the adversaries found")."""
    w_speed: float = param(1.0, lo=0.0)
    """Weight of ``(v_k - v_target)^2`` [1/(m/s)^2]."""
    w_accel: float = param(0.1, lo=0.0)
    """Weight of ``a_k^2`` [1/(m/s^2)^2]."""
    w_jerk: float = param(0.5, lo=0.0)
    """Weight of ``(a_k - a_{k-1})^2`` [1/(m/s^2)^2]."""
    w_slack: float = param(1000.0, lo=0.0)
    """Weight of the gap slack ``sigma`` [m], penalised by ``w_slack * (sigma^2 + sigma)``."""
    emergency_brake: bool = param(True)
    """Brake at ``a_min`` at once, without the jerk bound, when the front vehicle (as the
    gap constraint sees it) is a wreck closer than the ego's stopping distance
    ``gap_min + v^2 / (2 |a_min|)``, and hold it while that wreck stays ahead in a lane the
    ego guards; only with the front-gap constraint on. Without it (false, the behaviour
    before it existed) the jerk bound lets the command reach ``a_min`` only a step later,
    which RSS's proper response to a wreck inside the stopping distance (5 m/s^2 on average
    after 0.5 s) does not allow for (docs/adversarial.md 6.6-6.7)."""
    solver: str = param("osqp", choices=("osqp", "ipm"))
    """What solves the program: OSQP (``osqp``, the default, polished to the active set), or
    the batched interior-point method of `marl_ribppo.mpc.batched` (``ipm``), which a
    `marl_ribppo.env.vector.BatchedVectorEnv` runs once per step for all its scenes. The
    two agree to about 1e-4 m/s^2 on the applied acceleration (tests/mpc/test_mpc_batched.py);
    a program the interior-point method does not solve goes to OSQP."""

    def __post_init__(self) -> None:
        check_bounds(self, "MPCParams")

    @property
    def jerk_step(self) -> float:
        """Largest change of acceleration from one step to the next [m/s^2]."""
        return self.jerk_max * self.dt


@dataclass(frozen=True, eq=False)
class MPCResult:
    """Outcome of one `LongitudinalMPC.solve` (or of the fallback rule)."""

    acceleration: float
    """First planned acceleration, to apply over the next policy step [m/s^2]."""
    status: str
    """cvxpy status of the accepted solve, or ``"fallback: <reason>"``."""
    used_fallback: bool
    """Whether the acceleration comes from the fallback rule instead of the QP."""
    speeds: FloatArray = field(repr=False)
    """Planned speeds ``v_0 .. v_H`` [m/s], shape ``(horizon + 1,)``; for the fallback the
    constant-acceleration rollout of its acceleration, floored at 0."""


def effective_front_speed(speed: float, acceleration: float, horizon_time: float) -> float:
    """The constant speed that the gap constraint gives a front vehicle which brakes at
    ``acceleration`` (< 0) [m/s^2] from ``speed`` [m/s], over ``horizon_time`` [s].

    Braking at a constant rate to a standstill, its travel ``s(t)`` is concave in ``t``, so the
    chord ``s(T) t / T`` lies below it on ``[0, T]``: the returned ``s(T) / T`` never predicts
    the front vehicle further ahead than its braking takes it, at any step of the horizon.
    ``s(T)`` is ``speed T + acceleration T^2 / 2`` while it is still moving at ``T``, and its
    stopping distance ``speed^2 / (2 |acceleration|)`` otherwise. A front vehicle that is not
    braking keeps its ``speed``.
    """
    if acceleration >= 0.0 or speed <= 0.0 or horizon_time <= 0.0:
        return max(speed, 0.0)
    t_stop = speed / -acceleration
    if t_stop >= horizon_time:
        travel = speed * horizon_time + 0.5 * acceleration * horizon_time**2
    else:
        travel = speed * speed / (2.0 * -acceleration)
    return travel / horizon_time
