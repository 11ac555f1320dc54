"""Specifications over a `Trace`, each with a robustness value.

A spec maps a trace to a real number: positive when the trace satisfies it, negative when it
violates it, its magnitude the margin. Falsification minimises it; a negative value is a
counterexample. All distances are bumper to bumper and use axis-aligned boxes (length along
the road, width across it), which is exact for vehicles driving along their lane.

Specs (`SPECS`)
    ``no_collision``
        No collision of the ego. Robustness: the smallest clearance between the ego and any
        other vehicle over the trace (`clearance`, metres, at least 1e-3) when the ego never
        crashes; ``-(1e-3 + v_close * dt)`` when it does, with ``v_close`` the norm of the
        relative velocity of the ego and its collision partner just before the impact and
        ``dt`` the policy period (the distance closed in one policy step, metres).
    ``min_gap``
        The ego's front gap never falls below ``SpecParams.gap_threshold`` (2 m).
        Robustness: ``min_k gap_k - gap_threshold``, the gap capped at ``gap_cap`` (100 m).
        The front vehicles are the vehicles whose centre is ahead of the ego's and that are
        in the ego's lane or overlap it laterally (a vehicle halfway through a cut-in counts).
    ``min_ttc``
        The time to collision with any front vehicle (as for ``min_gap``) never falls below
        ``ttc_threshold`` (1.5 s). TTC = gap / closing speed while closing, 0 once the gap
        is gone, ``ttc_cap`` (10 s) otherwise. Robustness: ``min(min_k TTC_k, ttc_cap) -
        ttc_threshold`` [s].
    ``not_at_fault``
        The ego is never responsible for a collision, by the RSS-style rules of
        `responsibility` (see its docstring and docs/verification.md). Robustness:
        ``floor + c_min`` without a collision (``c_min`` the smallest clearance, >= 0);
        ``floor * m / (m + scale)``, in (0, floor), for a collision another vehicle is
        responsible for (``m > 0`` its responsibility margin); ``m - 1e-3 < 0`` for a
        collision the ego is responsible for (``m <= 0``). The value is continuous where
        the responsibility flips (m = 0) and where a near miss becomes a collision the
        other is clearly responsible for (large m, c_min = 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, check_bounds, nearest_key, param
from marl_ribppo.shield import rss_safe_distance
from verification.trace import Stacked, Trace

FloatArray = NDArray[np.float64]
TINY = 1e-3  # [m] or [s]: keeps a violated spec strictly negative, a satisfied one positive


@dataclass(frozen=True)
class ResponsibilityParams:
    """Parameters of the responsibility rules of `responsibility`."""

    response_time: float = param(0.5, lo=0.0, hi=5.0, unit="s")
    """RSS response time rho of the rear vehicle [s] (one policy step of the ego)."""
    accel_max: float = param(2.0, lo=0.0, hi=10.0, unit="m/s^2")
    """RSS: acceleration the rear vehicle may still apply during the response time."""
    brake_min: float = param(5.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    """RSS: braking the rear vehicle applies after the response time (the ego's MPC reaches
    6 m/s^2)."""
    brake_max: float = param(8.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    """RSS: hardest braking a front vehicle may apply without being responsible."""
    cut_in_window: float = param(3.0, lo=0.0, hi=30.0, unit="s")
    """How shortly before a collision an unsafe cut-in makes the front vehicle responsible
    on its own [s]."""
    lookback: float = param(3.0, lo=0.0, hi=30.0, unit="s")
    """How far before a collision hard braking and lateral moves are looked for [s]."""
    lateral_speed: float = param(0.3, lo=0.0, lo_open=True, hi=5.0, unit="m/s")
    """Lateral speed towards the other above which a vehicle is moving laterally [m/s]."""
    floor: float = param(0.5, lo=0.0, lo_open=True, hi=10.0, unit="m")
    """Robustness of a near-miss-free trace's lower end; not-at-fault collisions stay below."""
    scale: float = param(1.0, lo=0.0, lo_open=True, hi=100.0, unit="m")
    """Margin at which a not-at-fault collision's robustness reaches half of ``floor``."""

    def __post_init__(self) -> None:
        check_bounds(self, "responsibility")

    def safe_distance(self, v_rear: float, v_front: float) -> float:
        """RSS longitudinal safe distance [m] with these parameters."""
        return rss_safe_distance(
            v_rear,
            v_front,
            self.response_time,
            self.accel_max,
            self.brake_min,
            self.brake_max,
        )


