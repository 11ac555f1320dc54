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
Mapping the parameter values through cvxpy still costs much more than OSQP itself (cvxpy
rebuilds sparse matrices on every solve). By default (``fast=True``) the program is written
and compiled by cvxpy; per solve only the parameter-dependent vectors are recomputed, as an
affine map fixed at construction, and OSQP is called directly:

- At construction the controller takes cvxpy's OSQP data (``Problem.get_problem_data``) at
  the zero vector and at each unit vector (in its allowed sign) of the stacked parameter
  vector ``p`` (speed, previous acceleration, target speed, front gap, front speed, lower
  and upper speed bounds), so that OSQP's ``q``, ``l``, ``u`` are ``base + M p``, one matrix
  product. ``l`` and ``u`` are formed as cvxpy's OSQP interface forms them: ``l = u = b``
  on the equality rows ``A_eq x = b``, ``-inf <= F x <= g`` on the inequality rows.
- It checks that ``P`` and ``A`` do not depend on the parameters (identical at every probe)
  and that the map reproduces cvxpy's vectors at a generic parameter value, and it finds
  the acceleration and speed entries of OSQP's primal vector through cvxpy's own inverse
  map. If any of this fails it warns (``RuntimeWarning``) and keeps solving through cvxpy
  (`LongitudinalMPC.fast` is then ``False``).
- One ``osqp.OSQP`` object, set up at construction with `OSQP_SETTINGS`, is updated and
  solved per step, warm-started as cvxpy does (from the previous solution if that was
  optimal). `LongitudinalMPC.reset` sets up a new one at the same construction-time data,
  so that a reset controller behaves exactly like a new one.

