"""Which HDVs count for the ego: the paper's selection rule (Section VII).

The paper's rule, in our words: the front and rear vehicles in the AV's own lane always
count. For each adjacent lane, when "the total gap between the AV and nearest front/rear
vehicles in its lane exceeds 20 m", every vehicle within the AV's longitudinal range or with
lateral overlap counts; otherwise only the nearest vehicle of that adjacent lane counts.

The sentence leaves three things open. Our reading, which the tests pin on hand-built scenes:

1. *Whose lane the gap is measured in*: "its lane" is the AV's own lane (the pronoun's
   antecedent is the AV). The combined gap is the bumper-to-bumper gap to the own-lane front
   vehicle plus the one to the own-lane rear vehicle; a missing vehicle counts as an
   unbounded gap. A large combined gap means the AV has room to move along its lane, so it
   can end up beside any vehicle of an adjacent lane near it: all of those matter. A small
   one means the AV is boxed in and only the nearest adjacent vehicle on each side matters.
2. *The longitudinal range*: an adjacent-lane vehicle is within range when its
   bumper-to-bumper longitudinal distance to the AV is at most
   ``SelectionParams.longitudinal_range`` (30 m by default: a little over one second of
   travel at highway speed, the horizon of a lane change). Vehicles side by side with the AV
   (longitudinal overlap) have distance 0 and are always within range.
3. *Lateral overlap*: an adjacent-lane vehicle whose body reaches into the AV's lane (its
   lateral extent overlaps the band of the AV's lane), i.e. one that is drifting or cutting
   towards the AV, counts whatever its distance.

Vehicles two or more lanes away never count. Crashed vehicles still count: they are
obstacles. Lanes are the nearest-centre lanes of `TrafficState.lane`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import check_bounds, param
from marl_ribppo.state import TrafficBatch, TrafficState

IntArray = NDArray[np.int64]

NO_VEHICLE = -1


@dataclass(frozen=True)
class SelectionParams:
    """Parameters of the selection rule."""

    gap_threshold: float = param(20.0, lo=0.0, unit="m")
    """Combined own-lane front + rear gap above which the adjacent lanes are open [m]."""
    longitudinal_range: float = param(30.0, lo=0.0, unit="m")
    """Bumper-to-bumper longitudinal distance within which an adjacent vehicle counts [m]."""

    def __post_init__(self) -> None:
        check_bounds(self, "SelectionParams")


DEFAULT_SELECTION = SelectionParams()


def longitudinal_gaps(state: TrafficState, row: int = 0) -> np.ndarray:
    """Bumper-to-bumper longitudinal distance [m] from vehicle ``row`` to every vehicle.

    Zero when the two overlap longitudinally; the entry for ``row`` itself is 0.
    """
    half = 0.5 * (state.length + state.length[row])
    return np.maximum(np.abs(state.x - state.x[row]) - half, 0.0)


def neighbours(state: TrafficState, lane: int, row: int = 0) -> tuple[int, int]:
    """Row indices of the nearest vehicles ahead of and behind vehicle ``row`` in ``lane``.

    "Ahead" means a centre at or beyond the vehicle's own (``x_i >= x_row``), "behind"
    strictly before it. Either is `NO_VEHICLE` (-1) when the lane has none.
    """
    others = np.arange(state.n_vehicles) != row
    in_lane = others & (state.lane == lane)
    dx = state.x - state.x[row]
    ahead = in_lane & (dx >= 0)
    behind = in_lane & (dx < 0)
    front = int(np.flatnonzero(ahead)[np.argmin(dx[ahead])]) if ahead.any() else NO_VEHICLE
    rear = int(np.flatnonzero(behind)[np.argmax(dx[behind])]) if behind.any() else NO_VEHICLE
    return front, rear


def front_gap(state: TrafficState, lane: int | None = None, row: int = 0) -> float:
    """Bumper-to-bumper gap [m] from vehicle ``row`` to the nearest vehicle ahead in ``lane``.

    ``lane`` defaults to the vehicle's own lane; ``inf`` when nothing is ahead.
    """
    lane = int(state.lane[row]) if lane is None else lane
    front, _ = neighbours(state, lane, row)
    if front == NO_VEHICLE:
        return float("inf")
    return float(state.x[front] - state.x[row] - 0.5 * (state.length[front] + state.length[row]))


def select_surrounding(
    state: TrafficState, params: SelectionParams = DEFAULT_SELECTION
) -> IntArray:
    """Row indices (sorted, ego excluded) of the HDVs that count for the ego (row 0).

    See the module docstring for the reading of the paper's rule; `keep_surrounding` is
    the same rule for a batch of scenes at once (tests/test_batch_components.py checks that the two
    agree).
    """
    ego_lane = int(state.lane[0])
    gaps = longitudinal_gaps(state, 0)
    keep = np.zeros(state.n_vehicles, dtype=bool)

    front, rear = neighbours(state, ego_lane, 0)
    combined = 0.0
    for idx in (front, rear):
        if idx == NO_VEHICLE:
            combined = float("inf")
        else:
            keep[idx] = True
            combined += float(gaps[idx])
    lanes_open = combined > params.gap_threshold

    band_low = (ego_lane - 0.5) * state.lane_width
    band_high = (ego_lane + 0.5) * state.lane_width
    reaches_in = (state.y + 0.5 * state.width > band_low) & (
        state.y - 0.5 * state.width < band_high
    )
    is_hdv = np.arange(state.n_vehicles) > 0

    for lane in (ego_lane - 1, ego_lane + 1):
        if not 0 <= lane < state.lane_count:
            continue
        in_lane = is_hdv & (state.lane == lane)
        if not in_lane.any():
            continue
        if lanes_open:
            keep |= in_lane & ((gaps <= params.longitudinal_range) | reaches_in)
        else:
            candidates = np.flatnonzero(in_lane)
            # Nearest by bumper-to-bumper distance, ties broken by centre distance.
            order = np.lexsort((np.abs(state.x[candidates] - state.x[0]), gaps[candidates]))
            keep[candidates[order[0]]] = True
    keep[0] = False
    return np.flatnonzero(keep).astype(np.int64)


def keep_surrounding(
    batch: TrafficBatch, params: SelectionParams = DEFAULT_SELECTION
) -> NDArray[np.bool_]:
    """`select_surrounding` of every scene of ``batch`` at once: a (B, N) mask, True where
    the vehicle of that column counts for the scene's ego (column 0, always False).

    The rule on arrays: each scene's nearest own-lane vehicles ahead (``x_i >= x_ego``,
    the nearest centre; a tie goes to the lower row) and behind, their combined
    bumper-to-bumper gap (infinite when one is missing), and per adjacent lane either every
    vehicle within the longitudinal range or reaching into the ego's lane (the gap above
    the threshold), or the nearest by bumper-to-bumper distance, ties broken by centre
    distance, then by row.
    """
    n_scenes, n = batch.x.shape
    x, lane = batch.x, batch.lane
    ego_lane = lane[:, :1]
    dx = x - x[:, :1]
    gaps = np.maximum(np.abs(dx) - 0.5 * (batch.length + batch.length[:, :1]), 0.0)
    is_hdv = np.arange(n) > 0
    keep = np.zeros((n_scenes, n), dtype=bool)
    scenes = np.arange(n_scenes)

    own = is_hdv & (lane == ego_lane)
    ahead = own & (dx >= 0)
    behind = own & (dx < 0)
    has_front, has_rear = ahead.any(axis=1), behind.any(axis=1)
    front = np.argmin(np.where(ahead, dx, np.inf), axis=1)
    rear = np.argmax(np.where(behind, dx, -np.inf), axis=1)
    keep[scenes[has_front], front[has_front]] = True
    keep[scenes[has_rear], rear[has_rear]] = True
    combined = np.where(has_front & has_rear, gaps[scenes, front] + gaps[scenes, rear], np.inf)
    lanes_open = (combined > params.gap_threshold)[:, None]

    band_low = (ego_lane - 0.5) * batch.lane_width
    band_high = (ego_lane + 0.5) * batch.lane_width
    half_width = 0.5 * batch.width
    reaches_in = (batch.y + half_width > band_low) & (batch.y - half_width < band_high)
    near = (gaps <= params.longitudinal_range) | reaches_in
    centre = np.abs(dx)
    for side in (-1, 1):
        side_lane = ego_lane + side
        in_lane = is_hdv & (lane == side_lane) & ((side_lane >= 0) & (side_lane < batch.lane_count))
        keep |= lanes_open & in_lane & near
        # boxed in: the nearest of the lane by bumper-to-bumper gap, then centre distance
        nearest_gap = np.where(in_lane, gaps, np.inf).min(axis=1, keepdims=True)
        tied = in_lane & (gaps == nearest_gap)
        nearest = np.argmin(np.where(tied, centre, np.inf), axis=1)
        boxed = ~lanes_open[:, 0] & in_lane.any(axis=1)
        keep[scenes[boxed], nearest[boxed]] = True
    keep[:, 0] = False
    return keep
