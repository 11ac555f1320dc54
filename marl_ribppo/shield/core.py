"""The safety-assisted mechanism (paper Section VI): lane-change and lane-keeping checks.

Every policy step the ego proposes a meta-action; `SafetyShield.check` lets it through or
replaces it before it reaches the actuator.

Lane change (Section VI.A, Eqs. (10)-(16))
    The ego's path is the smooth cubic of docs/architecture.md, correction 1 (the paper's printed
    Eq. (10) has a typo): the lateral offset from where the ego is now to the centre of the
    target lane follows the smooth-step ``s(u) = 3 u^2 - 2 u^3``, ``u = t / T``, which is
    the corrected cubic ``y(x) = -w/2 + (3w/4)(x/x_r)^2 - (w/4)(x/x_r)^3`` rescaled from a
    full lane width ``w`` to the actual lateral distance, with zero lateral slope at both
    ends and the mid-point at ``x = x_r``. The ego keeps its speed ``v``, so the manoeuvre
    of duration ``T`` (`ShieldParams.duration`) covers ``2 x_r = v T`` metres. ``N``
    samples are taken evenly in time, ``t_i = i T / N`` for ``i = 1..N`` (the present,
    ``t = 0``, is the same whatever the ego decides and is left out), and every HDV of the
    risk set is predicted to the same times (constant velocity, or constant acceleration
    that stops at zero speed). ``R_total`` is Eq. (15): the sum over the samples and over
    the risk set of ``w_s R_s + w_d R_d``, with the fields of `marl_ribppo.risk`. The lane
    change passes when ``R_total <= R_safe`` (Eq. (16)).

Risk set
    The HDVs that `marl_ribppo.selection.select_surrounding` keeps for the ego where it is,
    plus, always, the nearest vehicles ahead of and behind the ego in the target lane (the
    paper's FV and RV of Fig. 7; the RV is the main threat and the selection rule may have
    dropped it when the ego's own lane is crowded).

Lane keeping (Section VI, whose sentence breaks off at "a fixed safety")
    The bumper-to-bumper gap to the nearest vehicle ahead must be at least the safe distance
    of `ShieldParams.safe_distance`: ``min_gap + time_headway * v`` (default), that plus
    the distance braking at ``closing_brake`` takes to shed the closing speed, or RSS's
    longitudinal safe distance. The gap is taken in the ego's lane and, while a lane change
    is under way (``target_lane`` given and different), in the lane it is heading for too.

Order of the checks and fallbacks
    * SLOWER is always allowed.
    * IDLE and FASTER are allowed when the lane-keeping gap holds; otherwise they become
      SLOWER (`ShieldReason.LANE_KEEPING_GAP`).
    * A lane change is checked in this order, the first failure giving the reason:
      OFF_ROAD (the target lane is left of lane 0 or right of the last lane), TARGET_GAP
      (at the end of the manoeuvre the ego would be closer than the lane-keeping distance
      to the vehicle now nearest ahead in the target lane), LANE_CHANGE_RISK
      (``R_total > R_safe``), TARGET_REAR_GAP (the vehicle now nearest behind in the target
      lane would have to brake harder than ``rear_brake`` to keep ``min_gap`` behind the
      ego, now or at the end; `ShieldParams.rear_margin`; with ``rear_check`` on, the
      default, an addition to the paper's checks, so it comes last). A vetoed lane change becomes IDLE, or SLOWER when IDLE would
      break the lane-keeping gap, so the returned action always passes its own check.
    ``R_total`` is computed for every on-road lane change, also one vetoed by TARGET_GAP,
    so that it can be logged.

Speed
    At these sizes (N = 10 samples, a handful of vehicles) the cost is the number of numpy
    calls, not the arithmetic. `SafetyShield._scan` evaluates both lane changes in one pass
    with the samples of the two stacked into (2N, n) arrays; the fields' longitudinal and
    lateral factors are formed with few calls; and the selection rule is evaluated fused
    with the neighbour searches rather than by calling `select_surrounding` (about 28 us
    by itself on the development machine, more than half of the 50 us budget). The fused
    rule makes the same comparisons on the same numbers, and the tests check its risk sets
    against `SafetyShield.risk_set` (the readable definition) on random scenes with exact
    ties. `marl_ribppo.shield.reference` is the plain per-sample, per-vehicle loop that the
    tests and ``marl-ribppo bench shield`` compare against.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError, check_bounds, param
from marl_ribppo.footprint import corridor_neighbours, guarded_lanes, state_extents
from marl_ribppo.risk.fields import RiskParams, dynamic_risk, static_risk
from marl_ribppo.safety import SafetyModel, rss_safe_distance
from marl_ribppo.selection import NO_VEHICLE, SelectionParams, select_surrounding
from marl_ribppo.state import TrafficState

_T = TypeVar("_T")

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PREDICTIONS = ("constant_velocity", "constant_acceleration")
LANE_KEEPING_RULES = ("invariant", "headway", "closing", "rss")
_INF = math.inf
_NAN = math.nan


class ShieldReason(StrEnum):
    """Why the shield decided as it did (string values, so they can go into infos)."""

    OK = "ok"
    """The proposed action passed every check."""
    OFF_ROAD = "off_road"
    """A lane change left of lane 0 or right of the last lane."""
    LANE_CHANGE_RISK = "lane_change_risk"
    """The lane change's cumulative risk R_total exceeds R_safe (Eq. (16))."""
    TARGET_GAP = "target_gap"
    """After the lane change the gap to the target lane's front vehicle would be too short."""
    TARGET_REAR_GAP = "target_rear_gap"
    """The target lane's rear vehicle would have to brake harder than ``rear_brake`` (or
    could not stop at all) behind the ego (`ShieldParams.rear_check`)."""
    BEYOND_LANE = "beyond_lane"
    """A vehicle in the lane beyond the target lane is alongside the ego during the
    manoeuvre, so that both could move into the target lane at once
    (`ShieldParams.beyond_check`)."""
    LANE_KEEPING_GAP = "lane_keeping_gap"
    """The gap to the front vehicle is below the safe distance: FASTER / IDLE become SLOWER."""


def smooth_step(u: ArrayLike) -> FloatArray:
    """``s(u) = 3 u^2 - 2 u^3``: the corrected lane-change cubic, normalised.

    ``s(0) = 0``, ``s(1) = 1``, ``s'(0) = s'(1) = 0``, ``s(1/2) = 1/2``. With
    ``u = x / (2 x_r)`` and a lateral distance ``w``, ``-w/2 + w s(u)`` is the corrected cubic
    ``y(x) = -w/2 + (3w/4)(x/x_r)^2 - (w/4)(x/x_r)^3``. Not clipped outside [0, 1].
    """
    u = np.asarray(u, dtype=np.float64)
    return np.asarray((3.0 - 2.0 * u) * u * u)


