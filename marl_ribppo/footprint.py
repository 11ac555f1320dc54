"""Vehicle bodies, not lane labels: rotated footprints and the lane corridors they reach.

A vehicle's body is its rectangle (length along its heading, width across) at its heading.
Its axis-aligned extent is ``x +- hx`` and ``y +- hy`` with the half-extents

    hx = (L |cos h| + W |sin h|) / 2        hy = (L |sin h| + W |cos h|) / 2

(`half_extents`). A lane's corridor is the band of the road between its two lane lines,
``|y - lane * lane_width| < lane_width / 2``. A vehicle *occupies* a lane when its body
reaches into that corridor (an open overlap: touching the lane line does not count). A car
driving along its lane occupies that lane only; one half-way through a lane change, or a
wreck at an angle across a lane line, occupies two.

The shield's lane-keeping check, the MPC's front-gap constraint, the shield's target-lane
neighbours and the specs' front gaps all read the vehicles that occupy a lane, through
`occupants`, `corridor_neighbours` and `front_in_corridors`, and measure gaps between the
bodies' extents along the road (`longitudinal_gap`). The nearest-centre ``lane`` label of a
`TrafficState` is not what they trust: a wreck labelled with the neighbouring lane still
blocks the ego's.

The ego's own body counts the same way. The lanes it guards ahead (`guarded_lanes`) are
every lane its body reaches into, plus the lane its controller heads for: half-way through a
lane change it still guards the lane it is leaving, until its body has left that corridor,
although its label has already moved on.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.state import TrafficState

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
NO_VEHICLE = -1


def half_extents(
    length: FloatArray, width: FloatArray, heading: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Half-extents ``(hx, hy)`` [m] of the axis-aligned boxes around rotated rectangles."""
    c, s = np.abs(np.cos(heading)), np.abs(np.sin(heading))
    return 0.5 * (length * c + width * s), 0.5 * (length * s + width * c)


def state_extents(state: TrafficState) -> tuple[FloatArray, FloatArray]:
    """`half_extents` of every vehicle of ``state``."""
    return half_extents(state.length, state.width, state.heading)


def occupants(state: TrafficState, lanes: Iterable[int], hy: FloatArray | None = None) -> BoolArray:
    """Which vehicles' bodies reach into the corridor of any of ``lanes``, shape (n,)."""
    if hy is None:
        _, hy = state_extents(state)
    out = np.zeros(state.n_vehicles, dtype=bool)
    half = 0.5 * state.lane_width
    for lane in lanes:
        centre = lane * state.lane_width
        out |= (state.y + hy > centre - half) & (state.y - hy < centre + half)
    return out


def body_lanes(state: TrafficState, row: int = 0) -> tuple[int, ...]:
    """The lanes of the road whose corridors ``row``'s body reaches into, ascending.

    A vehicle centred in its lane occupies that lane alone; one straddling a lane line, or
    at an angle, occupies two. Empty for a body wholly off the road.
    """
    _, hy = half_extents(state.length[row], state.width[row], state.heading[row])
    half = 0.5 * state.lane_width
    low, high = float(state.y[row] - hy), float(state.y[row] + hy)
    return tuple(
        lane
        for lane in range(state.lane_count)
        if high > lane * state.lane_width - half and low < lane * state.lane_width + half
    )


def guarded_lanes(state: TrafficState, target_lane: int | None = None) -> tuple[int, ...]:
    """The lanes the ego guards ahead, ascending: those its body occupies (`body_lanes`),
    its lane label's and ``target_lane`` (the lane its controller heads for), if given."""
    lanes = set(body_lanes(state, 0))
    lanes.add(int(state.lane[0]))
    if target_lane is not None:
        lanes.add(int(target_lane))
    return tuple(sorted(lanes))


def longitudinal_gap(state: TrafficState, front: int, rear: int = 0) -> float:
    """Gap [m] along the road between the bodies of ``rear`` and ``front`` (negative when
    their extents overlap along the road)."""
    hx, _ = state_extents(state)
    return float((state.x[front] - hx[front]) - (state.x[rear] + hx[rear]))


def corridor_neighbours(state: TrafficState, lane: int, row: int = 0) -> tuple[int, int]:
    """The nearest vehicles ahead of and behind ``row`` among those occupying ``lane``.

    Ahead: centre at or beyond ``row``'s, nearest by the gap between the bodies; behind:
    centre strictly before, nearest likewise. `NO_VEHICLE` where there is none; ties go to
    the lowest row.
    """
    hx, hy = state_extents(state)
    inside = occupants(state, (lane,), hy)
    inside[row] = False
    dx = state.x - state.x[row]
    ahead = inside & (dx >= 0.0)
    behind = inside & (dx < 0.0)
    front = rear = NO_VEHICLE
    if ahead.any():
        rows = np.flatnonzero(ahead)
        front = int(rows[np.argmin((dx - hx)[rows])])
    if behind.any():
        rows = np.flatnonzero(behind)
        rear = int(rows[np.argmin((-dx - hx)[rows])])
    return front, rear


def front_in_corridors(
    state: TrafficState, lanes: Iterable[int], row: int = 0
) -> tuple[int, float]:
    """The nearest vehicle ahead of ``row`` occupying any of ``lanes`` and the gap [m]
    between the bodies along the road (`longitudinal_gap`); ``(NO_VEHICLE, inf)`` when
    there is none. Of two lanes' fronts the nearer wins, ties the lowest row."""
    best, best_gap = NO_VEHICLE, float("inf")
    for lane in lanes:
        front, _ = corridor_neighbours(state, lane, row)
        if front == NO_VEHICLE:
            continue
        gap = longitudinal_gap(state, front, row)
        if gap < best_gap or (gap == best_gap and front < best):
            best, best_gap = front, gap
    return best, best_gap
