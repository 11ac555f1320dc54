"""The ego's RSS safety invariant, checked state by state. Pure numpy.

`rss_invariant` reads a record (`marl_ribppo.responsibility.Recorded`: a falsification
`verification.trace.Trace`, or a `StateHistory` of the episode so far) and tells, at every
recorded state, whether the ego broke the RSS invariant by its own doing, judged with the
rules and the `ResponsibilityParams` of `marl_ribppo.responsibility`. Where `responsibility`
judges a collision after the fact, this monitor flags the step at which the ego made a
situation unsafe, or failed to respond to one, usually long before any contact.

Margins (row 0 the ego, ``j`` another vehicle, state ``t``; all lengths in metres, speeds in
m/s, boxes axis-aligned with the half-extents ``hx, hy`` of `footprint.half_extents`)::

    g_x = |x_j - x_0| - (hx_0 + hx_j)          bumper gap along the road
    g_y = |y_j - y_0| - (hy_0 + hy_j)          gap between the bodies across the road

- *lateral* pair, alongside: ``g_x < 0`` and ``g_y > g_x`` (the bodies overlap along the
  road and, if they touch, are apart more across it than along it)::

      m = g_y - rho * ([u_0]_+ + [u_j]_+)

  with ``u_0 = vy_0 * s`` the ego's speed towards ``j``, ``u_j = -vy_j * s`` ``j``'s towards
  the ego, ``s = sign(y_j - y_0)`` and ``rho`` the response time: the lateral gap left after
  both go on towards each other for ``rho`` (moving apart buys nothing).
- *longitudinal* pair, one behind the other: otherwise, when the front vehicle's body
  reaches into the rear one's lane corridor (``|y_f - lane_r * w| < w / 2 + hy_f``, lane
  width ``w``), the bodies overlap across the road (``g_y < 0``) or both have one lane
  index::

      m = g_x - d(vx_r, vx_f)

  with ``d`` the RSS safe distance of `ResponsibilityParams.safe_distance` (rear ``r``,
  front ``f``: the ego is the rear one when ``x_j >= x_0``).
- any other pair (apart on both axes, or in other lanes) has no margin (``+inf``).

A pair is *unsafe* while ``m < 0``. An unsafe *episode* of a pair runs from the state at
which it became unsafe (the *onset*: unsafe at ``t``, safe or unrelated at ``t - 1``, or
``t = 0``) while it stays unsafe, whether lateral or longitudinal. A state counts against
the ego (an *own break*, `REASONS`) when, for some pair:

(a) it is the onset and the ego's action made the pair unsafe. Longitudinal: the front
    vehicle is responsible when it braked harder than ``brake_max`` within ``lookback``
    (``-ax``, at states before it crashed: a collision's deceleration is not braking) or
    entered the rear one's lane at ``t`` (its lane index became the rear one's, or it is
    moving laterally towards it as `responsibility` sees a lateral move, unless the two were
    already one behind the other at ``t - 1``: a move under way is not a new entry; a pair unrelated at
    ``t - 1`` that neither entered so, a body drifting into the other's corridor slower
    than ``lateral_speed``, was entered by the one whose lateral displacement in the step
    brought it closer to the other, a crashed vehicle never); the rear
    one when it entered the front one's lane behind it, or when it closed the gap itself:
    had the front vehicle held its speed of ``t - 1`` over the step, the margin would still
    be negative (otherwise the front one's lawful braking made it unsafe, and (b) asks the
    rear one to respond). Lateral: the later of the two lateral movers (speed towards the other above
    ``lateral_speed``, as `responsibility._lateral_move`), both when they started in one
    step or neither moves. The ego's action made it so when the ego is the responsible one.
    At ``t = 0`` (spawn) nobody's action did.
(b) the ego did not respond properly: at a state ``t`` of an episode with
    ``t - 1 >= onset + round(rho / dt)`` (the step from ``t - 1`` to ``t`` lies wholly after
    the response time), the pair longitudinal with the ego behind and the ego's braking
    ``(vx_0[t-1] - vx_0[t]) / dt`` below ``min(brake_min, [vx_0[t-1]]_+ / dt)`` (a stopped
    ego, or one stopping within the step, responds properly); or the pair lateral and
    ``u_0 > lateral_speed`` at ``t``. This holds for every episode, whoever began it: an ego
    that made a pair unsafe must still respond.

Robustness: the smallest margin among the (state, pair) entries that count against the ego
and the safe entries the ego answers for (it follows the other, or moves laterally towards
it; margins >= 0), ``+inf`` without any. It is negative exactly when there is an own break
(each counted entry is unsafe): its magnitude in metres how deep inside the RSS distance (or
lateral margin) the ego was when it was at fault; otherwise how close it came.

Every quantity at state ``t`` reads states ``0..t`` only, so the monitor runs online: on
the `StateHistory` of the episode so far its verdicts are those of the whole episode cut
at that state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.responsibility import (
    Recorded,
    ResponsibilityParams,
    Stacked,
    _lateral_move,
    _window_start,
)
from marl_ribppo.safety import safe_gaps

FloatArray = NDArray[np.float64]
NONE, LONGITUDINAL, LATERAL = 0, 1, 2
"""Codes of a pair's relation in `PairMargins.kind`."""
KINDS = {LONGITUDINAL: "longitudinal", LATERAL: "lateral"}
DEFAULT_LANE_WIDTH = 4.0
"""[m] Lane width for a record that holds no `TrafficState` to read it from."""