@dataclass(frozen=True)
class SpecParams:
    """Thresholds of the specs (documented in the module docstring)."""

    gap_threshold: float = param(2.0, lo=0.0, hi=100.0, unit="m")
    """Smallest front gap ``min_gap`` accepts [m]."""
    gap_cap: float = param(100.0, lo=1.0, hi=1000.0, unit="m")
    """Front gap used when nothing is ahead [m]."""
    ttc_threshold: float = param(1.5, lo=0.0, hi=20.0, unit="s")
    """Smallest time to collision ``min_ttc`` accepts [s]."""
    ttc_cap: float = param(10.0, lo=0.1, hi=100.0, unit="s")
    """TTC used while not closing in [s]."""
    responsibility: ResponsibilityParams = field(default_factory=ResponsibilityParams)

    def __post_init__(self) -> None:
        check_bounds(self, "spec")

    def to_dict(self) -> dict[str, Any]:
        from marl_ribppo.config import to_mapping

        out: dict[str, Any] = to_mapping(self)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> SpecParams:
        from marl_ribppo.config import from_mapping

        return from_mapping(cls, data or {}, "spec_params")


# --------------------------------------------------------------------------- geometry


def clearance(st: Stacked) -> FloatArray:
    """Separation of the ego's box from every other vehicle's, shape (T, n - 1) [m].

    ``max(|dx| - (l_0 + l_j) / 2, |dy| - (w_0 + w_j) / 2)``: positive exactly when the
    boxes are apart (the larger of the longitudinal and lateral gaps), negative when they
    overlap.
    """
    sx = np.abs(st.x[:, 1:] - st.x[:, :1]) - 0.5 * (st.length[:, 1:] + st.length[:, :1])
    sy = np.abs(st.y[:, 1:] - st.y[:, :1]) - 0.5 * (st.width[:, 1:] + st.width[:, :1])
    return np.asarray(np.maximum(sx, sy))


def front_gaps(st: Stacked) -> tuple[FloatArray, FloatArray]:
    """Gaps [m] to the front vehicles and closing speeds [m/s], each (T, n - 1).

    A front vehicle's centre is ahead of the ego's and it is in the ego's lane or overlaps
    it laterally; the other entries are inf (gap) and 0 (closing speed).
    """
    dx = st.x[:, 1:] - st.x[:, :1]
    lateral = np.abs(st.y[:, 1:] - st.y[:, :1]) < 0.5 * (st.width[:, 1:] + st.width[:, :1])
    front = (dx > 0.0) & (lateral | (st.lane[:, 1:] == st.lane[:, :1]))
    gap = np.where(front, dx - 0.5 * (st.length[:, 1:] + st.length[:, :1]), np.inf)
    closing = np.where(front, st.vx[:, :1] - st.vx[:, 1:], 0.0)
    return gap, closing


@dataclass(frozen=True)
class Collision:
    """The ego's first collision in a trace."""

    step: int
    """Index of the first state in which the ego is crashed."""
    partner: int
    """Row of the vehicle it collided with."""
    kind: str
    """``rear_end`` (front-to-back contact, both in one lane) or ``lateral``."""
    closing_speed: float
    """Norm of the relative velocity just before the impact [m/s]."""


def ego_collision(trace: Trace) -> Collision | None:
    """The ego's first collision: when, with whom, and of which kind (None without one).

    The partner is the vehicle nearest to the ego (by `clearance`) among those crashed in
    that state. The contact is ``rear_end`` when, in the last state before the impact, the
    boxes were apart more along the road than across it and at the impact both are in the
    same lane; otherwise ``lateral``.
    """
    k = trace.ego_crash_step
    if k is None:
        return None
    st = trace.stacked
    c = clearance(st)[k]
    crashed = st.crashed[k, 1:]
    candidates = np.where(crashed, c, np.inf) if crashed.any() else c
    j = int(np.argmin(candidates)) + 1
    p = max(k - 1, 0)
    sx = abs(st.x[p, j] - st.x[p, 0]) - 0.5 * (st.length[p, j] + st.length[p, 0])
    sy = abs(st.y[p, j] - st.y[p, 0]) - 0.5 * (st.width[p, j] + st.width[p, 0])
    same_lane = st.lane[k, j] == st.lane[k, 0]
    kind = "rear_end" if sx >= sy and same_lane else "lateral"
    dv = math.hypot(st.vx[p, 0] - st.vx[p, j], st.vy[p, 0] - st.vy[p, j])
    return Collision(step=k, partner=j, kind=kind, closing_speed=float(dv))