@dataclass(frozen=True)
class ShieldParams:
    """Parameters of the safety-assisted mechanism (Section VI); see ``docs/shield.md``.

    The lane change is parametrised by its duration ``T``, not by the paper's length
    ``x_r``: the lane controller that moves the ego (highway-env's) changes lane in a
    nearly fixed time whatever the speed, so a fixed ``T`` matches it at every speed, and
    the path is defined even at standstill. The paper's ``x_r`` follows as
    ``x_r = T v / 2`` (`ShieldParams.x_r`); the default 1.05 s gives 13.1 m at 25 m/s.

    ``R_total`` is a sum over ``n_samples`` points, so ``r_safe`` scales with it: keep
    ``r_safe / n_samples`` (the mean hybrid risk per sample allowed) when changing one.

    The fallbacks are fixed, not parameters: a vetoed lane change becomes IDLE, or SLOWER
    when IDLE would break the lane-keeping distance; a lane-keeping violation turns FASTER
    and IDLE into SLOWER; SLOWER is always allowed.
    """

    duration: float = param(1.05, lo=0.0, lo_open=True, hi=10.0, unit="s")
    """Duration T of a lane change [s]: the cubic spans 2 x_r = T v at the ego's speed v."""
    n_samples: int = param(10, lo=1, hi=1000)
    """Number N of sample points along the lane change (Eq. (15))."""
    prediction: str = param("constant_velocity", choices=PREDICTIONS)
    """How HDVs are predicted: constant velocity, or constant acceleration (TrafficState.ax)."""
    r_safe: float = param(2.5, lo=0.0, unit="risk", allow_inf=True)
    """Threshold R_safe of Eq. (16) on R_total (inf disables the risk check)."""
    risk: RiskParams = param(default_factory=RiskParams)
    """The risk fields (weights w_s and w_d included) summed in Eq. (15)."""
    selection: SelectionParams = param(default_factory=SelectionParams)
    """Which HDVs count for the ego (Section VII), the base of the risk set."""
    lane_keeping: str = param("invariant", choices=LANE_KEEPING_RULES)
    """Safe distance rule: "invariant" (the safety model of `marl_ribppo.safety`, the
    judge's RSS distance one step ahead against every vehicle in the guarded lanes; the
    default), "headway" (min_gap + time_headway v), "closing" (headway plus the distance to
    shed the closing speed at ``closing_brake``) or "rss" (this class's rss_* numbers)."""
    step: float = param(0.5, lo=0.0, lo_open=True, hi=10.0, unit="s")
    """The policy period [s]: how far ahead the invariant rule looks (the scenario sets it)."""
    model: SafetyModel = param(default_factory=SafetyModel)
    """The safety model of the invariant rule (its RSS numbers are the judge's)."""
    min_gap: float = param(5.0, lo=0.0, hi=1000.0, unit="m")
    """Headway rule: bumper-to-bumper gap required at standstill [m]."""
    time_headway: float = param(1.0, lo=0.0, hi=10.0, unit="s")
    """Headway rule: extra gap per m/s of ego speed [s]."""
    closing_brake: float = param(2.0, lo=0.0, lo_open=True, hi=20.0, unit="m/s^2")
    """Closing rule: the braking the ego is assumed to apply to match a slower front
    vehicle's speed [m/s^2] (SLOWER stepping from the speed brakes at about 2 m/s^2)."""
    response_time: float = param(1.0, lo=0.0, hi=10.0, unit="s")
    """RSS rule: response time rho [s] (not the static field's exponent rho)."""
    rss_accel_max: float = param(3.5, lo=0.0, hi=20.0, unit="m/s^2")
    """RSS rule: largest acceleration of the rear car during the response time [m/s^2]."""
    rss_brake_min: float = param(4.0, lo=0.0, lo_open=True, hi=20.0, unit="m/s^2")
    """RSS rule: smallest braking the rear car applies after the response time [m/s^2]."""
    rss_brake_max: float = param(8.0, lo=0.0, lo_open=True, hi=20.0, unit="m/s^2")
    """RSS rule: largest braking the front car may apply [m/s^2]."""
    rear_check: bool = param(True)
    """Check the target lane's rear vehicle too (`rear_margin`; not in the paper, whose
    rear vehicle counts through the risk field alone)."""
    rear_brake: float = param(4.0, lo=0.0, lo_open=True, hi=20.0, unit="m/s^2")
    """Rear check: the hardest braking a lane change may demand of the target lane's rear
    vehicle [m/s^2] (MOBIL's safe deceleration b_safe)."""
    beyond_check: bool = param(True)
    """Check the lane beyond the target lane too: its nearest vehicles ahead and behind
    must stay at least ``min_gap`` clear of the ego along the road, from now to the end
    of the manoeuvre (not in the paper)."""

    def __post_init__(self) -> None:
        check_bounds(self, "ShieldParams")
        if self.rss_brake_max < self.rss_brake_min:
            raise ConfigError(
                f"ShieldParams.rss_brake_max: must be >= rss_brake_min ({self.rss_brake_min}), "
                f"got {self.rss_brake_max}"
            )

    def rear_margin(self, gap_now: float, gap_end: float, v_ego: float, v_rear: float) -> float:
        """The rear check's margin [m], >= 0 when the lane change passes it.

        Invariant rule: ``min(g_now - d(v_r, v), g_end - a_h T^2 / 2 - d(v_r + a_h T, v)) -
        tolerance`` with ``d`` the judge's RSS distance (`marl_ribppo.safety`), the rear
        vehicle behind the ego, and ``a_h`` the model's bound on an HDV's acceleration: the
        ego enters the lane at the RSS distance ahead of the rear vehicle however it
        accelerates within the assumptions. Other rules: ``min(gap_now, gap_end) - min_gap -
        c^2 / (2 rear_brake)``, with the gaps between the bodies now and at the end of the
        manoeuvre, and ``c = max(v_rear - v_ego, 0)`` the speed the rear vehicle closes at:
        it can brake at ``rear_brake`` from its closing speed to the ego's and still keep
        ``min_gap``. ``inf`` with the check off.
        """
        if not self.rear_check:
            return _INF
        if self.lane_keeping == "invariant":
            return self.invariant_rear_margin(gap_now, gap_end, v_ego, v_rear)
        closing = v_rear - v_ego if v_rear > v_ego else 0.0
        gap = gap_now if gap_now < gap_end else gap_end
        return gap - self.min_gap - closing * closing / (2.0 * self.rear_brake)

    def invariant_rear_margin(
        self, gap_now: ArrayLike, gap_end: ArrayLike, v_ego: float, v_rear: ArrayLike
    ) -> float:
        """The invariant rule's rear margin [m] (`rear_margin`), the smallest over rear
        vehicles given as arrays: the judge's distance behind the ego now, and at the end
        with each rear vehicle accelerating at the model's HDV bound all the way."""
        m, t = self.model, self.duration
        v_r = np.asarray(v_rear, dtype=np.float64)
        now = np.asarray(gap_now) - m.safe_gap(v_r, v_ego)
        late = v_r + m.hdv_accel_max * t
        end = np.asarray(gap_end) - 0.5 * m.hdv_accel_max * t * t - m.safe_gap(late, v_ego)
        return float(np.minimum(now, end).min()) - m.tolerance

    def x_r(self, speed: float) -> float:
        """The paper's x_r [m] at ego speed ``speed`` [m/s]: half the manoeuvre's length."""
        return 0.5 * self.duration * max(float(speed), 0.0)

    def safe_distance(self, v_ego: float, v_front: float) -> float:
        """Bumper-to-bumper distance [m] the ego must keep to a front vehicle.

        "headway": ``min_gap + time_headway * v_ego`` (``v_front`` unused); "closing":
        that plus ``c^2 / (2 closing_brake)`` with ``c = max(v_ego - v_front, 0)``, the gap
        the ego closes while it brakes at ``closing_brake`` to the front vehicle's speed
        (held constant); "rss": `rss_safe_distance` with the ego as the rear car.
        """
        if self.lane_keeping == "invariant":
            return float(self.model.safe_gap(v_ego, v_front)) + self.model.tolerance
        if self.lane_keeping == "headway":
            return self.min_gap + self.time_headway * v_ego
        if self.lane_keeping == "closing":
            closing = v_ego - v_front if v_ego > v_front else 0.0
            return (
                self.min_gap
                + self.time_headway * v_ego
                + closing * closing / (2.0 * self.closing_brake)
            )
        return rss_safe_distance(
            v_ego,
            v_front,
            self.response_time,
            self.rss_accel_max,
            self.rss_brake_min,
            self.rss_brake_max,
        )