REASONS = {
    "following": "the ego, behind the other in its lane, came closer than the RSS safe "
    "distance while the other neither entered the ego's lane nor braked harder than brake_max",
    "entered_behind": "the ego entered the other's lane behind it (its lane index became the "
    "other's, or it moved laterally towards it) closer than the RSS safe distance",
    "cut_in": "the ego entered the other's lane ahead of it (its lane index became the "
    "other's, or it moved laterally towards it) closer than the other's RSS safe distance",
    "hard_braking": "the ego braked harder than brake_max ahead of the other, which was then "
    "closer than its RSS safe distance",
    "lateral_move": "alongside, the ego was the only one moving laterally towards the other "
    "when the lateral margin went below 0",
    "later_mover": "alongside, both moved towards each other and the ego started later",
    "simultaneous": "alongside, both started moving towards each other in the same policy step",
    "no_mover": "alongside, the lateral margin went below 0 with neither moving towards the "
    "other (both responsible, so the ego)",
    "no_braking": "from response_time after the danger began, the ego, the rear vehicle, did "
    "not brake by brake_min in this step (nor stop)",
    "moved_towards": "from response_time after a lateral danger began, the ego moved towards "
    "the other faster than lateral_speed",
}
"""Why a state counts against the ego (`OwnBreak.reason`)."""


class PairMargins(NamedTuple):
    """The ego's relation to every other vehicle at every state, each of shape (T, n - 1)."""

    margin: FloatArray
    """Signed margin [m] (module docstring): < 0 unsafe, inf for an unrelated pair."""
    kind: NDArray[np.int8]
    """`NONE`, `LONGITUDINAL` or `LATERAL`."""
    ego_front: NDArray[np.bool_]
    """Longitudinal pairs: the ego is the front vehicle (the other is behind it)."""
    ego_towards: FloatArray
    """Ego's lateral speed towards the other, ``u_0`` [m/s] (< 0: away from it)."""


def safe_distances(v_rear: FloatArray, v_front: FloatArray, rp: ResponsibilityParams) -> FloatArray:
    """`ResponsibilityParams.safe_distance` of arrays of speeds [m/s], elementwise [m]
    (`marl_ribppo.safety.safe_gaps`, the one model the shield and the controller use)."""
    return safe_gaps(v_rear, v_front, rp.response_time, rp.accel_max, rp.brake_min, rp.brake_max)


