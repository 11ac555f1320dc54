"""The HDV selection rule on hand-built scenes (reading documented in marl_ribppo.selection).

Ego in lane 1 (y = 4) at x = 0 unless said otherwise; all vehicles 5 m long, so a centre
distance d leaves a bumper-to-bumper gap of d - 5.
"""

import numpy as np
import pytest

from marl_ribppo import SelectionParams, TrafficState, select_surrounding
from marl_ribppo.selection import NO_VEHICLE, front_gap, neighbours


def scene(*vehicles, ego=(0.0, 4.0)):
    xs = [ego[0]] + [v[0] for v in vehicles]
    ys = [ego[1]] + [v[1] for v in vehicles]
    return TrafficState(x=xs, y=ys, vx=[25.0] * len(xs))


def test_own_lane_front_and_rear_always_count_and_nothing_else_far():
    # rows: 1 front (x=10), 2 rear (x=-10), 3 second front (x=40) in the ego's lane
    s = scene((10, 4), (-10, 4), (40, 4))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2])


def test_boxed_in_ego_keeps_only_nearest_vehicle_per_adjacent_lane():
    # own-lane gaps 5 + 5 = 10 m <= 20 m: boxed in.
    s = scene((10, 4), (-10, 4), (3, 0), (-20, 0), (25, 8), (40, 8))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2, 3, 5])


def test_open_lane_keeps_every_adjacent_vehicle_within_range():
    # own front at 30 (gap 25), no rear: combined gap unbounded > 20 m.
    # lane 0: x=3 (side by side), x=-20 (gap 15), x=-60 (gap 55 > 30: out)
    # lane 2: x=25 (gap 20), x=40 (gap 35: out)
    s = scene((30, 4), (3, 0), (-20, 0), (-60, 0), (25, 8), (40, 8))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2, 3, 5])


def test_range_boundary_is_inclusive():
    # gap exactly 30 m (centre 35 m ahead) is within range; 30.5 m is not.
    s = scene((35, 0), (-35.5, 0))
    np.testing.assert_array_equal(select_surrounding(s), [1])


def test_combined_gap_exactly_at_threshold_is_boxed():
    # gaps 10 + 10 = 20 m, not > 20: only the nearest adjacent vehicle counts.
    s = scene((15, 4), (-15, 4), (2, 0), (-12, 0))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2, 3])
    # one more metre of room opens the lanes.
    s = scene((16, 4), (-15, 4), (2, 0), (-12, 0))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2, 3, 4])


def test_lateral_overlap_counts_when_open_whatever_the_distance():
    # lane-0 vehicle 80 m ahead at y = 1.5: its body (0.5..2.5) reaches the ego lane (2..6).
    s = scene((80, 1.5), (-90, 0.0))
    np.testing.assert_array_equal(select_surrounding(s), [1])


def test_lateral_overlap_does_not_widen_a_boxed_selection():
    s = scene((10, 4), (-10, 4), (80, 1.5), (-2, 0.0))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2, 4])


def test_two_lanes_away_never_counts():
    s = scene((2, 8), (-3, 8), ego=(0.0, 0.0))
    assert select_surrounding(s).size == 0


def test_edge_lane_has_one_adjacent_lane_and_empty_scene():
    s = scene((5, 4), (-30, 4), (-40, 4), ego=(0.0, 0.0))
    np.testing.assert_array_equal(select_surrounding(s), [1, 2])
    assert select_surrounding(TrafficState(x=[0], y=[4], vx=[20])).size == 0


def test_params_change_the_rule():
    s = scene((30, 4), (-20, 0))
    assert 2 in select_surrounding(s)
    assert 2 in select_surrounding(s, SelectionParams(gap_threshold=30.0))  # nearest still
    narrow = SelectionParams(longitudinal_range=10.0)
    assert 2 not in select_surrounding(s, narrow)
    with pytest.raises(ValueError, match="gap_threshold"):
        SelectionParams(gap_threshold=-1.0)


def test_neighbours_and_front_gap():
    s = scene((10, 4), (-10, 4), (30, 4), (5, 0))
    assert neighbours(s, 1) == (1, 2)
    assert neighbours(s, 0) == (4, NO_VEHICLE)
    assert neighbours(s, 2) == (NO_VEHICLE, NO_VEHICLE)
    assert front_gap(s) == pytest.approx(5.0)
    assert front_gap(s, lane=2) == float("inf")
