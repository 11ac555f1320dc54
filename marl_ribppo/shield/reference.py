"""The shield written the plain way: one Python loop over samples and one over vehicles.

This is the specification in its most readable form, kept for two uses only: the tests
check `SafetyShield` against it on many random scenes, and ``marl-ribppo bench shield``
times both side by side. It calls `select_surrounding`, `corridor_neighbours` and the
scalar field functions of `marl_ribppo.risk` exactly as their documentation describes, and
repeats the decision rules of `marl_ribppo.shield.core` without sharing its code.
"""

from __future__ import annotations

import math

from marl_ribppo.actions import Action
from marl_ribppo.footprint import corridor_neighbours, guarded_lanes, occupants, state_extents
from marl_ribppo.risk.fields import dynamic_risk, static_risk
from marl_ribppo.selection import NO_VEHICLE, select_surrounding
from marl_ribppo.shield.core import ShieldDecision, ShieldParams, ShieldReason
from marl_ribppo.state import TrafficState


def _predict(state: TrafficState, k: int, t: float, prediction: str) -> tuple[float, float, float]:
    """(x, y, vx) of vehicle ``k`` after ``t`` seconds."""
    x, y = float(state.x[k]), float(state.y[k])
    vx, vy, ax = float(state.vx[k]), float(state.vy[k]), float(state.ax[k])
    if prediction == "constant_velocity":
        return x + vx * t, y + vy * t, vx
    tt = t
    if ax < 0.0 and vx > 0.0:
        tt = min(t, vx / -ax)  # standing still once stopped
    return x + vx * tt + 0.5 * ax * tt * tt, y + vy * t, vx + ax * tt


def reference_trajectory(
    state: TrafficState, params: ShieldParams, target: int
) -> list[tuple[float, float, float]]:
    """The ego's samples ``(t_i, x_i, y_i)`` for a lane change into lane ``target``."""
    n, duration = params.n_samples, params.duration
    x0, y0, v0 = float(state.x[0]), float(state.y[0]), float(state.vx[0])
    y_end = target * state.lane_width
    samples = []
    for i in range(1, n + 1):
        t = duration * i / n
        u = t / duration
        # The corrected cubic (docs/architecture.md, correction 1), rescaled to the lateral distance left.
        samples.append((t, x0 + v0 * t, y0 + (y_end - y0) * (3.0 * u * u - 2.0 * u**3)))
    return samples


def reference_risk_set(state: TrafficState, params: ShieldParams, target: int) -> list[int]:
    kept = set(select_surrounding(state, params.selection).tolist())
    kept.update(i for i in corridor_neighbours(state, target, 0) if i != NO_VEHICLE)
    return sorted(kept)


def reference_lane_change_risk(state: TrafficState, params: ShieldParams, target: int) -> float:
    """Eq. (15): sum over samples, then over the risk set, of w_s R_s + w_d R_d."""
    r = params.risk
    total = 0.0
    v0 = float(state.vx[0])
    rows = reference_risk_set(state, params, target)
    for t, ex, ey in reference_trajectory(state, params, target):
        for k in rows:
            hx, hy, hv = _predict(state, k, t, params.prediction)
            dx, dy, dv = ex - hx, ey - hy, hv - v0
            total += r.w_s * float(static_risk(dx, dy, r)) + r.w_d * float(
                dynamic_risk(dx, dy, dv, r)
            )
    return total


def _lane_vehicles(state: TrafficState, params: ShieldParams, lane: int, ahead: bool) -> list[int]:
    """The vehicles the checks of ``lane`` read: the nearest by body ahead (or behind); with
    the invariant rule every vehicle whose body is in the lane on that side."""
    if params.lane_keeping != "invariant":
        k = corridor_neighbours(state, lane, 0)[0 if ahead else 1]
        return [] if k == NO_VEHICLE else [k]
    inside = occupants(state, (lane,))
    out = []
    for k in range(1, state.n_vehicles):
        dx = float(state.x[k]) - float(state.x[0])
        if inside[k] and ((dx >= 0.0) if ahead else (dx < 0.0)):
            out.append(k)
    return out


def _front_margin(state: TrafficState, params: ShieldParams, lane: int, t: float) -> float:
    """Gap between the bodies to the vehicle now ahead occupying ``lane`` (every one with
    the invariant rule, a wreck standing), predicted to ``t``, minus the safe distance; inf
    when there is none."""
    hx, _ = state_extents(state)
    v0 = float(state.vx[0])
    margin = math.inf
    for front in _lane_vehicles(state, params, lane, ahead=True):
        fx, _, fv = _predict(state, front, t, params.prediction)
        if params.lane_keeping == "invariant" and state.crashed[front]:
            fv = 0.0
        ego_x = float(state.x[0]) + v0 * t
        gap = (fx - float(hx[front])) - (ego_x + float(hx[0]))
        margin = min(margin, gap - params.safe_distance(v0, fv))
    return margin