@dataclass(frozen=True, slots=True)
class ShieldDecision:
    """What the shield did with one proposed action."""

    action: Action
    """The action to execute: the proposed one if it passed, else the fallback."""
    allowed: bool
    """Whether the proposed action passed every check."""
    reason: ShieldReason
    """The first check the proposed action failed, or OK."""
    risk: float
    """R_total of Eq. (15) for an on-road lane change; NaN for other actions and OFF_ROAD."""
    gap_margin: float
    """Relevant gap minus required distance [m], >= 0 when safe, inf with nothing ahead.

    For an on-road lane change: the target lane's gap at the end of the manoeuvre (its
    rear-vehicle margin when TARGET_REAR_GAP vetoed it); for the other actions and
    OFF_ROAD: the lane-keeping gap now.
    """


class LaneChangeProfile(NamedTuple):
    """The lane change's risk sample by sample (for plots and explanations)."""

    t: FloatArray
    """Sample times t_i [s], shape (N,)."""
    x: FloatArray
    """Ego position x(t_i) [m], shape (N,)."""
    y: FloatArray
    """Ego position y(t_i) [m], shape (N,)."""
    static: FloatArray
    """sum over the risk set of w_s R_s(t_i), shape (N,)."""
    dynamic: FloatArray
    """sum over the risk set of w_d R_d(t_i), shape (N,)."""
    total: FloatArray
    """static + dynamic, shape (N,)."""
    cumulative: FloatArray
    """Running sum of total; its last entry is R_total, shape (N,)."""
    risk_set: IntArray
    """Rows of the HDVs summed over."""


class _Scan(NamedTuple):
    """What one pass over the vehicles finds (Python scalars, for cheap decision logic)."""

    lk_margin: float
    """Lane-keeping margin [m]."""
    risk: list[float]
    """R_total of the lane change to base - 1 and base + 1."""
    target_margin: list[float]
    """Target-lane gap margin at the end of each lane change [m]."""
    rear_margin: list[float]
    """The target lane's rear-vehicle margin of each lane change [m] (`rear_margin`)."""
    beyond_margin: list[float]
    """The lane beyond's margin of each lane change [m] (`ShieldParams.beyond_check`)."""
    on_road: tuple[bool, bool]
    weights: FloatArray
    """Risk sets as 0 / 1 per vehicle, shape (2N, n): rows :N left, N: right."""