# --------------------------------------------------------------------------- responsibility


@dataclass(frozen=True)
class Responsibility:
    """Who is responsible for the ego's first collision (see `responsibility`)."""

    collision: Collision | None
    ego_at_fault: bool
    margin: float
    """Signed margin [m]: > 0 the other vehicle is responsible, <= 0 the ego is."""
    rule: str
    """Which rule decided: see `RULES`."""


RULES = {
    "no_collision": "the ego never collided",
    "hard_braking": "the front vehicle braked harder than brake_max within lookback "
    "before the impact: the front vehicle is responsible",
    "unsafe_cut_in": "the front vehicle entered the rear one's lane closer than the RSS safe "
    "distance, within cut_in_window before the impact or with the gap unsafe ever since while "
    "the rear one braked properly: the front vehicle is responsible",
    "safe_cut_in": "the front vehicle entered the rear one's lane at or beyond the RSS safe "
    "distance: the rear vehicle is responsible",
    "restored": "after an unsafe cut-in longer than cut_in_window ago, the rear vehicle had "
    "the safe distance again before the impact: the rear vehicle is responsible",
    "no_response": "after an unsafe cut-in longer than cut_in_window ago, the gap stayed unsafe "
    "but the rear vehicle did not brake by brake_min on average: the rear vehicle is "
    "responsible",
    "rear_end": "the rear vehicle hit a vehicle that was in its lane: the rear vehicle is "
    "responsible",
    "lateral_mover": "in a lateral contact, the only vehicle moving towards the other is "
    "responsible",
    "later_mover": "in a lateral contact where both moved towards each other, the one that "
    "started later is responsible",
    "simultaneous": "both started moving towards each other in the same policy step: both "
    "are responsible (so the ego is)",
    "no_mover": "a lateral contact with neither moving towards the other: both are "
    "responsible (so the ego is)",
}


def _window_start(k: int, window: float, dt: float) -> int:
    return max(0, k - round(window / dt))


def _rear_end(
    st: Stacked, k: int, j: int, dt: float, rp: ResponsibilityParams
) -> tuple[float, str]:
    """Margin (> 0: the FRONT vehicle is responsible) and rule of a rear-end contact."""
    p = max(k - 1, 0)
    front, rear = (j, 0) if st.x[p, j] > st.x[p, 0] else (0, j)
    w0 = _window_start(k, rp.lookback, dt)
    hardest = float(-np.min(st.ax[w0 : p + 1, front]))
    if hardest > rp.brake_max + 1e-9:
        return hardest - rp.brake_max, "hard_braking"
    same = st.lane[: k + 1, front] == st.lane[: k + 1, rear]
    e = k
    while e > 0 and same[e - 1]:
        e -= 1
    if not (e > 0 and st.lane[e - 1, front] != st.lane[e, front]):
        closing = max(float(st.vx[p, rear] - st.vx[p, front]), 0.0)
        return -(TINY + closing * dt), "rear_end"
    # The front vehicle entered the rear one's lane at step e.
    ks = np.arange(e, max(e, p) + 1)
    gap = st.x[ks, front] - st.x[ks, rear] - 0.5 * (st.length[ks, front] + st.length[ks, rear])
    safe = np.array([rp.safe_distance(float(st.vx[i, rear]), float(st.vx[i, front])) for i in ks])
    at_entry = float(safe[0] - gap[0])
    if at_entry <= 0.0:
        return at_entry, "safe_cut_in"
    if (k - e) * dt <= rp.cut_in_window + 1e-9:
        return at_entry, "unsafe_cut_in"
    best = float(np.max(gap - safe))
    if best >= 0.0:
        return -best - TINY, "restored"
    # Unsafe since the entry: the front vehicle stays responsible while the rear one
    # responds properly (brakes by at least brake_min on average after its response time).
    start = min(e + round(rp.response_time / dt), p)
    span = (p - start) * dt
    braking = float(st.vx[start, rear] - st.vx[p, rear]) / span if span > 0 else rp.brake_min
    if braking >= rp.brake_min - 1e-9:
        return at_entry, "unsafe_cut_in"
    return braking - rp.brake_min, "no_response"


