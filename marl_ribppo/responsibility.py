"""Who is responsible for a collision: RSS-style rules over a recorded episode. Pure numpy.

A record is anything with ``stacked`` (the per-vehicle fields of every state, each of shape
(T, n), row 0 the vehicle whose collisions are judged) and ``policy_period`` (seconds per
state): a falsification `verification.trace.Trace`, or a `StateHistory` built online (the
learned adversary's reward). `StateHistory.viewed_from` judges another vehicle's
collisions by putting it in row 0.

`responsibility` decides the first collision of row 0 (see its docstring and
docs/verification.md); `clearance` and `front_gaps` are the box geometry the specs read.
All distances are bumper to bumper and use axis-aligned boxes (length along the road,
width across it), which is exact for vehicles driving along their lane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import check_bounds, param
from marl_ribppo.footprint import half_extents
from marl_ribppo.safety import rss_safe_distance
from marl_ribppo.state import TrafficState

FloatArray = NDArray[np.float64]
TINY = 1e-3  # [m] or [s]: keeps a violated rule's margin strictly negative


class Stacked(NamedTuple):
    """Per-vehicle fields of every state of a trace, each of shape (T, n)."""

    t: FloatArray
    """Time of each state [s], shape (T,)."""
    x: FloatArray
    y: FloatArray
    vx: FloatArray
    vy: FloatArray
    ax: FloatArray
    length: FloatArray
    width: FloatArray
    lane: NDArray[np.int64]
    crashed: NDArray[np.bool_]
    heading: FloatArray

    def extents(self) -> tuple[FloatArray, FloatArray]:
        """Half-extents ``(hx, hy)`` of every body, (T, n) each (`footprint.half_extents`)."""
        return half_extents(self.length, self.width, self.heading)


def stack_states(states: Sequence[TrafficState]) -> Stacked:
    """The states' per-vehicle fields stacked over time, each (T, n)."""
    return Stacked(
        t=np.array([st.time for st in states]),
        x=np.stack([st.x for st in states]),
        y=np.stack([st.y for st in states]),
        vx=np.stack([st.vx for st in states]),
        vy=np.stack([st.vy for st in states]),
        ax=np.stack([st.ax for st in states]),
        length=np.stack([st.length for st in states]),
        width=np.stack([st.width for st in states]),
        lane=np.stack([st.lane for st in states]),
        crashed=np.stack([st.crashed for st in states]),
        heading=np.stack([st.heading for st in states]),
    )


class Recorded(Protocol):
    """What the rules read (a `verification.trace.Trace` or a `StateHistory`)."""

    @property
    def stacked(self) -> Stacked: ...

    @property
    def policy_period(self) -> float: ...


@dataclass(frozen=True, eq=False)
class StateHistory:
    """The states of an episode so far, sampled every policy step."""

    states: tuple[TrafficState, ...]
    policy_period: float
    """Seconds between two states."""

    @cached_property
    def stacked(self) -> Stacked:
        return stack_states(self.states)

    def viewed_from(self, row: int) -> StateHistory:
        """The same episode with vehicle ``row`` in row 0 (its collisions are judged)."""
        return StateHistory(tuple(s.viewed_from(row) for s in self.states), self.policy_period)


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


def clearance(st: Stacked) -> FloatArray:
    """Separation of the ego's body from every other vehicle's, shape (T, n - 1) [m].

    ``max(|dx| - (hx_0 + hx_j), |dy| - (hy_0 + hy_j))`` with the half-extents of the rotated
    bodies (`marl_ribppo.footprint.half_extents`): positive when the boxes around the bodies
    are apart (the larger of the longitudinal and lateral gaps), negative when they overlap.
    For vehicles along the road the boxes are the bodies (hx = length / 2, hy = width / 2).
    """
    hx, hy = st.extents()
    sx = np.abs(st.x[:, 1:] - st.x[:, :1]) - (hx[:, 1:] + hx[:, :1])
    sy = np.abs(st.y[:, 1:] - st.y[:, :1]) - (hy[:, 1:] + hy[:, :1])
    return np.asarray(np.maximum(sx, sy))


def front_gaps(st: Stacked, lane_width: float = 4.0) -> tuple[FloatArray, FloatArray]:
    """Gaps [m] to the front vehicles and closing speeds [m/s], each (T, n - 1).

    A front vehicle's centre is ahead of the ego's and its body occupies the ego's lane (it
    reaches into the corridor of the ego's lane, `marl_ribppo.footprint`) or overlaps the
    ego's body laterally; the gap is between the bodies along the road. The other entries
    are inf (gap) and 0 (closing speed).
    """
    hx, hy = st.extents()
    dx = st.x[:, 1:] - st.x[:, :1]
    lateral = np.abs(st.y[:, 1:] - st.y[:, :1]) < hy[:, 1:] + hy[:, :1]
    centre = st.lane[:, :1] * lane_width
    occupies = np.abs(st.y[:, 1:] - centre) < 0.5 * lane_width + hy[:, 1:]
    front = (dx > 0.0) & (lateral | occupies)
    gap = np.where(front, dx - hx[:, 1:] - hx[:, :1], np.inf)
    closing = np.where(front, st.vx[:, :1] - st.vx[:, 1:], 0.0)
    return gap, closing


