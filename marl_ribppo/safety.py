"""One safety model for the shield, the ego's controller and the judge. Pure numpy.

The responsibility rules (`marl_ribppo.responsibility`) judge the ego with RSS's
longitudinal safe distance and a response time; the RSS invariant monitor
(`marl_ribppo.rss_monitor`) flags the steps at which the ego breaks it. This module holds
the functions all of them call, so that what the stack approves and what the judge blames
are one model with one set of numbers (`SafetyModel.from_rules`):

- `rss_safe_distance` / `safe_gaps`: the RSS distance a rear vehicle needs behind a front
  one, ``d(v_r, v_f) = [v_r rho + a rho^2 / 2 + (v_r + rho a)^2 / (2 b_min) - v_f^2 /
  (2 b_max)]_+``;
- `SafetyModel.next_margin`: the margin one policy step ahead when the ego applies an
  acceleration and the front vehicle holds its speed (the monitor's test of whether the ego
  itself closed a gap);
- `SafetyModel.max_safe_acceleration`: the largest acceleration that keeps that margin
  non-negative, in closed form;
- `SafetyModel.fail_safe`: the fail-safe manoeuvre, braking at ``fail_safe_brake``
  (the MPC's ``a_min``, 6 m/s^2), which reaches the rules' ``brake_min`` at once and so
  within their ``response_time``;
- `SafetyModel.fail_safe_gap`: the gap the fail-safe needs, started at once, to stop behind
  a front vehicle that brakes at ``brake_max`` (RSS's distance with no response time),
  ``D(v_r, v_f) = [v_r^2 / (2 b_fs) - v_f^2 / (2 b_max)]_+``: inside it a contact is
  unavoidable if the front vehicle brakes hard, whatever the ego does. A scene may start
  the ego inside the RSS distance but not inside this one (`start_is_plausible`).

docs/shield.md, "The safety model", states the theorem these functions make true and its
assumptions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from marl_ribppo.config import ConfigError, check_bounds, param
from marl_ribppo.footprint import occupants, state_extents
from marl_ribppo.state import TrafficState

FloatArray = NDArray[np.float64]


def rss_safe_distance(
    v_rear: float,
    v_front: float,
    response_time: float = 1.0,
    accel_max: float = 3.5,
    brake_min: float = 4.0,
    brake_max: float = 8.0,
) -> float:
    """RSS longitudinal safe distance [m] (Shalev-Shwartz et al. 2017, Definition 1).

    ``[v_r rho + a_max rho^2 / 2 + (v_r + rho a_max)^2 / (2 b_min) - v_f^2 / (2 b_max)]_+``
    with ``rho`` the response time [s]: during it the rear car may still accelerate at
    ``accel_max``, then it brakes at least at ``brake_min``, while the front car brakes at
    most at ``brake_max`` [m/s^2]. Defaults are ad-rss-lib's. Speeds in m/s.
    """
    if not (brake_min > 0 and brake_max > 0):
        raise ValueError(
            f"rss_safe_distance: brake_min and brake_max must be > 0, got {brake_min}, {brake_max}"
        )
    return float(safe_gaps(v_rear, v_front, response_time, accel_max, brake_min, brake_max))


def safe_gaps(
    v_rear: ArrayLike,
    v_front: ArrayLike,
    response_time: float,
    accel_max: float,
    brake_min: float,
    brake_max: float,
) -> FloatArray:
    """`rss_safe_distance` elementwise over arrays of speeds [m/s] (broadcast), [m]."""
    vr = np.asarray(v_rear, dtype=np.float64)
    vf = np.asarray(v_front, dtype=np.float64)
    rho = response_time
    v_late = vr + rho * accel_max
    d = (
        vr * rho
        + 0.5 * accel_max * rho * rho
        + v_late * v_late / (2.0 * brake_min)
        - vf * vf / (2.0 * brake_max)
    )
    return np.asarray(np.maximum(d, 0.0))


@dataclass(frozen=True)
class SafetyModel:
    """The safety model: the rules' RSS parameters, the ego's fail-safe, the assumptions.

    Build it with `from_rules` so that its first four numbers are the judge's
    (`ResponsibilityParams`). The others are the ego's side of the theorem (its fail-safe
    deceleration) and the assumptions about the HDVs that a lane change relies on.
    """

    response_time: float = param(0.5, lo=0.0, hi=5.0, unit="s")
    """rho: how long a vehicle may take before braking [s] (the rules')."""
    accel_max: float = param(2.0, lo=0.0, hi=10.0, unit="m/s^2")
    """Acceleration a rear vehicle may still apply during rho [m/s^2] (the rules')."""
    brake_min: float = param(5.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    """Braking a rear vehicle owes after rho: the proper response [m/s^2] (the rules')."""
    brake_max: float = param(8.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    """Hardest braking a front vehicle may apply blamelessly [m/s^2] (the rules')."""
    fail_safe_brake: float = param(6.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    """The ego's fail-safe deceleration [m/s^2], commanded at once (the MPC's ``-a_min``)."""
    hdv_accel_max: float = param(3.0, lo=0.0, hi=15.0, unit="m/s^2")
    """Assumption: the most an HDV accelerates [m/s^2] (a lane change's rear vehicle)."""
    tolerance: float = param(0.5, lo=0.0, hi=10.0, unit="m")
    """Slack kept on every margin [m] for the simulator's frame-wise integration."""

    def __post_init__(self) -> None:
        check_bounds(self, "safety")
        if self.fail_safe_brake < self.brake_min:
            raise ConfigError(
                f"safety.fail_safe_brake: {self.fail_safe_brake:g} m/s^2 cannot reach the "
                f"rules' brake_min ({self.brake_min:g} m/s^2): the proper response the "
                "theorem assumes is out of the ego's reach"
            )

    @classmethod
    def from_rules(cls, rules: Any = None, **assumptions: Any) -> SafetyModel:
        """The model whose RSS numbers are ``rules``' (a `ResponsibilityParams`; None: this
        class's defaults, which are the rules' defaults, as a test checks), with
        ``assumptions`` (the other fields) as given. (The rules call this module, never
        the other way round.)"""
        if rules is None:
            return cls(**assumptions)
        return cls(
            response_time=rules.response_time,
            accel_max=rules.accel_max,
            brake_min=rules.brake_min,
            brake_max=rules.brake_max,
            **assumptions,
        )

    def check_vehicle_limits(self, a_min: float, idm_accel: float = 0.0) -> None:
        """Refuse assumptions the vehicles contradict: a fail-safe deceleration above what
        the ego's controller can command (``-a_min``), or an HDV acceleration bound
        ``hdv_accel_max`` below what the scenario's IDM drivers apply (``idm_accel``, the
        largest ``idm.comfort_acc_max``: IDM's acceleration never exceeds it). (The
        simulators put no bound on an HDV's braking for the rules' ``brake_max`` to
        contradict; HDVs driven by meta-actions, scripts or a learned policy track their
        targets at up to ``idm.acc_max`` and are outside the assumption, docs/shield.md.)"""
        if self.fail_safe_brake > -a_min + 1e-9:
            raise ConfigError(
                f"safety.fail_safe_brake: {self.fail_safe_brake:g} m/s^2 is more than the "
                f"ego's controller can brake (mpc.a_min = {a_min:g} m/s^2)"
            )
        if idm_accel > self.hdv_accel_max + 1e-9:
            raise ConfigError(
                f"safety.hdv_accel_max: the shield assumes HDVs accelerate at most "
                f"{self.hdv_accel_max:g} m/s^2, but an HDV's IDM driver accelerates up to "
                f"{idm_accel:g} m/s^2 (hdv.idm.comfort_acc_max)"
            )

    # ------------------------------------------------------------------ distances

    def safe_gap(self, v_rear: ArrayLike, v_front: ArrayLike) -> FloatArray:
        """The rules' RSS safe distance [m] (arrays broadcast)."""
        return safe_gaps(
            v_rear, v_front, self.response_time, self.accel_max, self.brake_min, self.brake_max
        )

    def next_margin(
        self, gap: ArrayLike, v_ego: float, v_front: ArrayLike, accel: float, dt: float
    ) -> FloatArray:
        """Margin [m] one step of ``dt`` [s] ahead, the ego applying ``accel`` [m/s^2]
        (its speed stopping at 0) and each front vehicle holding ``v_front``: the bumper
        gap then minus the safe distance then."""
        g = np.asarray(gap, dtype=np.float64)
        vf = np.asarray(v_front, dtype=np.float64)
        v0 = max(float(v_ego), 0.0)  # a speed a hair below 0 (a heading's cosine) is a stop
        travel, v_next = _travel(v0, accel, dt)
        return np.asarray(g + vf * dt - travel - self.safe_gap(v_next, vf))

    def max_safe_acceleration(
        self, gap: ArrayLike, v_ego: float, v_front: ArrayLike, dt: float
    ) -> FloatArray:
        """The largest constant acceleration [m/s^2] over the next step of ``dt`` [s]
        that leaves `next_margin` at least ``tolerance`` against each front vehicle
        (``-inf`` where no speed of the ego at the step's end does).

        With ``u`` the ego's speed at the step's end, the gap then is ``g + v_f dt - (v +
        u) dt / 2``, concave and decreasing in ``u`` once the safe distance's quadratic is
        subtracted, so the condition holds exactly for ``u`` up to the larger root of
        ``(u + rho a)^2 / (2 b_min) + (rho + dt/2) u + C = 0``, and (the distance's
        clipping at 0) for ``u`` up to where the gap itself reaches the tolerance.
        """
        g = np.asarray(gap, dtype=np.float64)
        vf = np.asarray(v_front, dtype=np.float64)
        v_ego = max(float(v_ego), 0.0)
        rho, a, b, bm = self.response_time, self.accel_max, self.brake_min, self.brake_max
        k = rho + 0.5 * dt
        free = g + (vf - v_ego) * dt + 0.5 * dt * v_ego - self.tolerance  # gap(u) = free - dt u / 2
        c = 0.5 * a * rho * rho - vf * vf / (2.0 * bm) - free
        # w = u + rho a: w^2 / (2 b) + k w + (c - rho a k) <= 0
        disc = k * k - 2.0 * (c - rho * a * k) / b
        with np.errstate(invalid="ignore"):
            w = b * (-k + np.sqrt(np.where(disc >= 0.0, disc, np.nan)))
        u_quad = np.where(disc >= 0.0, w - rho * a, -np.inf)
        u_gap = 2.0 * free / dt
        u = np.minimum(u_quad, u_gap)
        return np.asarray(np.where(u >= 0.0, (u - v_ego) / dt, -np.inf))

    def fail_safe_gap(self, v_rear: ArrayLike, v_front: ArrayLike) -> FloatArray:
        """The gap [m] at which the rear vehicle, braking at ``fail_safe_brake`` from now,
        stops without contact behind a front vehicle that brakes at ``brake_max`` from now:
        ``[v_r^2 / (2 b_fs) - v_f^2 / (2 b_max)]_+`` (arrays broadcast)."""
        return safe_gaps(v_rear, v_front, 0.0, 0.0, self.fail_safe_brake, self.brake_max)

    def start_is_plausible(self, gap: ArrayLike, v_ego: ArrayLike, v_front: ArrayLike) -> Any:
        """Whether a vehicle ``gap`` [m] ahead in the ego's lane at ``v_front`` [m/s] leaves
        a scene's first state inside the theorem's reach for an ego at ``v_ego``: the gap
        is at least `fail_safe_gap`: braking at once, the ego could stop behind it even if
        it braked at ``brake_max``. (It may still start inside the RSS distance, where it
        owes the proper response.) A scene that starts otherwise may be doomed by its
        spawn, whatever anyone drives (docs/shield.md, section 7)."""
        return np.asarray(gap) >= self.fail_safe_gap(v_ego, v_front)

    def response_steps(self, dt: float) -> int:
        """Policy steps of ``dt`` [s] in the response time: the steps after a danger's
        onset that the rules leave to the vehicle behind before it owes ``brake_min``
        (`marl_ribppo.rss_monitor`, clause (b))."""
        return round(self.response_time / dt)

    def fail_safe(self) -> float:
        """The fail-safe manoeuvre's acceleration [m/s^2]: braking at ``fail_safe_brake``."""
        return -self.fail_safe_brake

    def needs_fail_safe(self, guard: Guard, unsafe_steps: int, dt: float) -> bool:
        """Whether the ego brakes by the fail-safe this step rather than follow its capped
        plan: a vehicle ahead has been inside the judge's distance for ``unsafe_steps``
        consecutive steps of ``dt`` [s] counting this one, more than the response time
        (the proper response, ``brake_min``, is owed), or no acceleration milder than the
        fail-safe keeps the next step safe (``guard.cap``). Within the response time a
        cap above the fail-safe restores the distance by the next step (against vehicles
        that hold their speed) at the gentler deceleration."""
        if guard.binding < 0:
            return False
        return unsafe_steps > self.response_steps(dt) or guard.cap <= self.fail_safe()


class Guard(NamedTuple):
    """What the safety model asks of the ego's acceleration this step (`invariant_guard`)."""

    cap: float
    """The largest acceleration [m/s^2] that keeps every vehicle ahead at the judge's RSS
    distance one step ahead (`SafetyModel.max_safe_acceleration`); inf with none ahead."""
    unsafe: bool
    """Whether some vehicle ahead is inside the RSS distance now: the ego owes the proper
    response, braking by at least ``brake_min``."""
    binding: int
    """Row of the vehicle that sets ``cap`` (-1 with none ahead)."""
    gap: float
    """Its bumper gap [m] (inf with none ahead)."""
    fail_safe_margin: float
    """The smallest margin [m] one step ahead if the ego brakes at ``fail_safe_brake``
    (no tolerance; inf with none ahead). From a safe state it is >= 0 (docs/shield.md,
    the theorem); < 0 there is a shield miss."""
    margin: float = math.inf
    """The smallest gap minus RSS distance [m] now over the vehicles ahead (< 0: the ego is
    inside the judge's distance; inf with none ahead)."""


def invariant_guard(
    state: TrafficState,
    lanes: tuple[int, ...],
    model: SafetyModel,
    dt: float,
    speed: float | None = None,
) -> Guard:
    """The safety model against every vehicle whose body is in one of ``lanes`` (the lanes
    the ego guards, `marl_ribppo.footprint.guarded_lanes`) with its centre at or ahead of
    the ego's: a wreck counts as standing, every other vehicle at its speed.

    The ego's speed is the larger of its speed along the road (``state.vx[0]``) and
    ``speed``, its speed along its heading (what the MPC tracks): while it changes lanes
    its longitudinal speed is the smaller, and it grows back to the other as the heading
    straightens, whatever the acceleration, so a cap computed from ``vx`` alone lets the
    next step's gap fall short (by up to 1 m at 20 m/s on `normal`)."""
    ahead = occupants(state, lanes) & (state.x >= state.x[0])
    ahead[0] = False
    rows = np.flatnonzero(ahead)
    if rows.size == 0:
        return Guard(math.inf, False, -1, math.inf, math.inf)
    hx, _ = state_extents(state)
    gap = state.x[rows] - hx[rows] - (state.x[0] + hx[0])
    v_front = np.where(state.crashed[rows], 0.0, state.vx[rows])
    v0 = float(state.vx[0]) if speed is None else max(float(state.vx[0]), float(speed))
    caps = model.max_safe_acceleration(gap, v0, v_front, dt)
    margins = gap - model.safe_gap(v0, v_front)
    unsafe = bool(np.any(margins < 0.0))
    k = int(np.argmin(caps))
    fail_safe = float(model.next_margin(gap, v0, v_front, model.fail_safe(), dt).min())
    return Guard(
        float(caps[k]), unsafe, int(rows[k]), float(gap[k]), fail_safe, float(margins.min())
    )


def _travel(v0: float, accel: float, dt: float) -> tuple[float, float]:
    """Distance [m] and final speed [m/s] after ``dt`` [s] at ``accel`` from ``v0 >= 0``,
    stopping at 0."""
    v_next = v0 + accel * dt
    if v_next >= 0.0:
        return 0.5 * (v0 + v_next) * dt, v_next
    return v0 * v0 / (2.0 * -accel), 0.0  # it stops within the step (accel < 0)


__all__ = [
    "Guard",
    "SafetyModel",
    "invariant_guard",
    "rss_safe_distance",
    "safe_gaps",
]