def _lateral_move(
    st: Stacked, k: int, i: int, other: int, dt: float, rp: ResponsibilityParams
) -> tuple[int | None, float]:
    """Start step of vehicle i's last move towards ``other`` (None if none) and its size [m]."""
    p = max(k - 1, 0)
    side = np.sign(st.y[p, other] - st.y[p, i]) or np.sign(st.y[k, other] - st.y[k, i]) or 1.0
    w0 = _window_start(k, rp.lookback, dt)
    moving = st.vy[w0 : k + 1, i] * side > rp.lateral_speed
    end = None
    for idx in (k - w0, k - w0 - 1):  # the move must last until the impact (or one step before)
        if 0 <= idx < moving.size and moving[idx]:
            end = idx
            break
    if end is None:
        return None, 0.0
    start = end
    while start > 0 and moving[start - 1]:
        start -= 1
    first = w0 + start
    displacement = float((st.y[k, i] - st.y[max(first - 1, 0), i]) * side)
    return first, max(displacement, 0.0)


def _lateral(st: Stacked, k: int, j: int, dt: float, rp: ResponsibilityParams) -> tuple[float, str]:
    """Margin (> 0: the HDV ``j`` is responsible) and rule of a lateral contact."""
    start_ego, moved_ego = _lateral_move(st, k, 0, j, dt, rp)
    start_hdv, moved_hdv = _lateral_move(st, k, j, 0, dt, rp)
    if start_ego is None and start_hdv is None:
        return -TINY, "no_mover"
    if start_hdv is None:
        return -(TINY + moved_ego), "lateral_mover"
    if start_ego is None:
        return TINY + moved_hdv, "lateral_mover"
    if start_ego < start_hdv:
        return TINY + moved_hdv, "later_mover"
    if start_hdv < start_ego:
        return -(TINY + moved_ego), "later_mover"
    return -(TINY + moved_ego), "simultaneous"


def responsibility(trace: Trace, params: ResponsibilityParams | None = None) -> Responsibility:
    """Responsibility for the ego's first collision, by RSS-style rules.

    Rear-end contact (front vehicle ``f``, rear vehicle ``r``), in this order:

    1. ``f`` braked harder than ``brake_max`` (8 m/s^2) within ``lookback`` (3 s)
       before the impact: ``f`` is responsible; margin the excess deceleration.
    2. ``f`` entered ``r``'s lane (its lane index became ``r``'s) at step ``e`` and they
       shared the lane from then to the impact. With ``d`` the RSS safe distance at the
       speeds of that step (response 0.5 s, rear acceleration 2 m/s^2, rear braking
       5 m/s^2, front braking 8 m/s^2) and ``g`` the gap:

       - ``g >= d``: a safe cut-in, ``r`` is responsible; margin ``d - g <= 0``;
       - ``g < d`` and the entry was at most ``cut_in_window`` (3 s) before the impact:
         ``f`` is responsible; margin ``d - g``;
       - ``g < d`` earlier: ``r`` is responsible if it had the safe distance again at some
         step before the impact (margin minus its best safety margin), or if it did not
         respond properly, i.e. did not brake by ``brake_min`` on average from
         ``response_time`` after the entry to the impact (margin its braking deficit);
         otherwise the danger the cut-in created lasted to the impact despite the rear
         one's braking (RSS's blame time), and ``f`` is responsible; margin ``d - g``.
    3. Otherwise ``r`` is responsible (it hit a vehicle that had been in its lane since the
       start of the trace); margin ``-(1e-3 + closing speed * dt)``.

    So an HDV that rear-ends the ego, or that cut in closer than the safe distance shortly
    before, is responsible; the ego rear-ending a vehicle that was in its lane, or that
    entered it with a safe gap, is responsible, and so is the ego cutting in closer than
    the safe distance in front of a vehicle that then hits it.

    Lateral contact: a vehicle moves towards the other while its lateral speed towards it
    exceeds ``lateral_speed`` (0.3 m/s); its move starts at the first step of the run of
    such steps that lasts until the impact (or one step before). The only mover is
    responsible; if both moved, the one that started later; if they started in the same
    policy step, or neither moved, both are, hence the ego. Margin: the lateral distance the
    responsible vehicle moved during its move (negative for the ego).

    The margin's sign convention is the ego's: > 0 means another vehicle is responsible.
    """
    rp = params or ResponsibilityParams()
    collision = ego_collision(trace)
    if collision is None:
        return Responsibility(None, False, math.inf, "no_collision")
    st = trace.stacked
    dt = trace.policy_period
    k, j = collision.step, collision.partner
    if collision.kind == "rear_end":
        margin_front, rule = _rear_end(st, k, j, dt, rp)
        ego_is_front = st.x[max(k - 1, 0), 0] >= st.x[max(k - 1, 0), j]
        margin = -margin_front if ego_is_front else margin_front
    else:
        margin, rule = _lateral(st, k, j, dt, rp)
    return Responsibility(collision, margin <= 0.0, float(margin), rule)


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class SpecResult:
    """A spec's verdict on one trace."""

    robustness: float
    """> 0 satisfied, < 0 violated; magnitude the margin."""
    detail: dict[str, Any]
    """What decided it (JSON-ready): the collision, the rule, the minimum gap..."""

    @property
    def satisfied(self) -> bool:
        return self.robustness >= 0.0