class BodyContact(NamedTuple):
    """`body_contact` of a record: each of shape (T, n - 1)."""

    clearance: FloatArray
    """Separation of the ego's body from every other vehicle's body [m] (< 0: overlap)."""
    time_to_contact: FloatArray
    """When the bodies would touch, moving on at their current velocities [s] (inf: never)."""


def body_contact(st: Stacked) -> BodyContact:
    """Clearance between the rotated bodies and their constant-velocity time to contact.

    Bodies are the rectangles the simulators' collision test uses (length along the
    heading, width across). On each of the four axes ``a`` (both bodies' heading directions
    and their normals, at angle ``alpha``) the centres are ``d_a = (p_j - p_0) . a`` apart,
    the two projections reach ``R_a = sum_i L_i / 2 |cos(h_i - alpha)| + W_i / 2 |sin(h_i -
    alpha)|`` and the relative velocity is ``w_a = (v_j - v_0) . a``.

    ``clearance = max_a (|d_a| - R_a)``: positive exactly when the rectangles are apart
    (separating axis theorem), equal to `clearance` for vehicles along the road.
    ``time_to_contact``: translated at their velocities, the bodies overlap on axis ``a``
    while ``|d_a + w_a t| <= R_a``, an interval of ``t``; they touch at the earliest
    ``t >= 0`` common to the four intervals (exact for translations: the four axes are the
    normals of both rectangles), inf when there is none (they pass or drift apart), 0 while
    they overlap. So a vehicle beside the ego that keeps its distance, or one the ego is
    leaving sideways, has no time to contact, however close.
    """
    h0 = np.broadcast_to(st.heading[:, :1], st.heading[:, 1:].shape)
    hj = st.heading[:, 1:]
    dx = st.x[:, 1:] - st.x[:, :1]
    dy = st.y[:, 1:] - st.y[:, :1]
    wx = st.vx[:, 1:] - st.vx[:, :1]
    wy = st.vy[:, 1:] - st.vy[:, :1]
    l0, w0 = 0.5 * st.length[:, :1], 0.5 * st.width[:, :1]
    lj, wj = 0.5 * st.length[:, 1:], 0.5 * st.width[:, 1:]
    separation = np.full(dx.shape, -np.inf)
    enter = np.zeros(dx.shape)
    leave = np.full(dx.shape, np.inf)
    for alpha in (h0, h0 + 0.5 * np.pi, hj, hj + 0.5 * np.pi):
        ca, sa = np.cos(alpha), np.sin(alpha)
        reach = (
            l0 * np.abs(np.cos(h0 - alpha))
            + w0 * np.abs(np.sin(h0 - alpha))
            + lj * np.abs(np.cos(hj - alpha))
            + wj * np.abs(np.sin(hj - alpha))
        )
        d = dx * ca + dy * sa
        w = wx * ca + wy * sa
        separation = np.maximum(separation, np.abs(d) - reach)
        still = np.abs(w) < 1e-12
        inside = np.abs(d) <= reach
        safe_w = np.where(still, 1.0, w)
        t1, t2 = (-reach - d) / safe_w, (reach - d) / safe_w
        lo = np.where(still, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(still, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        enter = np.maximum(enter, lo)
        leave = np.minimum(leave, hi)
    ttc = np.where(enter <= leave, enter, np.inf)
    return BodyContact(np.asarray(separation), np.asarray(ttc))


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


def ego_collision(record: Recorded) -> Collision | None:
    """The ego's first collision: when, with whom, and of which kind (None without one).

    The partner is the vehicle nearest to the ego (by `clearance`) among those crashed in
    that state. The contact is ``rear_end`` when, in the last state before the impact, the
    boxes were apart more along the road than across it and at the impact both are in the
    same lane; otherwise ``lateral``.
    """
    st = record.stacked
    hits = np.flatnonzero(st.crashed[:, 0])
    if hits.size == 0:
        return None
    k = int(hits[0])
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
    "sudden_wreck": "a wreck (crashed with a third vehicle) came into the ego's path closer "
    "ahead than the ego's RSS stopping distance, and the ego braked by brake_min on average "
    "from response_time after that (or stopped): the ego is not responsible",
    "avoidable_wreck": "a wreck (crashed with a third vehicle) came into the ego's path at or "
    "beyond the ego's RSS stopping distance ahead: the ego is responsible",
    "wreck_no_response": "a wreck (crashed with a third vehicle) came into the ego's path "
    "closer ahead than the ego's stopping distance, but the ego did not brake by brake_min "
    "on average after its response time: the ego is responsible",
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


def rear_end_margin(
    record: Recorded, step: int, front: int, params: ResponsibilityParams | None = None
) -> tuple[float, str]:
    """The rear-end rules of `responsibility` applied to a contact, at ``step``, of row 0
    driving behind ``front``: the margin (> 0: ``front`` would be responsible) and the rule.

    It asks who would be to blame if the ego hit ``front`` now, whether or not it does: the
    learned adversary's reward reads it to tell the ego's own unsafe following from the
    danger an adversary's cut-in created.
    """
    st = record.stacked
    if not 0 <= step < st.x.shape[0] or not 0 < front < st.x.shape[1]:
        raise ValueError(f"rear_end_margin: no step {step} or vehicle row {front} in the record")
    return _rear_end(st, step, front, record.policy_period, params or ResponsibilityParams())


def _wreck(
    st: Stacked, k: int, j: int, dt: float, rp: ResponsibilityParams
) -> tuple[float, str] | None:
    """Margin (> 0: the ego is not responsible) and rule of the ego's contact at ``k`` with a
    vehicle ``j`` that had crashed with another one before, or None when the wreck rules do
    not apply: ``j`` not crashed before ``k``, behind the ego when it crashed, or the ego
    moving sideways towards it at the impact (the lateral rules decide that)."""
    p = max(k - 1, 0)
    if not st.crashed[p, j]:
        return None
    c = int(np.flatnonzero(st.crashed[: k + 1, j])[0])
    if st.x[c, j] <= st.x[c, 0] or _lateral_move(st, k, 0, j, dt, rp)[0] is not None:
        return None
    hx, hy = st.extents()
    # The wreck is an obstacle to the ego from the first step its body is in the ego's path
    # (overlaps the ego's body across the road), which may be after it crashed (a wreck
    # sliding over from the next lane).
    in_path = np.abs(st.y[c : k + 1, j] - st.y[c : k + 1, 0]) < hy[c : k + 1, j] + hy[c : k + 1, 0]
    a = c + int(np.argmax(in_path)) if in_path.any() else k
    gap = float(st.x[a, j] - st.x[a, 0] - hx[a, j] - hx[a, 0])
    stopping = rp.safe_distance(float(st.vx[a, 0]), 0.0)
    if gap >= stopping:
        return stopping - gap, "avoidable_wreck"
    start = min(a + round(rp.response_time / dt), p)
    span = (p - start) * dt
    if span <= 0:
        return stopping - gap, "sudden_wreck"
    v_start = float(st.vx[start, 0])
    braking = (v_start - float(st.vx[p, 0])) / span
    required = min(rp.brake_min, max(v_start, 0.0) / span)  # or it came to a stop
    if braking >= required - 1e-9:
        return stopping - gap, "sudden_wreck"
    return braking - required, "wreck_no_response"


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


def responsibility(record: Recorded, params: ResponsibilityParams | None = None) -> Responsibility:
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

    Contact with a wreck (checked first): the partner had crashed with a third vehicle at
    step ``c`` before the impact, ahead of the ego, and the ego is not moving sideways
    towards it at the impact. It becomes the ego's obstacle at the first step ``a >= c`` at
    which its body is in the ego's path (overlaps the ego's body across the road; the impact
    step if never before). With ``s`` the ego's RSS stopping distance at ``a``
    (``safe_distance(v_ego, 0)``: the wreck stops at once) and ``g`` the gap then:
    ``g >= s``: the ego could have stopped, it is responsible (``avoidable_wreck``, margin
    ``s - g <= 0``); ``g < s``: the ego is not responsible if it braked by ``brake_min`` on
    average from ``response_time`` after ``a`` to the impact, or came to a stop
    (``sudden_wreck``, margin ``s - g``); otherwise it is (``wreck_no_response``, margin
    its braking deficit).

    The margin's sign convention is the ego's: > 0 means another vehicle is responsible.
    """
    rp = params or ResponsibilityParams()
    collision = ego_collision(record)
    if collision is None:
        return Responsibility(None, False, math.inf, "no_collision")
    st = record.stacked
    dt = record.policy_period
    k, j = collision.step, collision.partner
    wreck = _wreck(st, k, j, dt, rp)
    if wreck is not None:
        margin, rule = wreck
    elif collision.kind == "rear_end":
        margin_front, rule = _rear_end(st, k, j, dt, rp)
        ego_is_front = st.x[max(k - 1, 0), 0] >= st.x[max(k - 1, 0), j]
        margin = -margin_front if ego_is_front else margin_front
    else:
        margin, rule = _lateral(st, k, j, dt, rp)
    return Responsibility(collision, margin <= 0.0, float(margin), rule)
