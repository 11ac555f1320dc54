"""Longitudinal model-predictive speed controller of the ego vehicle.

Every policy step the ego has a target speed (the meta-actions change it); this module turns
that target into the acceleration to apply over the next step, within the acceleration and
jerk bounds, while keeping a time-headway gap to the vehicle in front. It depends on cvxpy
and numpy (and on OSQP and scipy, which cvxpy installs).

The program
-----------
With ``H = horizon`` steps of length ``dt`` (one policy step), the state is the position
``s_k`` [m] relative to now and the speed ``v_k`` [m/s]; the inputs are the accelerations
``a_0 .. a_{H-1}`` [m/s^2], each held over one step (a double integrator)::

    s_0 = 0,  v_0 = speed
    v_{k+1} = v_k + a_k dt
    s_{k+1} = s_k + v_k dt + a_k dt^2 / 2                                  k = 0 .. H-1

    minimise   w_speed * sum_{k=1..H}   (v_k - v_target)^2
             + w_accel * sum_{k=0..H-1} a_k^2
             + w_jerk  * sum_{k=0..H-1} (a_k - a_{k-1})^2        a_{-1} = prev_acceleration
             + w_slack * sum_{k=1..H}   (sigma_k^2 + sigma_k)

    subject to a_min <= a_k <= a_max                                       k = 0 .. H-1
               -jerk_max dt <= a_k - a_{k-1} <= jerk_max dt                k = 0 .. H-1
               0 <= v_k <= v_max                                           k = 1 .. H
               g_0 + v_f k dt - s_k + sigma_k >= gap_min + time_headway v_k,  sigma_k >= 0

``g_0`` is the current bumper-to-bumper gap to the front vehicle [m] and ``v_f`` its speed
[m/s], predicted constant over the horizon, so ``g_0 + v_f k dt - s_k`` is the predicted gap
at step ``k``.

Why the gap constraint is soft
------------------------------
The gap rows are the only constraints whose feasibility depends on other traffic. A vehicle
that cuts in leaves a gap (possibly negative) that no admissible braking profile restores
within the horizon; a hard row would make the QP infeasible exactly when braking matters
most. The slack ``sigma_k >= 0`` keeps the QP feasible. Its penalty has a linear part, an
exact penalty (while the hard-constrained problem is feasible and its multipliers stay
below ``w_slack``, the optimal slack is zero), and a quadratic part, which makes a large
violation much dearer than a small one: an unavoidable violation makes the ego brake as hard
as the acceleration and jerk bounds allow.

Speed bounds that cannot be met
-------------------------------
The bounds ``0 <= v_k <= v_max`` are hard, but a state reached outside the model (a measured
speed above ``v_max``, or a speed near zero while ``prev_acceleration`` is still strongly
negative, so the jerk bound forbids easing off in time) can make them unreachable. Each
solve therefore bounds ``v_k`` by ``[min(0, v_k^+), max(v_max, v_k^-)]``, where ``v^+``
(``v^-``) is the speed rollout of the fastest admissible rise (fall) of the acceleration.
Whenever ``0 <= v_k <= v_max`` is reachable these are exactly ``0`` and ``v_max``; otherwise
they widen just enough to keep the QP feasible.

Why DPP
-------
The program is built once, in ``LongitudinalMPC.__init__``, with ``cvxpy.Parameter``\\ s for
everything that changes between steps: speed, previous acceleration, target speed, front
gap, front speed and the two speed-bound vectors. It is disciplined parametrized
programming (``problem.is_dpp()``): every parameter enters affinely and never multiplies
another parameter or a variable, so cvxpy compiles the canonical form once and every later
solve only maps the parameter values into OSQP's vectors. The matrices never change, so
OSQP never refactorises, and it is warm-started from the previous solution.

"No front vehicle" and "gap constraint off" reuse the same compiled program: the gap
parameter is set to `FAR_GAP` (``1e4`` m), which no plan reaches within the horizon
(``v_max * horizon * dt`` is far smaller for any sensible parameters), so the gap rows are
inactive and their slack is zero.

Fast path
---------
See `marl_ribppo.mpc.fast`: by default the compiled program is solved by calling OSQP
directly with the parameter-dependent vectors from an affine map fixed at construction;
``fast=False`` solves through cvxpy on every step (the reference).

Solving
-------
OSQP with ``eps_abs = eps_rel = 1e-5``, at most 4000 iterations and solution polishing. The
polished solution is the exact solution for the active set ADMM identified, so the same
inputs give the same acceleration whatever the warm start was (`LongitudinalMPC.reset`
drops the warm start where that must hold by construction). The jerk bound is written as
two linear rows rather than with ``abs`` (which would add auxiliary variables that are not
unique and defeat polishing). The objective is multiplied by `COST_SCALE`; this leaves the
minimiser unchanged and brings the large multipliers of an emergency (slack in the tens of
metres) to a size OSQP's tolerances handle. If OSQP stops without an optimal status (in practice:
the iteration limit, in rare badly conditioned emergencies) the same program is solved once
more with Clarabel, an interior-point solver, through cvxpy (on both paths), before falling
back.

Fallback rule
-------------
If a solver raises ``cvxpy.error.SolverError`` (on the fast path also ``osqp.OSQPException``,
or OSQP ending with a status that cvxpy reports as ``solver_error``), if no solve ends
``optimal`` or ``optimal_inaccurate``, or if the solution holds no finite acceleration, the
controller applies an explicit rule instead (`LongitudinalMPC.fallback`):

1. proportional speed tracking ``a = (v_target - speed) / FALLBACK_TAU`` with
   ``FALLBACK_TAU = 0.6`` s, clipped to ``[a_min, a_max]`` and then to the jerk bound
   ``[prev_acceleration - jerk_max dt, prev_acceleration + jerk_max dt]``;
2. if the gap constraint is on, a front vehicle exists (finite gap) and
   ``front_gap < gap_min + time_headway * speed``, then ``a = a_min``: full braking, not
   jerk-limited, because safety wins over comfort.

Outputs and inputs
------------------
The returned acceleration is a plain ``float``, always within ``[a_min, a_max]``; from the
QP it is also projected onto the jerk bound around ``prev_acceleration`` (removing solver
tolerance). Before the QP, ``target_speed`` is clipped to ``[0, v_max]``,
``prev_acceleration`` to ``[a_min, a_max]`` and a finite ``front_gap`` to at most `FAR_GAP`;
``front_gap = inf`` means "no front vehicle". A negative gap (overlap after a cut-in) is used
as given.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from marl_ribppo.config import ConfigError
from marl_ribppo.mpc.batched import BatchedQP
from marl_ribppo.mpc.fast import DirectQP, FastPathUnavailable, assign_parameters
from marl_ribppo.mpc.params import (
    ACCEPTED_STATUSES,
    COST_SCALE,
    FALLBACK_TAU,
    FAR_GAP,
    OSQP_SETTINGS,
    FloatArray,
    MPCParams,
    MPCResult,
)

if TYPE_CHECKING:
    import cvxpy as cp

# cvxpy (about 1 s to import) loads when the first controller is built.

_INACCURATE_WARNING = "Solution may be inaccurate"


class LongitudinalMPC:
    """The ego's longitudinal MPC: a QP over the next ``horizon`` accelerations.

    ``front_gap_constraint`` is a plain attribute; setting it to ``False`` (at any time)
    removes the front-gap constraint, i.e. the safety layer, from the following solves and
    from the fallback rule.

    ``fast`` (default) calls OSQP directly on the data cvxpy compiled, with the
    parameter-dependent vectors from an affine map fixed at construction; ``False`` solves
    through cvxpy on every step (see the module doc, "Fast path"). `fast` tells which path
    is in use.
    """

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle as its construction arguments (the compiled program and the OSQP object
        are rebuilt; the copy starts cold, as after `reset`). Vector-env libraries pickle
        environments to send them to worker processes."""
        return (type(self), (self.params, self.front_gap_constraint, self._fast_requested))

    def __init__(
        self,
        params: MPCParams | None = None,
        front_gap_constraint: bool = True,
        fast: bool = True,
    ) -> None:
        self._fast_requested = fast
        self.params: MPCParams = params if params is not None else MPCParams()
        self.front_gap_constraint: bool = bool(front_gap_constraint)
        self._cold_next = False
        p = self.params
        h = p.horizon
        self._p: FloatArray = np.zeros(5 + 2 * h)
        self._params_stale = False
        self._built: _Program | None = None  # the cvxpy program, built on first use

        self._ramp = p.jerk_step * np.arange(1, h + 1, dtype=np.float64)
        self._set_parameters(0.0, 0.0, 0.0, FAR_GAP, 0.0)
        # The fast path's OSQP is set up at this "idle" point, at construction and after
        # every reset, so that a reset controller behaves exactly like a new one.
        self._p_idle: FloatArray = self._p.copy()
        self._first_status: str | None = None  # status of the last OSQP solve (for tests)
        self._direct: DirectQP | None = None
        if fast:
            try:
                self._direct = DirectQP(
                    self._program,
                    self._p_idle,
                    cache_key=(self.params, self.front_gap_constraint),
                )
            except FastPathUnavailable as exc:
                warnings.warn(
                    f"LongitudinalMPC: fast path disabled, solving through cvxpy ({exc})",
                    RuntimeWarning,
                    stacklevel=2,
                )
            self._params_stale = True  # the construction probes overwrote the values
        if self._direct is None:
            self._write_parameters()
        self._batched: BatchedQP | None = None
        if self.params.solver == "ipm":
            if self._direct is None:
                raise ConfigError(
                    "mpc.solver = 'ipm' needs the compiled program of the fast path, which "
                    "this cvxpy / OSQP install does not give; use mpc.solver = 'osqp'"
                )
            self._batched = BatchedQP(self._direct)

    @property
    def problem(self) -> cp.Problem:
        """The compiled (DPP) cvxpy problem; its parameters hold the last solve's values.

        On the fast path its status and variable values are those of its last solve
        through cvxpy, if any (OSQP is called directly); the Clarabel try solves a copy.
        """
        self._write_parameters()
        return self._problem

    def _program(self) -> _Program:
        """The cvxpy program, built at the first call: the fast path needs it only to
        compile (once per process and program, `marl_ribppo.mpc.fast`), so a controller
        whose compiled data is cached never builds it unless it solves through cvxpy."""
        if self._built is None:
            self._built = _build_program(self.params)
            self._params_stale = True
        return self._built

    @property
    def _problem(self) -> cp.Problem:
        return self._program().problem

    @property
    def _backup(self) -> cp.Problem:
        """The same program for the second solver: a separate Problem keeps each solver's
        compiled form and warm start cached instead of recompiling on every switch."""
        return self._program().backup

    @property
    def _parameters(self) -> tuple[cp.Parameter, ...]:
        return self._program().parameters

    @property
    def _a(self) -> cp.Variable:
        return self._program().accel

    @property
    def _v(self) -> cp.Variable:
        return self._program().speed

    @property
    def fast(self) -> bool:
        """Whether solves call OSQP directly (the fast path) rather than through cvxpy."""
        return self._direct is not None

    def reset(self) -> None:
        """Drop the warm start: the next solve sets OSQP up from scratch.

        Useful at an episode reset, so that an episode cannot depend on earlier solves.
        """
        self._cold_next = True

    def solve(
        self,
        speed: float,
        prev_acceleration: float,
        target_speed: float,
        front_gap: float = float("inf"),
        front_speed: float = 0.0,
    ) -> MPCResult:
        """Plan over the horizon and return the first acceleration.

        Args:
            speed: current ego speed [m/s].
            prev_acceleration: acceleration applied over the previous step [m/s^2], the
                reference of the first jerk bound.
            target_speed: speed to track [m/s]; clipped to ``[0, v_max]``.
            front_gap: bumper-to-bumper gap to the front vehicle [m], ``inf`` if there is
                none; may be negative (overlap).
            front_speed: speed of the front vehicle [m/s], predicted constant; ignored
                without a front vehicle or with the gap constraint off.

        Returns:
            The `MPCResult`; ``used_fallback`` says whether the QP or the fallback rule gave
            the acceleration.

        Raises:
            ValueError: if an input is NaN or infinite (``front_gap`` may be ``+inf``;
                ``front_speed`` must be finite only when it is used).
        """
        request = self.prepare(speed, prev_acceleration, target_speed, front_gap, front_speed)
        return solve_many([self], [request])[0]

    def prepare(
        self,
        speed: float,
        prev_acceleration: float,
        target_speed: float,
        front_gap: float = float("inf"),
        front_speed: float = 0.0,
    ) -> MPCRequest:
        """`solve`'s inputs checked and turned into the program's parameter vector."""
        args = self._check_inputs(speed, prev_acceleration, target_speed, front_gap, front_speed)
        speed, prev_acceleration, target_speed, front_gap, front_speed = args
        gap_active = self.front_gap_constraint and math.isfinite(front_gap)
        self._set_parameters(
            speed,
            prev_acceleration,
            target_speed,
            min(front_gap, FAR_GAP) if gap_active else FAR_GAP,
            front_speed if gap_active else 0.0,
        )
        return MPCRequest(args, self._p.copy())

    def _solve_prepared(self, request: MPCRequest) -> MPCResult:
        """Solve a prepared request with OSQP (its Clarabel retry and the fallback rule)."""
        import cvxpy as cp

        args = request.args
        self._p[:] = request.p
        self._params_stale = True
        a_plan: FloatArray | None
        v_plan: FloatArray | None
        try:
            with warnings.catch_warnings():
                # An inexact status is handled below (and reported in MPCResult.status).
                warnings.filterwarnings("ignore", _INACCURATE_WARNING, UserWarning)
                direct = self._direct
                if direct is None:
                    self._write_parameters()
                    self._problem.solve(
                        solver=cp.OSQP, warm_start=not self._cold_next, **OSQP_SETTINGS
                    )
                    self._cold_next = False
                    status = str(self._problem.status)
                    a_plan, v_plan = self._a.value, self._v.value
                else:
                    if self._cold_next:
                        direct.setup(self._p_idle)
                        self._cold_next = False
                    status, a_plan, v_plan = direct.solve(self._p)
                self._first_status = status
                if status not in ACCEPTED_STATUSES:
                    self._write_parameters()
                    self._backup.solve(solver=cp.CLARABEL)
                    status = str(self._backup.status)
                    a_plan, v_plan = self._a.value, self._v.value
        except cp.error.SolverError as exc:
            return self.fallback(*args, reason=f"solver error: {exc}")
        return self._finish(args, status, a_plan, v_plan)

    def _finish(
        self,
        args: tuple[float, float, float, float, float],
        status: str,
        a_plan: FloatArray | None,
        v_plan: FloatArray | None,
    ) -> MPCResult:
        """The result of a solve: its first acceleration within the bounds, or the fallback."""
        if status not in ACCEPTED_STATUSES:
            return self.fallback(*args, reason=f"solver status {status}")
        if a_plan is None or v_plan is None or not np.isfinite(a_plan[0]):
            return self.fallback(*args, reason="no finite acceleration in the solution")
        prev_acceleration = args[1]
        p = self.params
        prev = _clip(prev_acceleration, p.a_min, p.a_max)
        low = max(p.a_min, prev - p.jerk_step)
        high = min(p.a_max, prev + p.jerk_step)
        return MPCResult(
            acceleration=_clip(float(a_plan[0]), low, high),
            status=status,
            used_fallback=False,
            speeds=np.array(v_plan, dtype=np.float64),
        )

    def fallback(
        self,
        speed: float,
        prev_acceleration: float,
        target_speed: float,
        front_gap: float,
        front_speed: float,
        reason: str,
    ) -> MPCResult:
        """The explicit rule used when the QP gives no usable answer.

        ``a = (target_speed - speed) / FALLBACK_TAU`` clipped to ``[a_min, a_max]`` and to
        ``[prev_acceleration - jerk_max dt, prev_acceleration + jerk_max dt]``; instead
        ``a = a_min`` (not jerk-limited) when the gap constraint is on and the finite
        ``front_gap`` [m] is below ``gap_min + time_headway * speed``. The result is clipped
        to ``[a_min, a_max]``. ``target_speed`` is clipped to ``[0, v_max]`` as in `solve`;
        ``front_speed`` does not enter the rule.
        """
        del front_speed  # the rule reacts to the current gap only
        p = self.params
        target = _clip(target_speed, 0.0, p.v_max)
        accel = _clip((target - speed) / FALLBACK_TAU, p.a_min, p.a_max)
        accel = _clip(accel, prev_acceleration - p.jerk_step, prev_acceleration + p.jerk_step)
        if (
            self.front_gap_constraint
            and math.isfinite(front_gap)
            and front_gap < p.gap_min + p.time_headway * speed
        ):
            accel = p.a_min
        accel = _clip(accel, p.a_min, p.a_max)
        speeds = np.maximum(speed + accel * p.dt * np.arange(p.horizon + 1.0), 0.0)
        speeds[0] = speed
        return MPCResult(
            acceleration=accel,
            status=f"fallback: {reason}",
            used_fallback=True,
            speeds=speeds,
        )

    def _check_inputs(
        self,
        speed: float,
        prev_acceleration: float,
        target_speed: float,
        front_gap: float,
        front_speed: float,
    ) -> tuple[float, float, float, float, float]:
        finite = {
            "speed": float(speed),
            "prev_acceleration": float(prev_acceleration),
            "target_speed": float(target_speed),
        }
        for name, value in finite.items():
            if not math.isfinite(value):
                raise ValueError(f"LongitudinalMPC.solve: {name} must be finite, got {value!r}")
        gap = float(front_gap)
        if math.isnan(gap) or gap == -math.inf:
            raise ValueError(
                f"LongitudinalMPC.solve: front_gap must be finite or +inf, got {gap!r}"
            )
        vf = float(front_speed)
        if self.front_gap_constraint and math.isfinite(gap) and not math.isfinite(vf):
            raise ValueError(
                f"LongitudinalMPC.solve: front_speed must be finite when there is a front "
                f"vehicle, got {vf!r}"
            )
        return finite["speed"], finite["prev_acceleration"], finite["target_speed"], gap, vf

    def _set_parameters(
        self,
        speed: float,
        prev_acceleration: float,
        target_speed: float,
        front_gap: float,
        front_speed: float,
    ) -> None:
        """Stack the parameter values into `_p` (written to cvxpy by `_write_parameters`)."""
        p = self.params
        h = p.horizon
        prev = _clip(prev_acceleration, p.a_min, p.a_max)
        # Speeds after the fastest admissible rise / fall of the acceleration.
        v_rise = speed + p.dt * np.cumsum(np.minimum(prev + self._ramp, p.a_max))
        v_fall = speed + p.dt * np.cumsum(np.maximum(prev - self._ramp, p.a_min))
        values = self._p  # in the order of self._parameters
        values[0] = speed
        values[1] = prev
        values[2] = _clip(target_speed, 0.0, p.v_max)
        values[3] = front_gap
        values[4] = front_speed
        values[5 : 5 + h] = np.minimum(v_rise, 0.0)
        values[5 + h :] = np.maximum(v_fall, p.v_max)
        self._params_stale = True

    def _write_parameters(self) -> None:
        """Give the cvxpy parameters the values in `_p`, unless they hold them already."""
        program = self._program()
        if self._params_stale:
            assign_parameters(program.parameters, self._p)
            self._params_stale = False