def _min_clearance(st: Stacked) -> float:
    if st.x.shape[1] < 2:
        return math.inf
    return float(clearance(st).min())


def _collision_detail(collision: Collision | None) -> dict[str, Any]:
    if collision is None:
        return {"collision": False}
    return {
        "collision": True,
        "crash_step": collision.step,
        "partner_row": collision.partner,
        "kind": collision.kind,
        "closing_speed": round(collision.closing_speed, 6),
    }


def no_collision(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the ego never collides" (module docstring)."""
    collision = ego_collision(trace)
    detail = _collision_detail(collision)
    if collision is None:
        c_min = _min_clearance(trace.stacked)
        value = max(min(c_min, (params or SpecParams()).gap_cap), TINY)
        return SpecResult(value, detail | {"min_clearance": round(c_min, 6)})
    return SpecResult(-(TINY + collision.closing_speed * trace.policy_period), detail)


def min_gap(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the front gap stays above gap_threshold" [m]."""
    p = params or SpecParams()
    gaps, _ = front_gaps(trace.stacked)
    per_step = np.minimum(gaps.min(axis=1, initial=np.inf), p.gap_cap)
    k = int(np.argmin(per_step))
    value = float(per_step[k]) - p.gap_threshold
    return SpecResult(value, {"min_gap": round(float(per_step[k]), 6), "step": k})


def min_ttc(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the time to collision stays above ttc_threshold" [s]."""
    p = params or SpecParams()
    gaps, closing = front_gaps(trace.stacked)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 1e-9, gaps / closing, np.inf)
    ttc = np.where(np.isfinite(gaps) & (gaps <= 0.0), 0.0, ttc)
    per_step = np.minimum(ttc.min(axis=1, initial=np.inf), p.ttc_cap)
    k = int(np.argmin(per_step))
    value = float(per_step[k]) - p.ttc_threshold
    return SpecResult(value, {"min_ttc": round(float(per_step[k]), 6), "step": k})


def not_at_fault(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the ego is never responsible for a collision" (module docstring)."""
    p = params or SpecParams()
    rp = p.responsibility
    verdict = responsibility(trace, rp)
    detail = _collision_detail(verdict.collision) | {"rule": verdict.rule}
    if verdict.collision is None:
        c_min = _min_clearance(trace.stacked)
        value = rp.floor + min(max(c_min, 0.0), p.gap_cap)
        return SpecResult(value, detail | {"min_clearance": round(c_min, 6)})
    m = verdict.margin
    detail |= {"margin": round(m, 6), "ego_at_fault": verdict.ego_at_fault}
    if m > 0.0:
        return SpecResult(rp.floor * m / (m + rp.scale), detail)
    return SpecResult(m - TINY, detail)


SpecFunction = Callable[[Trace, SpecParams | None], SpecResult]
SPECS: dict[str, SpecFunction] = {
    "no_collision": no_collision,
    "min_gap": min_gap,
    "min_ttc": min_ttc,
    "not_at_fault": not_at_fault,
}
"""Every spec by name."""


def get_spec(name: str) -> SpecFunction:
    """The spec called ``name``; a `ConfigError` with the nearest name otherwise."""
    try:
        return SPECS[name]
    except KeyError:
        hint = nearest_key(str(name), list(SPECS)).replace("valid keys", "specs")
        raise ConfigError(f"unknown spec {name!r}{hint}") from None


def check_spec(
    trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None
) -> SpecResult:
    """Evaluate the spec called ``spec`` on ``trace``."""
    return get_spec(spec)(trace, params)


def robustness(trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None) -> float:
    """The robustness of ``trace`` under the spec called ``spec``."""
    return check_spec(trace, spec, params).robustness