class SafetyShield:
    """The safety-assisted mechanism of Section VI for the ego (row 0 of a `TrafficState`).

    ``target_lane`` (keyword of `check`, `mask` and the lane-change methods) is the lane
    the ego's lane controller is heading for; it differs from ``state.lane[0]`` while a
    lane change is under way. A lane change moves it by one (as the env does), and the
    lane-keeping gap is then checked in both lanes. Without it the ego is taken to be
    keeping its lane ``state.lane[0]``. Every lane the ego's body reaches into is checked
    too (`marl_ribppo.footprint.guarded_lanes`): a straddling ego still guards the lane it
    is leaving.
    """

    def __init__(self, params: ShieldParams | None = None) -> None:
        self.params = ShieldParams() if params is None else params
        p = self.params
        u = np.arange(1, p.n_samples + 1, dtype=np.float64) / p.n_samples
        self._t = u * p.duration  # t_i = i T / N
        self._t.setflags(write=False)
        # Both lane changes are evaluated together: their samples are stacked, left first.
        self._t_col = np.concatenate((self._t, self._t))[:, None]  # (2N, 1)
        # Smooth-step of the corrected cubic: s(0) = 0, s(1) = 1, s'(0) = s'(1) = 0.
        self._step = smooth_step(u)
        self._step.setflags(write=False)
        self._one_minus_step_col = np.concatenate((1.0 - self._step, 1.0 - self._step))[:, None]
        self._layouts: dict[tuple[int, int, tuple[int, ...], int, float], _Layout] = {}
        # The last scan and lane-keeping margin with what they were computed from: an env
        # asks for the action mask of a state and then checks the action taken in it, and
        # a verifier checks it again. A `TrafficState` is frozen with read-only arrays, so
        # the same object (with the same parameters and target lane) gives the same numbers.
        self._last: dict[str, tuple[TrafficState, ShieldParams, int | None, Any]] = {}

    def __repr__(self) -> str:
        return f"SafetyShield({self.params!r})"

    # ------------------------------------------------------------------ public API

    def check(
        self, state: TrafficState, action: Action | int, *, target_lane: int | None = None
    ) -> ShieldDecision:
        """Check the ego's proposed meta-action; see the module docstring for the rules.

        Raises ``TypeError`` when ``state`` is not a `TrafficState` and ``ValueError`` for an
        unknown action or a target lane off the road. A state whose numbers are not finite
        (altered after its validation) fails closed: every check it touches vetoes.
        """
        _check_call("SafetyShield.check", state, target_lane)
        a = Action.parse(action)
        if a is not Action.LANE_LEFT and a is not Action.LANE_RIGHT:
            lk = self._lane_keeping_margin(state, target_lane)
            if a is Action.SLOWER or lk >= 0.0:
                return ShieldDecision(a, True, ShieldReason.OK, _NAN, lk)
            return ShieldDecision(Action.SLOWER, False, ShieldReason.LANE_KEEPING_GAP, _NAN, lk)
        scan = self._scan(state, target_lane)
        return self._lane_change_decision(scan, a)

    def mask(self, state: TrafficState, *, target_lane: int | None = None) -> NDArray[np.bool_]:
        """Which of the five actions pass, shape (5,), indexed by `Action` value.

        ``mask(state)[a] == check(state, a).allowed`` for every action: both read the same
        scan, which evaluates the two lane changes together.
        """
        _check_call("SafetyShield.mask", state, target_lane)
        scan = self._scan(state, target_lane)
        lk_ok = scan.lk_margin >= 0.0
        out = np.empty(5, dtype=bool)
        out[Action.IDLE] = lk_ok
        out[Action.FASTER] = lk_ok
        out[Action.SLOWER] = True
        out[Action.LANE_LEFT] = self._lane_change_ok(scan, 0)
        out[Action.LANE_RIGHT] = self._lane_change_ok(scan, 1)
        return out

    def decide(
        self, state: TrafficState, *, target_lane: int | None = None
    ) -> tuple[ShieldDecision, ...]:
        """`check` of all five actions from one scan, indexed by `Action` value."""
        _check_call("SafetyShield.decide", state, target_lane)
        scan = self._scan(state, target_lane)
        lk = scan.lk_margin
        keep_ok = lk >= 0.0
        keep = ShieldDecision(Action.IDLE, True, ShieldReason.OK, _NAN, lk)
        veto = ShieldDecision(Action.SLOWER, False, ShieldReason.LANE_KEEPING_GAP, _NAN, lk)
        return (
            self._lane_change_decision(scan, Action.LANE_LEFT),
            keep if keep_ok else veto,
            self._lane_change_decision(scan, Action.LANE_RIGHT),
            ShieldDecision(Action.FASTER, True, ShieldReason.OK, _NAN, lk) if keep_ok else veto,
            ShieldDecision(Action.SLOWER, True, ShieldReason.OK, _NAN, lk),
        )

    def lane_change_risk(
        self, state: TrafficState, direction: int, *, target_lane: int | None = None
    ) -> float:
        """R_total of Eq. (15) for a lane change left (-1) or right (+1); NaN off the road."""
        k = _direction_index(direction)
        scan = self._scan(state, target_lane)
        return scan.risk[k] if scan.on_road[k] else _NAN

    def lane_change_trajectory(
        self, state: TrafficState, direction: int, *, target_lane: int | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The ego's N samples ``(t, x, y)`` [s, m, m] of a lane change left (-1) or right (+1).

        The lateral offset runs from the ego's current ``y`` to the target lane's centre
        along the smooth-step (zero lateral slope at both ends); ``x = x_0 + v t``. Defined
        off the road too (the "centre" of the missing lane), for pictures.
        """
        _direction_index(direction)
        base = int(state.lane[0]) if target_lane is None else int(target_lane)
        x0, y0, v0 = float(state.x[0]), float(state.y[0]), float(state.vx[0])
        y_end = (base + direction) * state.lane_width
        t = self._t.copy()
        return t, x0 + v0 * t, y0 + (y_end - y0) * self._step

    def risk_set(self, state: TrafficState, lane: int) -> IntArray:
        """Rows (sorted) of the HDVs summed over for a lane change into ``lane``.

        The HDVs `select_surrounding` keeps, plus the nearest vehicles ahead of and behind
        the ego in ``lane`` (`neighbours`). This is the readable definition; the checks use
        a fused equivalent.
        """
        kept = set(select_surrounding(state, self.params.selection).tolist())
        kept.update(i for i in corridor_neighbours(state, int(lane), 0) if i != NO_VEHICLE)
        return np.array(sorted(kept), dtype=np.int64)

    def lane_change_profile(
        self, state: TrafficState, direction: int, *, target_lane: int | None = None
    ) -> LaneChangeProfile:
        """Static, dynamic and total risk sample by sample, with the `marl_ribppo.risk` fields.

        Its ``cumulative[-1]`` equals `lane_change_risk` (up to rounding).
        """
        base = int(state.lane[0]) if target_lane is None else int(target_lane)
        t, ex, ey = self.lane_change_trajectory(state, direction, target_lane=target_lane)
        rows = self.risk_set(state, base + direction)
        hx, hy, hv = self.predict(state, rows)
        dx = ex[:, None] - hx
        dy = ey[:, None] - hy
        dv = hv - float(state.vx[0])
        r = self.params.risk
        static = (r.w_s * static_risk(dx, dy, r)).sum(axis=1)
        dynamic = (r.w_d * dynamic_risk(dx, dy, dv, r)).sum(axis=1)
        total = static + dynamic
        return LaneChangeProfile(t, ex, ey, static, dynamic, total, np.cumsum(total), rows)

    def predict(
        self, state: TrafficState, rows: IntArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted ``(x, y, vx)`` of vehicles ``rows`` (default: all) at the sample times.

        Each array has shape (N, len(rows)). Constant velocity: ``x + vx t``, ``y + vy t``.
        Constant acceleration: ``x + vx t + ax t^2 / 2`` until the speed reaches zero, then
        standing still; ``y + vy t``.
        """
        idx = np.arange(state.n_vehicles) if rows is None else np.asarray(rows, dtype=np.int64)
        t = self._t[:, None]
        x, y, vx, vy = state.x[idx], state.y[idx], state.vx[idx], state.vy[idx]
        if self.params.prediction == "constant_velocity":
            return x + vx * t, y + vy * t, np.broadcast_to(vx, (t.shape[0], idx.shape[0])).copy()
        ax = state.ax[idx]
        tt = np.minimum(t, _stop_times(vx, ax))
        return x + (vx + 0.5 * ax * tt) * tt, y + vy * t, vx + ax * tt

    # ------------------------------------------------------------------ decisions

    def _lane_change_ok(self, scan: _Scan, k: int) -> bool:
        # Written so that a NaN risk or margin (a state whose numbers are not finite) fails.
        return (
            scan.on_road[k]
            and scan.target_margin[k] >= 0.0
            and scan.rear_margin[k] >= 0.0
            and scan.beyond_margin[k] >= 0.0
            and scan.risk[k] <= self.params.r_safe
        )

    def _lane_change_decision(self, scan: _Scan, a: Action) -> ShieldDecision:
        k = 0 if a is Action.LANE_LEFT else 1
        fallback = Action.IDLE if scan.lk_margin >= 0.0 else Action.SLOWER
        if not scan.on_road[k]:
            return ShieldDecision(fallback, False, ShieldReason.OFF_ROAD, _NAN, scan.lk_margin)
        risk, margin = scan.risk[k], scan.target_margin[k]
        # "not >=" and "not <=" so that NaN (a state whose numbers are not finite) fails closed.
        if not margin >= 0.0:
            return ShieldDecision(fallback, False, ShieldReason.TARGET_GAP, risk, margin)
        if not risk <= self.params.r_safe:
            return ShieldDecision(fallback, False, ShieldReason.LANE_CHANGE_RISK, risk, margin)
        rear = scan.rear_margin[k]
        if not rear >= 0.0:
            return ShieldDecision(fallback, False, ShieldReason.TARGET_REAR_GAP, risk, rear)
        beyond = scan.beyond_margin[k]
        if not beyond >= 0.0:
            return ShieldDecision(fallback, False, ShieldReason.BEYOND_LANE, risk, beyond)
        return ShieldDecision(a, True, ShieldReason.OK, risk, margin)

    # ------------------------------------------------------------------ the fused pass

    def _layout(self, state: TrafficState, target_lane: int | None) -> _Layout:
        """Which lane rows the pass scans, cached per (ego lane, base lane, road)."""
        ego_lane = int(state.lane[0])
        base = ego_lane if target_lane is None else int(target_lane)
        keep = guarded_lanes(state, base)
        key = (ego_lane, base, keep, state.lane_count, state.lane_width)
        layout = self._layouts.get(key)
        if layout is None:
            if len(self._layouts) > 256:  # odd target lanes from a caller: stay bounded
                self._layouts.clear()
            layout = _make_layout(
                ego_lane, base, state.lane_count, state.lane_width, self._step, keep
            )
            self._layouts[key] = layout
        return layout

    def _lane_keeping_margin(self, state: TrafficState, target_lane: int | None) -> float:
        """Smallest front-gap margin over the ego's lane (and the lane it heads for)."""
        return self._remembered("keeping", state, target_lane, self._compute_keeping_margin)

    def _compute_keeping_margin(self, state: TrafficState, target_lane: int | None) -> float:
        layout = self._layout(state, target_lane)
        rel = state.x - state.x[0]
        rel[0] = _NAN  # NaN fails every comparison: the ego is nobody's neighbour
        hx, hy = state_extents(state)
        # The same occupancy and key as `_nearest_bodies`' front rows, so the same vehicles.
        inside = (state.y + hy > layout.keep_low) & (state.y - hy < layout.keep_high)
        if self.params.lane_keeping == "invariant":
            return self._invariant_keeping(state, inside.any(axis=0) & (rel >= 0.0), rel, hx)
        key = np.where(inside & (rel >= 0.0), rel - hx, _INF)
        fronts = [i if i else NO_VEHICLE for i in key.argmin(axis=1).tolist()]
        return self._keeping_margin(fronts, rel.tolist(), state.vx.tolist(), hx.tolist())

    def _invariant_keeping(
        self, state: TrafficState, ahead: NDArray[np.bool_], rel: FloatArray, hx: FloatArray
    ) -> float:
        """The invariant rule's lane-keeping margin [m]: over every vehicle ahead whose body
        is in a guarded lane (``ahead``), the judge's RSS margin one step ahead if the ego
        holds its speed and the other its own (a wreck standing), less the tolerance."""
        if not ahead.any():
            return _INF
        m = self.params.model
        gap = rel[ahead] - hx[ahead] - float(hx[0])
        v_front = np.where(state.crashed[ahead], 0.0, state.vx[ahead])
        margins = m.next_margin(gap, float(state.vx[0]), v_front, 0.0, self.params.step)
        return float(margins.min()) - m.tolerance

    def _keeping_margin(
        self, fronts: list[int], rel: list[float], vx: list[float], hx: list[float]
    ) -> float:
        margin = _INF
        for f in fronts:
            if f == NO_VEHICLE:
                continue
            gap = rel[f] - hx[f] - hx[0]  # between the bodies along the road
            margin = min(margin, gap - self.params.safe_distance(vx[0], vx[f]))
        return margin

    def _scan(self, state: TrafficState, target_lane: int | None) -> _Scan:
        """One pass: neighbours, the selection rule, both lane changes' R_total and gaps
        (the last one again when asked for the same state; read it, never change it)."""
        return self._remembered("scan", state, target_lane, self._compute_scan)

    def _remembered(
        self,
        kind: str,
        state: TrafficState,
        target_lane: int | None,
        compute: Callable[[TrafficState, int | None], _T],
    ) -> _T:
        """``compute(state, target_lane)``, or its last result of this ``kind`` when that
        was for the same state object, parameters and target lane."""
        last = self._last.get(kind)
        if last is not None and last[0] is state and last[1] is self.params:
            if last[2] == target_lane:
                return cast(_T, last[3])
        value = compute(state, target_lane)
        self._last[kind] = (state, self.params, target_lane, value)
        return value

    def _compute_scan(self, state: TrafficState, target_lane: int | None) -> _Scan:
        p = self.params
        layout = self._layout(state, target_lane)
        x0 = float(state.x[0])
        rel = state.x - x0  # x_HDV - x_AV
        rel[0] = _NAN  # NaN fails every comparison: the ego is nobody's neighbour
        # Lane labels for the paper's selection rule; bodies (the lanes a vehicle occupies,
        # `marl_ribppo.footprint`) for lane keeping and the target lane's neighbours.
        lane_rows = state.lane == layout.lane_col  # (L, n)
        fronts, rears = _nearest(rel, lane_rows)
        hx, hy = state_extents(state)
        body_rows = (state.y + hy > layout.band_low) & (state.y - hy < layout.band_high)
        bfronts, brears = _nearest_bodies(rel, hx, body_rows)
        rel[0] = 0.0
        # Scalars as Python floats: cheaper to index than numpy arrays.
        rel_l = rel.tolist()
        vx_l = state.vx.tolist()
        len_l = state.length.tolist()
        hx_l = hx.tolist()
        v0, l0 = vx_l[0], len_l[0]
        invariant = p.lane_keeping == "invariant"
        if invariant:
            keep_ahead = body_rows[list(layout.keep_rows)].any(axis=0) & (rel >= 0.0)
            keep_ahead[0] = False
            lk_margin = self._invariant_keeping(state, keep_ahead, rel, hx)
        else:
            lk_margin = self._keeping_margin(
                [bfronts[k] for k in layout.keep_rows], rel_l, vx_l, hx_l
            )

        # The selection rule of `select_surrounding`, on the same numbers: the own lane's
        # front and rear always count; the adjacent lanes depending on their combined gap.
        # The risk sets go into `weights`, 0 / 1 per vehicle, one row per sample: rows
        # 0..N-1 hold the left lane change, rows N..2N-1 the right one.
        n_t = p.n_samples
        weights = np.zeros((2 * n_t, rel.shape[0]))
        common = []  # rows kept for both directions
        combined = 0.0
        for idx in (fronts[0], rears[0]):
            if idx == NO_VEHICLE:
                combined = _INF
            else:
                common.append(idx)
                gap = abs(rel_l[idx]) - 0.5 * (len_l[idx] + l0)
                combined += gap if gap > 0.0 else 0.0
        if layout.adjacent:
            abs_rel = np.abs(rel)
            long_gap = abs_rel - 0.5 * (state.length + l0)  # gap before clipping at 0
            if combined > p.selection.gap_threshold:
                w_half = 0.5 * state.width
                low, high = layout.band
                # gap <= range is long_gap <= range, since range >= 0.
                near = (long_gap <= p.selection.longitudinal_range) | (
                    (state.y + w_half > low) & (state.y - w_half < high)
                )
                adjacent = layout.adjacent
                in_adj = lane_rows[adjacent[0]]
                if len(adjacent) == 2:
                    in_adj = in_adj | lane_rows[adjacent[1]]
                weights[:] = in_adj & near  # (broadcast write: cheaper than a masked one)
            else:
                # The nearest by gap, ties by centre distance, then by row (the order of
                # select_surrounding's stable lexsort). Row 0 (the ego, never in an
                # adjacent lane) comes out only for an empty lane.
                in_adj = lane_rows[layout.adjacent]  # (A, n)
                g = np.where(in_adj, np.maximum(long_gap, 0.0), _INF)
                tie = np.where(in_adj & (g == g.min(axis=1, keepdims=True)), abs_rel, _INF)
                common.extend(idx for idx in tie.argmin(axis=1).tolist() if idx)
        for idx in common:  # a few scalar-column writes beat one fancy-index write here
            weights[:, idx] = 1.0
        left, right = layout.target_rows
        for idx in (bfronts[left], brears[left]):
            if idx != NO_VEHICLE:
                weights[:n_t, idx] = 1.0
        for idx in (bfronts[right], brears[right]):
            if idx != NO_VEHICLE:
                weights[n_t:, idx] = 1.0

        # Predicted offsets at the sample times, from rel only (so shifts cancel exactly).
        t = self._t_col  # (2N, 1): the sample times, twice
        v0 = v0 + 0.0  # no -0.0, so that v0 - v is +0.0 at equal speeds
        if p.prediction == "constant_velocity":
            v_hdv = state.vx
            dvn = v0 - v_hdv  # vx_AV - vx_HDV, shape (n,)
            dx = dvn * t - rel  # (2N, n): x_AV(t) - x_HDV(t)
        else:
            vx, ax = state.vx, state.ax
            tt = np.minimum(t, _stop_times(vx, ax))
            dx = v0 * t - (rel + (vx + 0.5 * ax * tt) * tt)
            v_hdv = vx + ax * tt  # (2N, n)
            dvn = v0 - v_hdv
        totals = self._risk_totals(state, dx, dvn, weights, layout.lat_end)

        # Target gaps at the end of the manoeuvre (t = T: sample row N - 1 of each half).
        margins = [_INF, _INF]
        rear_margins = [_INF, _INF]
        for k, row in enumerate(layout.target_rows):
            if not layout.on_road[k]:
                continue
            end = k * n_t + n_t - 1
            if invariant:
                margins[k], rear_margins[k] = self._invariant_target(
                    state,
                    body_rows[row],
                    rel,
                    hx,
                    dx[end],
                    v_hdv if v_hdv.ndim == 1 else v_hdv[end],
                )
                continue
            f = bfronts[row]
            if f != NO_VEHICLE:
                gap_end = -float(dx[end, f]) - hx_l[f] - hx_l[0]
                v_front = vx_l[f] if v_hdv.ndim == 1 else float(v_hdv[end, f])
                margins[k] = gap_end - p.safe_distance(v0, v_front)
            r = brears[row]
            if r != NO_VEHICLE and p.rear_check:
                gap_now = -rel_l[r] - hx_l[r] - hx_l[0]
                gap_end = float(dx[end, r]) - hx_l[r] - hx_l[0]
                v_rear = vx_l[r] if v_hdv.ndim == 1 else float(v_hdv[end, r])
                rear_margins[k] = p.rear_margin(gap_now, gap_end, v0, v_rear)
        beyond_margins = [_INF, _INF]
        if p.beyond_check:
            for k, far in enumerate(layout.beyond_rows):
                if far is None or not layout.on_road[k]:
                    continue
                half = dx[k * n_t : (k + 1) * n_t]
                for c in (bfronts[far], brears[far]):
                    if c == NO_VEHICLE:
                        continue
                    # |x_AV - x_c| over the samples and now, minus both half-lengths.
                    apart = min(float(np.abs(half[:, c]).min()), abs(rel_l[c]))
                    margin = apart - hx_l[c] - hx_l[0] - p.min_gap
                    beyond_margins[k] = min(beyond_margins[k], margin)
        return _Scan(
            lk_margin, totals, margins, rear_margins, beyond_margins, layout.on_road, weights
        )

    def _invariant_target(
        self,
        state: TrafficState,
        in_lane: NDArray[np.bool_],
        rel: FloatArray,
        hx: FloatArray,
        dx_end: FloatArray,
        v_end: FloatArray,
    ) -> tuple[float, float]:
        """The invariant rule's target-lane margins [m] of one lane change: against every
        vehicle whose body is in the target lane (``in_lane``), ahead (the RSS gap now and at
        the manoeuvre's end, `ShieldParams.safe_distance`) and behind
        (`ShieldParams.rear_margin`).
        ``dx_end`` is ``x_AV - x_HDV`` at the end, ``v_end`` the HDVs' speeds then."""
        p = self.params
        m = p.model
        v0 = float(state.vx[0])
        reach = hx + float(hx[0])
        front_margin = rear_margin = _INF
        rows = np.flatnonzero(in_lane)
        rows = rows[rows != 0]
        ahead = rows[rel[rows] >= 0.0]
        if ahead.size:
            # Now and at the manoeuvre's end: the ego enters the lane at the RSS distance.
            crashed = state.crashed[ahead]
            v_now = np.where(crashed, 0.0, state.vx[ahead])
            v_front = np.where(crashed, 0.0, v_end[ahead])
            now = rel[ahead] - reach[ahead] - m.safe_gap(v0, v_now)
            end = -dx_end[ahead] - reach[ahead] - m.safe_gap(v0, v_front)
            front_margin = float(np.minimum(now, end).min()) - m.tolerance
        behind = rows[rel[rows] < 0.0]
        if p.rear_check and behind.size:  # every vehicle behind at once
            rear_margin = p.invariant_rear_margin(
                -rel[behind] - reach[behind], dx_end[behind] - reach[behind], v0, v_end[behind]
            )
        return front_margin, rear_margin

    def _risk_totals(
        self,
        state: TrafficState,
        dx: FloatArray,
        dvn: FloatArray,
        weights: FloatArray,
        lat_end: FloatArray,
    ) -> list[float]:
        """Eq. (15) for both directions: the sum over samples and over the weighted vehicles.

        Rows 0..N-1 of every (2N, n) array are the left lane change's samples, rows
        N..2N-1 the right one's. ``dx`` is ``x_AV(t_i) - x_HDV(t_i)``, ``dvn`` (n,) or
        (2N, n) is ``vx_AV - vx_HDV`` (so ``dv = -dvn``), ``weights`` the risk sets and
        ``lat_end`` (2N, 1) the target lane's centre times s(u_i). The layout avoids 3-D
        broadcasting, which costs more than the arithmetic at these sizes.
        """
        r = self.params.risk
        y0 = float(state.y[0])
        # y_AV(t) = y0 (1 - s) + y_target s, and dy = y_AV(t) - y_HDV(t).
        dy = (y0 * self._one_minus_step_col + lat_end) - (state.y + state.vy * self._t_col)
        dx2 = dx * dx
        xi_v = r.xi_v0 + r.k_v * np.abs(dvn)
        # -v_rel: +1 unless the HDV is strictly faster (dvn < 0); dvn is never -0.0.
        minus_v_rel = np.copysign(1.0, dvn)
        c_static = r.w_s * r.eps_obs
        c_dynamic = r.w_d * r.eps_hdv
        sl = r.sigma * r.vehicle_length
        # The sigmoid of Eq. (2) as exp(-log(1 + e^z')), z' = sigma l - v_rel dx: no overflow.
        if r.rho == r.lam == 1.0 and c_static > 0.0 and c_dynamic > 0.0:
            # Gaussian fields (the defaults), with the fewest array operations: the weight
            # ratio, L = log(c_d / c_s), joins the log-sigmoid, because
            # (c_d / c_s) exp(-log(1 + e^z')) = exp(-logaddexp(-L, z' - L)).
            log_ratio = math.log(c_dynamic / c_static)
            long = np.exp(dx2 * (-1.0 / (r.xi_x * r.xi_x))) + np.exp(
                dx2 * (-1.0 / (xi_v * xi_v))
                - np.logaddexp(-log_ratio, dx * minus_v_rel + (sl - log_ratio))
            )
            field = np.exp(dy * dy * (-1.0 / (r.xi_y * r.xi_y))) * long * weights
            totals = np.add.reduce(field.reshape(2, -1), axis=1).tolist()
            return [c_static * v for v in totals]
        # Any exponents and weights: the two fields apart.
        q_lat = dy * dy * (1.0 / (r.xi_y * r.xi_y))
        static = c_static * np.exp(-((dx2 * (1.0 / (r.xi_x * r.xi_x))) ** r.rho) - q_lat**r.rho)
        dynamic = c_dynamic * np.exp(
            -((dx2 / (xi_v * xi_v)) ** r.lam)
            - q_lat**r.lam
            - np.logaddexp(0.0, dx * minus_v_rel + sl)
        )
        field = (static + dynamic) * weights
        return list(np.add.reduce(field.reshape(2, -1), axis=1).tolist())


class _Layout(NamedTuple):
    """The lane rows a pass scans and what each is for (depends on lanes only)."""

    lane_col: IntArray
    """Lane indices scanned, shape (L, 1): own lane first."""
    keep_col: IntArray
    """Lanes of the lane-keeping check, shape (K, 1)."""
    keep_rows: tuple[int, ...]
    """Rows of lane_col checked for lane keeping: the own lane, the lanes the ego's body
    occupies and the lane under way (`marl_ribppo.footprint.guarded_lanes`)."""
    adjacent: list[int]
    """Rows of the ego's adjacent lanes that exist (the selection rule's lanes)."""
    lat_end: FloatArray
    """Centre of the target lane times the smooth-step s(u_i), left then right, (2N, 1)."""
    target_rows: tuple[int, int]
    """Their rows in lane_col."""
    beyond_rows: tuple[int | None, int | None]
    """Rows of the lanes beyond the targets (base - 2, base + 2), None off the road."""
    on_road: tuple[bool, bool]
    """Whether each target lane exists."""
    band: tuple[float, float]
    """Lateral band [m] of the ego's lane (for the selection's lateral-overlap test)."""
    band_low: FloatArray
    """Lower edge [m] of each scanned lane's corridor, shape (L, 1)."""
    band_high: FloatArray
    """Upper edge [m] of each scanned lane's corridor, shape (L, 1)."""
    keep_low: FloatArray
    """Lower edge [m] of each lane-keeping lane's corridor, shape (K, 1)."""
    keep_high: FloatArray
    """Upper edge [m] of each lane-keeping lane's corridor, shape (K, 1)."""


def _make_layout(
    ego_lane: int,
    base: int,
    lane_count: int,
    lane_width: float,
    step: FloatArray,
    keep: tuple[int, ...],
) -> _Layout:
    lanes = [ego_lane]
    for extra in (ego_lane - 1, ego_lane + 1, base - 1, base + 1, base, *keep):
        if extra not in lanes:
            lanes.append(extra)
    beyond = tuple(ln if 0 <= ln < lane_count else None for ln in (base - 2, base + 2))
    for far in beyond:
        if far is not None and far not in lanes:
            lanes.append(far)
    row = {ln: i for i, ln in enumerate(lanes)}
    # The lanes the ego guards ahead: its label's, its body's and the one it heads for.
    keep_lanes = [ego_lane, *(ln for ln in keep if ln != ego_lane)]
    # Rows 1 and 2 are the ego's left and right lanes; keep those that exist.
    adjacent = [row[ln] for ln in (ego_lane - 1, ego_lane + 1) if 0 <= ln < lane_count]
    lane_col = np.array(lanes, dtype=np.int64)[:, None]
    keep_col = np.array(keep_lanes, dtype=np.int64)[:, None]
    half = 0.5 * lane_width
    lane_col.setflags(write=False)
    keep_col.setflags(write=False)
    return _Layout(
        lane_col=lane_col,
        keep_col=keep_col,
        keep_rows=tuple(row[ln] for ln in keep_lanes),
        adjacent=adjacent,
        lat_end=np.concatenate(((base - 1) * lane_width * step, (base + 1) * lane_width * step))[
            :, None
        ],
        target_rows=(row[base - 1], row[base + 1]),
        beyond_rows=(
            None if beyond[0] is None else row[beyond[0]],
            None if beyond[1] is None else row[beyond[1]],
        ),
        on_road=(0 <= base - 1 < lane_count, 0 <= base + 1 < lane_count),
        band=((ego_lane - 0.5) * lane_width, (ego_lane + 0.5) * lane_width),
        band_low=np.asarray(lane_col * lane_width - half, dtype=np.float64),
        band_high=np.asarray(lane_col * lane_width + half, dtype=np.float64),
        keep_low=np.asarray(keep_col * lane_width - half, dtype=np.float64),
        keep_high=np.asarray(keep_col * lane_width + half, dtype=np.float64),
    )


_FINITE_FIELDS = ("x", "y", "vx", "vy", "ax", "heading", "length", "width")


def _check_call(where: str, state: object, target_lane: int | None) -> None:
    """The arguments every public check takes: a `TrafficState` and an on-road lane."""
    if not isinstance(state, TrafficState):
        raise TypeError(f"{where}: state must be a TrafficState, got {type(state).__name__}")
    # A validated state is finite; one altered afterwards is refused rather than judged (a
    # NaN neighbour would drop out of every comparison). Python sums: ~1 us for 6 vehicles.
    fields = tuple(getattr(state, name) for name in _FINITE_FIELDS)
    if not math.isfinite(sum(sum(a.tolist()) for a in fields)):  # else all are finite
        bad = [n for n, a in zip(_FINITE_FIELDS, fields, strict=True) if not np.isfinite(a).all()]
    else:
        bad = []
    if bad:
        raise ValueError(
            f"{where}: the state's {', '.join(bad)} hold NaN or infinite values (a state "
            "altered after its validation); the shield refuses to judge it"
        )
    if target_lane is not None:
        if isinstance(target_lane, bool) or not isinstance(target_lane, int | np.integer):
            raise TypeError(f"{where}: target_lane must be a lane index, got {target_lane!r}")
        if not 0 <= target_lane < state.lane_count:
            raise ValueError(
                f"{where}: target_lane must be in [0, {state.lane_count - 1}], got {target_lane}"
            )


def _direction_index(direction: int) -> int:
    if direction == -1:
        return 0
    if direction == 1:
        return 1
    raise ValueError(f"direction must be -1 (left) or +1 (right), got {direction!r}")


def _stop_times(vx: FloatArray, ax: FloatArray) -> FloatArray:
    """Time [s] at which a vehicle braking at ``ax < 0`` from ``vx > 0`` stops; inf otherwise."""
    braking = (ax < 0.0) & (vx > 0.0)
    out = np.full(vx.shape, _INF)
    # A vanishing deceleration gives a stop time that overflows to inf: the right answer.
    with np.errstate(over="ignore"):
        np.divide(vx, -ax, out=out, where=braking)
    return out


_SIGNS = np.array([[1.0], [-1.0]])
_SIGNS.setflags(write=False)


def _nearest_bodies(
    rel: FloatArray, hx: FloatArray, body_rows: NDArray[np.bool_]
) -> tuple[list[int], list[int]]:
    """Nearest occupant ahead (centre at or beyond the ego's) and behind, per lane row, by
    the gap between the bodies (`marl_ribppo.footprint.corridor_neighbours`'s rule).

    ``rel[0]`` must be NaN (the ego is nobody's neighbour); the ego's own half-extent is
    the same for every candidate, so it does not enter the keys.
    """
    ahead = body_rows & (rel >= 0.0)
    behind = body_rows & (rel < 0.0)
    front_key = np.where(ahead, rel - hx, _INF)
    rear_key = np.where(behind, -rel - hx, _INF)
    fronts = [b if b else NO_VEHICLE for b in front_key.argmin(axis=1).tolist()]
    rears = [b if b else NO_VEHICLE for b in rear_key.argmin(axis=1).tolist()]
    return fronts, rears


def _nearest(rel: FloatArray, lane_rows: NDArray[np.bool_]) -> tuple[list[int], list[int]]:
    """Nearest vehicle ahead (``rel >= 0``) and behind (``rel < 0``) of the ego, per lane row.

    The rule and tie-break (lowest row) of `marl_ribppo.selection.neighbours`, for all lane
    rows at once. ``rel[0]`` must be NaN: it fails both side tests, so row 0 (the ego) has
    key inf and ``argmin`` returns it exactly when a row has no candidate (`NO_VEHICLE`).
    """
    signed = rel * _SIGNS  # (2, n): rel, -rel
    side = signed >= 0.0  # rel >= 0 (ahead), rel <= 0
    side[1] &= rel != 0.0  # behind: rel < 0
    key = np.where(lane_rows[:, None, :] & side, signed, _INF)  # (L, 2, n)
    best = key.argmin(axis=2).tolist()
    fronts = [b[0] if b[0] else NO_VEHICLE for b in best]
    rears = [b[1] if b[1] else NO_VEHICLE for b in best]
    return fronts, rears