@dataclass(frozen=True, eq=False)
class _Program:
    """The controller's QP written in cvxpy (`_build_program`)."""

    parameters: tuple[cp.Parameter, ...]
    """speed, previous acceleration, target speed, front gap, front speed, lower and upper
    speed bounds: their values are stacked in this order in ``LongitudinalMPC._p``."""
    accel: cp.Variable
    speed: cp.Variable
    problem: cp.Problem
    backup: cp.Problem


def _build_program(p: MPCParams) -> _Program:
    """The QP of the module docstring for ``p`` (DPP: only its parameters change between
    solves)."""
    import cvxpy as cp

    h = p.horizon
    dt = p.dt
    speed0 = cp.Parameter(name="speed")
    prev_accel = cp.Parameter(name="prev_acceleration")
    target = cp.Parameter(name="target_speed")
    gap = cp.Parameter(name="front_gap")
    front_speed = cp.Parameter(name="front_speed")
    v_lo = cp.Parameter(h, name="speed_lower_bound", nonpos=True)
    v_hi = cp.Parameter(h, name="speed_upper_bound", nonneg=True)

    a = cp.Variable(h, name="acceleration")
    v = cp.Variable(h + 1, name="speed")
    s = cp.Variable(h + 1, name="position")
    slack = cp.Variable(h, name="gap_slack", nonneg=True)

    # jerk_k = a_k - a_{k-1}, with a_{-1} = prev_acceleration.
    difference = np.eye(h) - np.eye(h, k=-1)
    first = np.zeros(h)
    first[0] = 1.0
    jerk = difference @ a - prev_accel * first
    times = dt * np.arange(1, h + 1, dtype=np.float64)  # k dt for k = 1..H
    predicted_gap = gap + front_speed * times - s[1:]

    constraints: list[cp.Constraint] = [
        v[0] == speed0,
        s[0] == 0.0,
        v[1:] == v[:-1] + dt * a,
        s[1:] == s[:-1] + dt * v[:-1] + (0.5 * dt * dt) * a,
        a >= p.a_min,
        a <= p.a_max,
        jerk <= p.jerk_step,
        jerk >= -p.jerk_step,
        v[1:] >= v_lo,
        v[1:] <= v_hi,
        predicted_gap + slack >= p.gap_min + p.time_headway * v[1:],
    ]
    cost = (
        p.w_speed * cp.sum_squares(v[1:] - target)
        + p.w_accel * cp.sum_squares(a)
        + p.w_jerk * cp.sum_squares(jerk)
        + p.w_slack * (cp.sum_squares(slack) + cp.sum(slack))
    )
    objective = cp.Minimize(COST_SCALE * cost)
    return _Program(
        parameters=(speed0, prev_accel, target, gap, front_speed, v_lo, v_hi),
        accel=a,
        speed=v,
        problem=cp.Problem(objective, constraints),
        backup=cp.Problem(objective, constraints),
    )