def _rear_margin(state: TrafficState, params: ShieldParams, lane: int, t: float) -> float:
    """`ShieldParams.rear_margin` for the vehicle now behind occupying ``lane`` (every one
    with the invariant rule), now and predicted to ``t``; inf when there is none."""
    hx, _ = state_extents(state)
    v0 = float(state.vx[0])
    margin = math.inf
    for rear in _lane_vehicles(state, params, lane, ahead=False):
        rx, _, rv = _predict(state, rear, t, params.prediction)
        reach = float(hx[rear]) + float(hx[0])
        gap_now = float(state.x[0]) - float(state.x[rear]) - reach
        gap_end = (float(state.x[0]) + v0 * t) - rx - reach
        margin = min(margin, params.rear_margin(gap_now, gap_end, v0, rv))
    return margin


def _invariant_keeping(state: TrafficState, params: ShieldParams, lane: int) -> float:
    """The invariant rule's lane-keeping margin in ``lane``: every vehicle ahead occupying
    it, the judge's RSS margin one step ahead with the ego and it holding their speeds."""
    hx, _ = state_extents(state)
    v0 = float(state.vx[0])
    m = params.model
    margin = math.inf
    for front in _lane_vehicles(state, params, lane, ahead=True):
        gap = float(state.x[front]) - float(hx[front]) - float(state.x[0]) - float(hx[0])
        fv = 0.0 if state.crashed[front] else float(state.vx[front])
        travel = (v0 - fv) * params.step  # the gap closes by the speed difference
        needed = float(m.safe_gap(v0, fv))
        margin = min(margin, gap - travel - needed - m.tolerance)
    return margin


def _beyond_margin(state: TrafficState, params: ShieldParams, target: int, delta: int) -> float:
    """The lane beyond ``target`` (``target + delta``): how far, less ``min_gap``, its
    nearest vehicles ahead and behind (by body) stay clear of the ego along the road, now
    and at every sample time; inf when there is none or no such lane."""
    beyond = target + delta
    if not (params.beyond_check and 0 <= beyond < state.lane_count):
        return math.inf
    hx, _ = state_extents(state)
    x0, v0 = float(state.x[0]), float(state.vx[0])
    times = [0.0] + [params.duration * i / params.n_samples for i in range(1, params.n_samples + 1)]
    margin = math.inf
    for c in corridor_neighbours(state, beyond, 0):
        if c == NO_VEHICLE:
            continue
        for t in times:
            cx = float(state.x[c]) if t == 0.0 else _predict(state, c, t, params.prediction)[0]
            apart = abs(x0 + v0 * t - cx) - float(hx[c]) - float(hx[0])
            margin = min(margin, apart - params.min_gap)
    return margin


def reference_lane_keeping_margin(
    state: TrafficState, params: ShieldParams, target_lane: int | None = None
) -> float:
    lanes = guarded_lanes(state, target_lane)
    if params.lane_keeping == "invariant":
        return min(_invariant_keeping(state, params, lane) for lane in lanes)
    return min(_front_margin(state, params, lane, 0.0) for lane in lanes)


def reference_check(
    state: TrafficState,
    action: Action | int,
    params: ShieldParams | None = None,
    target_lane: int | None = None,
) -> ShieldDecision:
    """The decision of `SafetyShield.check`, computed the slow way."""
    p = ShieldParams() if params is None else params
    a = Action.parse(action)
    lk = reference_lane_keeping_margin(state, p, target_lane)
    if a is Action.SLOWER:
        return ShieldDecision(a, True, ShieldReason.OK, math.nan, lk)
    if a in (Action.IDLE, Action.FASTER):
        if lk < 0.0:
            return ShieldDecision(Action.SLOWER, False, ShieldReason.LANE_KEEPING_GAP, math.nan, lk)
        return ShieldDecision(a, True, ShieldReason.OK, math.nan, lk)
    fallback = Action.IDLE if lk >= 0.0 else Action.SLOWER
    base = int(state.lane[0]) if target_lane is None else int(target_lane)
    target = base + a.lane_delta
    if not 0 <= target < state.lane_count:
        return ShieldDecision(fallback, False, ShieldReason.OFF_ROAD, math.nan, lk)
    risk = reference_lane_change_risk(state, p, target)
    margin = _front_margin(state, p, target, p.duration)
    if p.lane_keeping == "invariant":  # the RSS gap now as well as at the end
        margin = min(margin, _front_margin(state, p, target, 0.0))
    if margin < 0.0:
        return ShieldDecision(fallback, False, ShieldReason.TARGET_GAP, risk, margin)
    if risk > p.r_safe:
        return ShieldDecision(fallback, False, ShieldReason.LANE_CHANGE_RISK, risk, margin)
    rear = _rear_margin(state, p, target, p.duration)
    if rear < 0.0:
        return ShieldDecision(fallback, False, ShieldReason.TARGET_REAR_GAP, risk, rear)
    beyond = _beyond_margin(state, p, target, a.lane_delta)
    if beyond < 0.0:
        return ShieldDecision(fallback, False, ShieldReason.BEYOND_LANE, risk, beyond)
    return ShieldDecision(a, True, ShieldReason.OK, risk, margin)


def reference_mask(
    state: TrafficState, params: ShieldParams | None = None, target_lane: int | None = None
) -> list[bool]:
    """``[reference_check(state, a).allowed for a in Action]``."""
    return [reference_check(state, a, params, target_lane).allowed for a in Action]