Both paths solve the same QP with the same settings, but not from the same OSQP state (cvxpy
sets OSQP up at the first solve's data), so their accelerations agree to solver tolerance,
and to rounding where polishing succeeds on both. ``fast=False`` solves through cvxpy on
every step (the reference).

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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    import cvxpy as cp

# cvxpy (about 1 s to import) loads when the first controller is built, so that reading
# scenario files, which hold MPCParams, stays fast.

FloatArray = NDArray[np.float64]

FAR_GAP = 1.0e4
"""Gap [m] fed to the program when there is no front vehicle or the gap constraint is off."""

FALLBACK_TAU = 0.6
"""Time constant [s] of the fallback's proportional speed tracking."""

COST_SCALE = 1.0e-3
"""Constant factor [-] on the objective; it does not move the minimiser (see module doc)."""

OSQP_SETTINGS: dict[str, float | int | bool] = {
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    "polishing": True,
}
"""Options passed to OSQP: on every solve through cvxpy; the fast path reads them when it
sets OSQP up (at construction and at the first solve after `LongitudinalMPC.reset`)."""

_ACCEPTED_STATUSES = frozenset(
    {"optimal", "optimal_inaccurate"}
)  # cvxpy.OPTIMAL, OPTIMAL_INACCURATE
_INACCURATE_WARNING = "Solution may be inaccurate"


@dataclass(frozen=True)
class MPCParams:
    """Horizon, bounds and weights of `LongitudinalMPC`, validated on construction.

    A field outside its range raises ``ValueError`` naming the field and the allowed range.
    """

    horizon: int = 10
    """Number of steps of the prediction horizon [-]; integer >= 1."""
    dt: float = 0.5
    """Length of one step [s]; the environment passes ``1 / policy_frequency``; > 0."""
    a_min: float = -6.0
    """Lowest acceleration, i.e. strongest braking [m/s^2]; < 0."""
    a_max: float = 3.0
    """Highest acceleration [m/s^2]; > 0."""
    jerk_max: float = 8.0
    """Largest jerk [m/s^3]: ``|a_k - a_{k-1}| <= jerk_max * dt``; > 0."""
    v_max: float = 40.0
    """Highest planned speed [m/s]; > 0."""
    gap_min: float = 5.0
    """Bumper-to-bumper standstill distance of the front-gap constraint [m]; >= 0."""
    time_headway: float = 1.0
    """Time headway [s]: the constraint is ``gap_k >= gap_min + time_headway * v_k``; >= 0."""
    w_speed: float = 1.0
    """Weight of ``(v_k - v_target)^2`` [1/(m/s)^2]; >= 0."""
    w_accel: float = 0.1
    """Weight of ``a_k^2`` [1/(m/s^2)^2]; >= 0."""
    w_jerk: float = 0.5
    """Weight of ``(a_k - a_{k-1})^2`` [1/(m/s^2)^2]; >= 0."""
    w_slack: float = 1000.0
    """Weight of the gap slack ``sigma`` [m], penalised by ``w_slack * (sigma^2 + sigma)``; >= 0."""

    def __post_init__(self) -> None:
        horizon = self.horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"MPCParams.horizon must be an integer >= 1, got {horizon!r}")
        checks: list[tuple[str, str]] = [
            ("dt", "> 0"),
            ("a_min", "< 0"),
            ("a_max", "> 0"),
            ("jerk_max", "> 0"),
            ("v_max", "> 0"),
            ("gap_min", ">= 0"),
            ("time_headway", ">= 0"),
            ("w_speed", ">= 0"),
            ("w_accel", ">= 0"),
            ("w_jerk", ">= 0"),
            ("w_slack", ">= 0"),
        ]
        for name, allowed in checks:
            raw = getattr(self, name)
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            ok = (
                math.isfinite(value)
                and {
                    "> 0": value > 0,
                    "< 0": value < 0,
                    ">= 0": value >= 0,
                }[allowed]
            )
            if not ok:
                raise ValueError(f"MPCParams.{name} must be finite and {allowed}, got {raw!r}")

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
        params: MPCParams = MPCParams(),
        front_gap_constraint: bool = True,
        fast: bool = True,
    ) -> None:
        import cvxpy as cp

        self._fast_requested = fast
        self.params: MPCParams = params
        self.front_gap_constraint: bool = bool(front_gap_constraint)
        self._cold_next = False
        p = params
        h = p.horizon
        dt = p.dt

        # Parameters: everything that changes between solves.
        self._speed = cp.Parameter(name="speed")
        self._prev_accel = cp.Parameter(name="prev_acceleration")
        self._target = cp.Parameter(name="target_speed")
        self._gap = cp.Parameter(name="front_gap")
        self._front_speed = cp.Parameter(name="front_speed")
        self._v_lo = cp.Parameter(h, name="speed_lower_bound", nonpos=True)
        self._v_hi = cp.Parameter(h, name="speed_upper_bound", nonneg=True)
        # Their values are stacked in this order in `_p` (see `_set_parameters`).
        self._parameters: tuple[cp.Parameter, ...] = (
            self._speed,
            self._prev_accel,
            self._target,
            self._gap,
            self._front_speed,
            self._v_lo,
            self._v_hi,
        )
        self._p: FloatArray = np.zeros(5 + 2 * h)
        self._params_stale = False

        # Decision variables.
        self._a = cp.Variable(h, name="acceleration")
        self._v = cp.Variable(h + 1, name="speed")
        self._s = cp.Variable(h + 1, name="position")
        self._slack = cp.Variable(h, name="gap_slack", nonneg=True)
        a, v, s, slack = self._a, self._v, self._s, self._slack

        # jerk_k = a_k - a_{k-1}, with a_{-1} = prev_acceleration.
        difference = np.eye(h) - np.eye(h, k=-1)
        first = np.zeros(h)
        first[0] = 1.0
        jerk = difference @ a - self._prev_accel * first
        times = dt * np.arange(1, h + 1, dtype=np.float64)  # k dt for k = 1..H
        predicted_gap = self._gap + self._front_speed * times - s[1:]

        constraints: list[cp.Constraint] = [
            v[0] == self._speed,
            s[0] == 0.0,
            v[1:] == v[:-1] + dt * a,
            s[1:] == s[:-1] + dt * v[:-1] + (0.5 * dt * dt) * a,
            a >= p.a_min,
            a <= p.a_max,
            jerk <= p.jerk_step,
            jerk >= -p.jerk_step,
            v[1:] >= self._v_lo,
            v[1:] <= self._v_hi,
            predicted_gap + slack >= p.gap_min + p.time_headway * v[1:],
        ]
        cost = (
            p.w_speed * cp.sum_squares(v[1:] - self._target)
            + p.w_accel * cp.sum_squares(a)
            + p.w_jerk * cp.sum_squares(jerk)
            + p.w_slack * (cp.sum_squares(slack) + cp.sum(slack))
        )
        objective = cp.Minimize(COST_SCALE * cost)
        self._problem = cp.Problem(objective, constraints)
        # The same program for the second solver: a separate Problem keeps each solver's
        # compiled form and warm start cached instead of recompiling on every switch.
        self._backup = cp.Problem(objective, constraints)

        self._ramp = p.jerk_step * np.arange(1, h + 1, dtype=np.float64)
        self._set_parameters(0.0, 0.0, 0.0, FAR_GAP, 0.0)
        # The fast path's OSQP is set up at this "idle" point, at construction and after
        # every reset, so that a reset controller behaves exactly like a new one.
        self._p_idle: FloatArray = self._p.copy()
        self._first_status: str | None = None  # status of the last OSQP solve (for tests)
        self._direct: _DirectQP | None = None
        if fast:
            try:
                self._direct = _DirectQP(self._problem, self._parameters, a, v, self._p_idle)
            except _FastPathUnavailable as exc:
                warnings.warn(
                    f"LongitudinalMPC: fast path disabled, solving through cvxpy ({exc})",
                    RuntimeWarning,
                    stacklevel=2,
                )
            self._params_stale = True  # the construction probes overwrote the values
        self._write_parameters()

    @property
    def problem(self) -> cp.Problem:
        """The compiled (DPP) cvxpy problem; its parameters hold the last solve's values.

        On the fast path its status and variable values are those of its last solve
        through cvxpy, if any (OSQP is called directly); the Clarabel try solves a copy.
        """
        self._write_parameters()
        return self._problem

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
        import cvxpy as cp

        speed, prev_acceleration, target_speed, front_gap, front_speed = self._check_inputs(
            speed, prev_acceleration, target_speed, front_gap, front_speed
        )
        gap_active = self.front_gap_constraint and math.isfinite(front_gap)
        self._set_parameters(
            speed,
            prev_acceleration,
            target_speed,
            min(front_gap, FAR_GAP) if gap_active else FAR_GAP,
            front_speed if gap_active else 0.0,
        )
        args = (speed, prev_acceleration, target_speed, front_gap, front_speed)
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
                if status not in _ACCEPTED_STATUSES:
                    self._write_parameters()
                    self._backup.solve(solver=cp.CLARABEL)
                    status = str(self._backup.status)
                    a_plan, v_plan = self._a.value, self._v.value
        except cp.error.SolverError as exc:
            return self.fallback(*args, reason=f"solver error: {exc}")
        if status not in _ACCEPTED_STATUSES:
            return self.fallback(*args, reason=f"solver status {status}")
        if a_plan is None or v_plan is None or not np.isfinite(a_plan[0]):
            return self.fallback(*args, reason="no finite acceleration in the solution")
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
        if self._params_stale:
            _assign(self._parameters, self._p)
            self._params_stale = False