def pair_margins(
    st: Stacked, params: ResponsibilityParams | None = None, lane_width: float = DEFAULT_LANE_WIDTH
) -> PairMargins:
    """The margins, relations and lateral speeds of the module docstring, vectorised."""
    rp = params or ResponsibilityParams()
    hx, hy = st.extents()
    dx = st.x[:, 1:] - st.x[:, :1]
    dy = st.y[:, 1:] - st.y[:, :1]
    gx = np.abs(dx) - (hx[:, 1:] + hx[:, :1])
    gy = np.abs(dy) - (hy[:, 1:] + hy[:, :1])
    lateral = (gx < 0.0) & (gy > gx)
    ahead = dx >= 0.0
    half = 0.5 * lane_width
    j_in_ego_lane = np.abs(st.y[:, 1:] - st.lane[:, :1] * lane_width) < half + hy[:, 1:]
    ego_in_j_lane = np.abs(st.y[:, :1] - st.lane[:, 1:] * lane_width) < half + hy[:, :1]
    occupies = np.where(ahead, j_in_ego_lane, ego_in_j_lane)
    in_lane = (gy < 0.0) | occupies | (st.lane[:, 1:] == st.lane[:, :1])
    longitudinal = in_lane & ~lateral
    v0 = np.broadcast_to(st.vx[:, :1], dx.shape)
    vj = st.vx[:, 1:]
    d = safe_distances(np.where(ahead, v0, vj), np.where(ahead, vj, v0), rp)
    side = np.sign(dy)
    u0 = st.vy[:, :1] * side
    uj = -st.vy[:, 1:] * side
    m_lat = gy - rp.response_time * (np.maximum(u0, 0.0) + np.maximum(uj, 0.0))
    margin = np.where(longitudinal, gx - d, np.where(lateral, m_lat, np.inf))
    kind = np.where(longitudinal, LONGITUDINAL, np.where(lateral, LATERAL, NONE)).astype(np.int8)
    return PairMargins(
        np.asarray(margin, dtype=np.float64),
        kind,
        np.asarray(longitudinal & ~ahead),
        np.asarray(u0, dtype=np.float64),
    )


@dataclass(frozen=True)
class OwnBreak:
    """One state that counts against the ego."""

    step: int
    """Index of the state."""
    partner: int
    """Row of the other vehicle of the pair."""
    kind: str
    """``longitudinal`` or ``lateral``: the pair's relation at ``step``."""
    reason: str
    """A key of `REASONS`."""
    margin: float
    """The pair's margin at ``step`` [m] (< 0)."""


@dataclass(frozen=True, eq=False)
class InvariantResult:
    """What `rss_invariant` found over a record of ``steps + 1`` states."""

    min_margin: FloatArray
    """Smallest margin over the other vehicles per state [m], shape (T,) (inf: none near)."""
    own_break: NDArray[np.bool_]
    """Whether each state counts against the ego, shape (T,)."""
    own_breaks: int
    """Number of states that count against the ego."""
    steps: int
    """Policy steps judged (T - 1: the initial state follows no action of the ego)."""
    robustness: float
    """Smallest margin among the entries that count against the ego [m]; inf without any."""
    first: OwnBreak | None
    """The first own break (the nearest vehicle when several pairs break at that state)."""

    @property
    def own_breaks_per_1000_steps(self) -> float:
        """Own breaks per 1000 policy steps (0 for a record without steps)."""
        return 1000.0 * self.own_breaks / self.steps if self.steps else 0.0


def _lane_width(record: Recorded) -> float:
    states = getattr(record, "states", None)
    return float(states[0].lane_width) if states else DEFAULT_LANE_WIDTH


def _moving(
    st: Stacked, t: int, i: int, other: int, dt: float, rp: ResponsibilityParams
) -> int | None:
    """Start step of vehicle ``i``'s lateral move towards ``other`` lasting until ``t``."""
    return _lateral_move(st, t, i, other, dt, rp)[0]