@dataclass(frozen=True, eq=False)
class MPCRequest:
    """One prepared solve (`LongitudinalMPC.prepare`): the checked inputs and the program's
    stacked parameter vector."""

    args: tuple[float, float, float, float, float]
    """(speed, prev_acceleration, target_speed, front_gap, front_speed), checked."""
    p: FloatArray = field(repr=False)
    """The parameter vector of the program (`marl_ribppo.mpc.fast`)."""


def solve_many(mpcs: Sequence[LongitudinalMPC], requests: Sequence[MPCRequest]) -> list[MPCResult]:
    """Each controller's prepared request solved; one batched call for those on ``ipm``.

    Controllers on ``ipm`` must have the same parameters and gap setting (they share the
    first one's `BatchedQP`, the same program); a program the interior-point method does
    not solve is handed to its controller's OSQP path. A controller's result does not
    depend on the others in the call.
    """
    if len(mpcs) != len(requests):
        raise ValueError(f"{len(mpcs)} controllers for {len(requests)} requests")
    results: list[MPCResult | None] = [None] * len(mpcs)
    batched = [i for i, mpc in enumerate(mpcs) if mpc._batched is not None]
    for i, mpc in enumerate(mpcs):
        if mpc._batched is None:
            results[i] = mpc._solve_prepared(requests[i])
    if batched:
        first = mpcs[batched[0]]
        key = (first.params, first.front_gap_constraint)
        if any((mpcs[i].params, mpcs[i].front_gap_constraint) != key for i in batched):
            raise ValueError("solve_many: controllers on 'ipm' must share parameters")
        qp = first._batched
        assert qp is not None
        converged, a_plan, v_plan, _ = qp.solve(np.stack([requests[i].p for i in batched]))
        for row, i in enumerate(batched):
            if converged[row]:
                results[i] = mpcs[i]._finish(requests[i].args, "optimal", a_plan[row], v_plan[row])
            else:
                results[i] = mpcs[i]._solve_prepared(requests[i])
    return [r for r in results if r is not None]


def _clip(value: float, low: float, high: float) -> float:
    """``value`` limited to ``[low, high]`` as a plain float (``low`` wins if they cross)."""
    return float(max(low, min(value, high)))