class _FastPathUnavailable(Exception):
    """The program does not have the form the fast path relies on (the reason says why)."""


class _DirectQP:
    """The program in OSQP's form, taken from cvxpy once, and the OSQP object solving it.

    OSQP solves ``min 1/2 x' P x + q' x`` subject to ``l <= A x <= u``. ``P`` and ``A`` are
    fixed; ``(q, l, u)`` are affine in the stacked parameter vector ``p``:
    ``[q; b; g] = base + M p``, where cvxpy's QP form has equality rows ``A_eq x = b`` and
    inequality rows ``F x <= g``, so that ``l = [b; -inf]`` and ``u = [b; g]`` (as in cvxpy's
    OSQP interface). `accel_index` and `speed_index` locate the acceleration and speed
    variables in OSQP's primal vector.

    Raises `_FastPathUnavailable` at construction if any of this does not hold.
    """

    def __init__(
        self,
        problem: cp.Problem,
        parameters: tuple[cp.Parameter, ...],
        accel: cp.Variable,
        speed: cp.Variable,
        p_setup: FloatArray,
    ) -> None:
        import cvxpy as cp

        try:
            import osqp
            from cvxpy.reductions.solvers.qp_solvers.osqp_qpif import OSQP as CvxOSQP
        except ImportError as exc:
            raise _FastPathUnavailable(f"cannot import OSQP: {exc}") from exc
        if int(str(osqp.__version__).split(".")[0]) < 1:
            raise _FastPathUnavailable(f"needs OSQP >= 1, found {osqp.__version__}")
        self._osqp = osqp
        self._solver_error = cp.error.SolverError
        self._status_map: dict[int, str] = {int(k): str(v) for k, v in CvxOSQP.STATUS_MAP.items()}
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        try:
            self._compile(problem, parameters, accel, speed)
        except (
            AttributeError,
            IndexError,
            KeyError,
            TypeError,
            ValueError,
            cp.error.SolverError,
        ) as exc:
            raise _FastPathUnavailable(f"{type(exc).__name__}: {exc}") from exc
        self.solver: osqp.OSQP | None = None
        self._warm: tuple[FloatArray, FloatArray] | None = None
        try:
            self.setup(p_setup)
        except cp.error.SolverError as exc:
            raise _FastPathUnavailable(f"OSQP setup failed: {exc}") from exc

    def _compile(
        self,
        problem: cp.Problem,
        parameters: tuple[cp.Parameter, ...],
        accel: cp.Variable,
        speed: cp.Variable,
    ) -> None:
        import cvxpy as cp
        import cvxpy.settings as s
        import scipy.sparse as sp

        if {x.id for x in problem.parameters()} != {x.id for x in parameters}:
            raise _FastPathUnavailable("the problem's parameters are not the stacked ones")
        # Probe each entry in its allowed sign (the speed lower bound is nonpos).
        signs = np.concatenate(
            [
                np.full(prm.size, -1.0 if prm.is_nonpos() and not prm.is_nonneg() else 1.0)
                for prm in parameters
            ]
        )
        n_p = signs.size

        def compile_at(values: FloatArray) -> tuple[Any, Any, FloatArray, dict[str, Any]]:
            _assign(parameters, values)
            data, chain, inverse = problem.get_problem_data(cp.OSQP)
            matrix_a = sp.vstack([data[s.A], data[s.F]], format="csc")
            vectors = np.concatenate([data[s.Q], data[s.B], data[s.G]]).astype(np.float64)
            extra = {"chain": chain, "inverse": inverse, "n_eq": data[s.A].shape[0]}
            return sp.csc_matrix(data[s.P]), matrix_a, vectors, extra

        matrix_p, matrix_a, base, extra = compile_at(np.zeros(n_p))

        def check_matrices(other_p: Any, other_a: Any, where: str) -> None:
            if not (_same_matrix(other_p, matrix_p) and _same_matrix(other_a, matrix_a)):
                raise _FastPathUnavailable(f"P or A depends on the parameters ({where})")

        columns = np.empty((base.size, n_p))
        for j in range(n_p):
            unit = np.zeros(n_p)
            unit[j] = signs[j]
            probe_p, probe_a, vectors, _ = compile_at(unit)
            check_matrices(probe_p, probe_a, f"entry {j}")
            columns[:, j] = (vectors - base) * signs[j]
        # The map must reproduce cvxpy's vectors at a generic point (affinity).
        generic = signs * np.random.default_rng(0).uniform(0.5, 2.0, n_p)
        probe_p, probe_a, vectors, _ = compile_at(generic)
        check_matrices(probe_p, probe_a, "generic point")
        if not np.allclose(base + columns @ generic, vectors, rtol=1e-9, atol=1e-9):
            raise _FastPathUnavailable("q, l, u are not affine in the parameters")

        n, m = matrix_p.shape[0], matrix_a.shape[0]
        if matrix_p.shape != (n, n) or matrix_a.shape[1] != n or base.size != n + m:
            raise _FastPathUnavailable("unexpected shapes of the QP data")
        self.accel_index = self._locate(extra, accel, n, m)
        self.speed_index = self._locate(extra, speed, n, m)
        # OSQP takes scipy csc_matrix (not csc_array) with compact indices, as cvxpy passes.
        self.P = sp.csc_matrix((matrix_p.data, matrix_p.indices, matrix_p.indptr), shape=(n, n))
        self.A = sp.csc_matrix((matrix_a.data, matrix_a.indices, matrix_a.indptr), shape=(m, n))
        self.base = base
        self.M = columns
        self.n = n
        self.n_eq = int(extra["n_eq"])
        self._lower = np.full(m, -np.inf)

    def _locate(
        self, extra: dict[str, Any], variable: cp.Variable, n: int, m: int
    ) -> NDArray[np.intp]:
        """Entries of OSQP's primal vector holding ``variable``, through cvxpy's own inverse map.

        A primal vector ``0, 1, .., n - 1`` is mapped back as if OSQP had returned it; each
        entry of the variable must come back as one distinct integer.
        """
        from types import SimpleNamespace

        raw = SimpleNamespace(
            x=np.arange(n, dtype=np.float64),
            y=np.zeros(m),
            prim_inf_cert=None,
            dual_inf_cert=None,
            info=SimpleNamespace(status_val=self._solved, obj_val=0.0, run_time=0.0, iter=0),
        )
        solution = extra["chain"].invert(raw, extra["inverse"])
        value = solution.primal_vars.get(variable.id)
        if value is None:
            raise _FastPathUnavailable(f"variable {variable.name()} not in the primal vector")
        entries = np.asarray(value, dtype=np.float64).ravel(order="F")
        index = np.rint(entries).astype(np.intp)
        if (
            entries.size != variable.size
            or not np.array_equal(index, entries)
            or np.unique(index).size != index.size
            or index.min() < 0
            or index.max() >= n
        ):
            raise _FastPathUnavailable(
                f"variable {variable.name()} is not a slice of the primal vector"
            )
        return index

    def vectors(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """OSQP's ``q``, ``l``, ``u`` at the stacked parameter values ``p``."""
        stacked = self.base + self.M @ p
        q = stacked[: self.n]
        u = stacked[self.n :]
        lower = self._lower.copy()
        lower[: self.n_eq] = u[: self.n_eq]
        return q, lower, u

    def setup(self, p: FloatArray) -> None:
        """A new OSQP object (cold start), set up at ``p`` with the current `OSQP_SETTINGS`."""
        q, lower, upper = self.vectors(p)
        solver = self._osqp.OSQP()
        settings = {**OSQP_SETTINGS, "verbose": False, "warm_starting": True}
        try:
            solver.setup(P=self.P, q=q, A=self.A, l=lower, u=upper, **settings)
        except (self._osqp.OSQPException, ValueError) as exc:
            raise self._solver_error(f"OSQP setup failed: {exc!r}") from exc
        self.solver = solver
        self._warm = None

    def solve(self, p: FloatArray) -> tuple[str, FloatArray | None, FloatArray | None]:
        """Solve at ``p``: cvxpy status, planned accelerations and speeds (``None`` unless
        the status is accepted).

        Like cvxpy's OSQP interface it warm-starts from the previous solution if that was
        optimal, and raises ``cvxpy.error.SolverError`` where cvxpy would.
        """
        solver = self.solver
        if solver is None:
            raise self._solver_error("OSQP is not set up")
        q, lower, upper = self.vectors(p)
        warm, self._warm = self._warm, None
        try:
            solver.update(q=q, l=lower, u=upper)
            if warm is not None:
                solver.warm_start(x=warm[0], y=warm[1])
            results = solver.solve(raise_error=False)
        except (self._osqp.OSQPException, ValueError) as exc:
            raise self._solver_error(f"OSQP failed: {exc!r}") from exc
        status_val = int(results.info.status_val)
        status = self._status_map.get(status_val, "solver_error")
        if status == "solver_error":  # cvxpy raises here too
            raise self._solver_error(f"Solver 'OSQP' failed (status {results.info.status})")
        if status not in _ACCEPTED_STATUSES:
            return status, None, None
        x = np.array(results.x, dtype=np.float64)
        if status_val == self._solved:
            self._warm = (x, np.array(results.y, dtype=np.float64))
        return status, x[self.accel_index], x[self.speed_index]


def _assign(parameters: tuple[cp.Parameter, ...], values: FloatArray) -> None:
    """Give ``parameters`` the stacked ``values`` (each parameter a copy of its slice)."""
    offset = 0
    for prm in parameters:
        size = int(prm.size)
        chunk = values[offset : offset + size]
        prm.value = (
            float(chunk[0]) if prm.shape == () else chunk.reshape(prm.shape, order="F").copy()
        )
        offset += size


def _same_matrix(first: Any, second: Any) -> bool:
    """Whether two sparse matrices have the same shape and the same entries."""
    return bool(first.shape == second.shape and (first != second).nnz == 0)


def _clip(value: float, low: float, high: float) -> float:
    """``value`` limited to ``[low, high]`` as a plain float (``low`` wins if they cross)."""
    return float(max(low, min(value, high)))