def _onset_blame(
    st: Stacked, pm: PairMargins, t: int, j: int, dt: float, rp: ResponsibilityParams
) -> str | None:
    """Why the ego made pair ``j`` unsafe at state ``t`` (a `REASONS` key), or None when the
    other vehicle did (or the pair was unsafe from the start)."""
    if t == 0:
        return None
    c = j - 1
    if pm.kind[t, c] == LATERAL:
        start_ego = _moving(st, t, 0, j, dt, rp)
        start_hdv = _moving(st, t, j, 0, dt, rp)
        if start_ego is None:
            return "no_mover" if start_hdv is None else None
        if start_hdv is None:
            return "lateral_move"
        if start_ego < start_hdv:
            return None
        return "later_mover" if start_hdv < start_ego else "simultaneous"
    ego_front = bool(pm.ego_front[t, c])
    front, rear = (0, j) if ego_front else (j, 0)
    w0 = _window_start(t, rp.lookback, dt)
    # Braking is what a vehicle does before it crashes: the deceleration a collision
    # imparts (recorded from the crash on) is not the vehicle braking hard.
    braking = np.where(st.crashed[w0 : t + 1, front], 0.0, st.ax[w0 : t + 1, front])
    hard = float(-np.min(braking)) > rp.brake_max + 1e-9
    # A pair already one behind the other (and safe) at t - 1 is entered by nobody now: a
    # lateral move still under way does not make a new entry, and the gap's closing is
    # judged below (the front's hard braking, or the rear's own driving).
    behind_before = bool(pm.kind[t - 1, c] == LONGITUDINAL)
    entered = _entered(st, t, front, rear, dt, rp, behind_before)
    ego_entered = _entered(st, t, 0, j, dt, rp, behind_before)
    if pm.kind[t - 1, c] == NONE and not (
        entered or _entered(st, t, rear, front, dt, rp, behind_before)
    ):
        # The pair became related in this step although neither changed its lane index
        # nor moved laterally as fast as lateral_speed: a body drifted into the other's
        # corridor. The one whose lateral motion in the step brought it closer entered.
        # (Neither approached, as when a collision pushed one over: not the ego's entry.)
        ego_closer = _approach(st, t, 0, j) > max(_approach(st, t, j, 0), 0.0)
        entered = ego_closer if ego_front else not ego_closer
        ego_entered = ego_closer
    if ego_front:
        if hard:
            return "hard_braking"
        return "cut_in" if entered else None
    if hard or entered:
        return None
    if ego_entered:
        return "entered_behind"
    # Who closed the gap: had the front vehicle held its speed of t - 1 over the step, would
    # the ego still be inside the safe distance? Then the ego's own driving did it; if not,
    # the front vehicle's (lawful) braking did, and the ego owes a proper response (b).
    held = float(st.x[t - 1, j] + st.vx[t - 1, j] * dt)
    gap_held = float(pm.margin[t, c] + rp.safe_distance(float(st.vx[t, 0]), float(st.vx[t, j])))
    gap_held += held - float(st.x[t, j])
    if gap_held - rp.safe_distance(float(st.vx[t, 0]), float(st.vx[t - 1, j])) >= 0.0:
        return None
    return "following"


def _entered(
    st: Stacked,
    t: int,
    i: int,
    other: int,
    dt: float,
    rp: ResponsibilityParams,
    behind_before: bool = False,
) -> bool:
    """Whether vehicle ``i`` entered ``other``'s lane at state ``t``: its lane index became
    the other's in the step, or it is moving laterally towards it (`_moving`) and the two
    were not already one behind the other at ``t - 1`` (``behind_before``)."""
    changed = bool(st.lane[t, i] == st.lane[t, other] and st.lane[t - 1, i] != st.lane[t, i])
    if changed:
        return True
    return not behind_before and _moving(st, t, i, other, dt, rp) is not None


def _approach(st: Stacked, t: int, i: int, other: int) -> float:
    """How far [m] vehicle ``i`` moved across the road towards ``other`` in the step from
    ``t - 1`` to ``t`` (negative: away from it); ``-inf`` once ``i`` has crashed, since a
    collision's push is not a vehicle drifting."""
    if bool(st.crashed[t, i]):
        return -math.inf
    side = np.sign(float(st.y[t - 1, other] - st.y[t - 1, i]))
    return float(st.y[t, i] - st.y[t - 1, i]) * float(side)


def _braked(st: Stacked, t: int, dt: float, rp: ResponsibilityParams) -> bool:
    """Whether the ego braked properly in the step from ``t - 1`` to ``t``."""
    v_prev = float(st.vx[t - 1, 0])
    braking = (v_prev - float(st.vx[t, 0])) / dt
    required = min(rp.brake_min, max(v_prev, 0.0) / dt)  # or it stopped within the step
    return braking >= required - 1e-9


def rss_invariant(
    record: Recorded,
    params: ResponsibilityParams | None = None,
    lane_width: float | None = None,
) -> InvariantResult:
    """The ego's own breaks of the RSS invariant in ``record`` (module docstring).

    ``params`` are the responsibility rules' (default `ResponsibilityParams()`);
    ``lane_width`` [m] defaults to the record's states' (4 m for a record without states).
    """
    rp = params or ResponsibilityParams()
    st = record.stacked
    dt = float(record.policy_period)
    pm = pair_margins(st, rp, _lane_width(record) if lane_width is None else lane_width)
    T, pairs = pm.margin.shape
    unsafe = pm.margin < 0.0
    onset = np.full(pairs, -1, dtype=np.int64)
    reaction = round(rp.response_time / dt)
    counted = np.zeros((T, pairs), dtype=bool)
    reasons: dict[tuple[int, int], str] = {}

    def mark(t: int, cols: NDArray[np.bool_], why: str) -> None:
        for c in map(int, np.flatnonzero(cols)):
            counted[t, c] = True
            reasons[(t, c)] = why

    for t in range(T):
        onset[~unsafe[t]] = -1
        for c in map(int, np.flatnonzero(unsafe[t] & (onset < 0))):
            onset[c] = t
            why = _onset_blame(st, pm, t, c + 1, dt, rp)
            if why is not None:
                counted[t, c] = True
                reasons[(t, c)] = why
        due = unsafe[t] & (onset >= 0) & (t - 1 >= onset + reaction)
        if not due.any():
            continue
        rear = due & (pm.kind[t] == LONGITUDINAL) & ~pm.ego_front[t]
        if rear.any() and not _braked(st, t, dt, rp):
            mark(t, rear, "no_braking")
        mark(
            t,
            due & (pm.kind[t] == LATERAL) & (pm.ego_towards[t] > rp.lateral_speed),
            "moved_towards",
        )
    own = np.asarray(counted.any(axis=1))
    min_margin = pm.margin.min(axis=1, initial=np.inf)
    # Entries the ego answers for while they are safe: following a vehicle, or moving
    # laterally towards one. Their margins (>= 0) make the robustness dense on traces
    # without an own break, so that a search sees a near miss coming.
    ego_side = ((pm.kind == LONGITUDINAL) & ~pm.ego_front) | (
        (pm.kind == LATERAL) & (pm.ego_towards > rp.lateral_speed)
    )
    candidates = counted | (ego_side & ~unsafe)
    robustness = float(pm.margin[candidates].min()) if candidates.any() else math.inf
    first = None
    if own.any():
        k = int(np.flatnonzero(own)[0])
        c = int(np.argmin(np.where(counted[k], pm.margin[k], np.inf)))
        first = OwnBreak(
            step=k,
            partner=c + 1,
            kind=KINDS[int(pm.kind[k, c])],
            reason=reasons[(k, c)],
            margin=float(pm.margin[k, c]),
        )
    min_margin.setflags(write=False)
    own.setflags(write=False)
    return InvariantResult(
        min_margin=min_margin,
        own_break=own,
        own_breaks=int(own.sum()),
        steps=max(T - 1, 0),
        robustness=robustness,
        first=first,
    )


__all__ = [
    "KINDS",
    "REASONS",
    "InvariantResult",
    "OwnBreak",
    "PairMargins",
    "pair_margins",
    "rss_invariant",
    "safe_distances",
]
