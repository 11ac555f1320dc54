"""Bodies, not labels: properties of the rotated footprints and the lanes they occupy, and
the shield, the MPC's front vehicle and the specs reading them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from marl_ribppo.actions import Action
from marl_ribppo.footprint import (
    NO_VEHICLE,
    body_lanes,
    corridor_neighbours,
    front_in_corridors,
    guarded_lanes,
    half_extents,
    longitudinal_gap,
    occupants,
)
from marl_ribppo.shield import SafetyShield, ShieldParams
from marl_ribppo.shield.reference import reference_check
from marl_ribppo.state import TrafficState

W = 4.0  # lane width [m]


def corners_y(y: float, length: float, width: float, heading: float) -> list[float]:
    """The lateral positions of a rectangle's four corners (the brute-force definition)."""
    c, s = math.cos(heading), math.sin(heading)
    return [
        y + sx * 0.5 * length * s + sy * 0.5 * width * c for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)
    ]


@settings(max_examples=200, deadline=None)
@given(
    y=st.floats(-3.0, 11.0),
    heading=st.floats(-math.pi, math.pi),
    length=st.floats(3.0, 12.0),
    width=st.floats(1.5, 3.0),
)
@example(y=6.0, heading=0.0, length=5.0, width=2.0)  # reaches 1 m into lane 1
@example(y=7.0, heading=0.0, length=5.0, width=2.0)  # touches the line only
@example(y=2.0, heading=math.pi / 2, length=5.0, width=2.0)  # a wreck across a lane line
def test_a_body_occupies_exactly_the_lanes_its_corners_reach(y, heading, length, width):
    """Occupancy is the open overlap of the body's lateral extent (its corners' span) with
    a lane's corridor: the half-extent formula is the corners' span, exactly."""
    state = TrafficState(
        x=[0.0, 50.0],
        y=[4.0, y],
        vx=[20.0, 0.0],
        heading=[0.0, heading],
        length=[5.0, length],
        width=[2.0, width],
    )
    low, high = min(corners_y(y, length, width, heading)), max(corners_y(y, length, width, heading))
    _, hy = half_extents(np.array([length]), np.array([width]), np.array([heading]))
    assert y - hy[0] == pytest.approx(low, abs=1e-9) and y + hy[0] == pytest.approx(high, abs=1e-9)
    for lane in range(3):
        band = ((lane - 0.5) * W, (lane + 0.5) * W)
        expected = high > band[0] + 1e-9 and low < band[1] - 1e-9
        if abs(high - band[0]) > 1e-9 and abs(low - band[1]) > 1e-9:
            assert bool(occupants(state, (lane,))[1]) == expected


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, math.pi / 2), st.floats(-1.9, 1.9))
def test_turning_a_car_never_frees_a_lane(heading, offset):
    """For a car longer than wide, |sin| grows and hy = (L|sin| + W|cos|)/2 grows with the
    angle on [0, pi/2] (its derivative is (L cos - W sin) / 2 >= 0 while tan < L / W, and
    past that the span is already at least the length); so the lanes occupied at heading 0
    stay occupied when the car turns."""
    base = TrafficState(x=[0.0, 30.0], y=[4.0, 4.0 + offset], vx=[20.0, 0.0])
    turned = base.replace(heading=np.array([0.0, heading]))
    for lane in range(3):
        if occupants(base, (lane,))[1]:
            assert occupants(turned, (lane,))[1]


def test_a_wreck_across_the_lane_line_is_the_ego_lanes_front_vehicle():
    """The campaigns' pile-up: a wreck at 90 degrees centred on the line between lanes 0 and 1
    (labelled lane 0 by rounding, 1.99 m off the line) blocks the ego in lane 1."""
    wreck_y = 1.99
    state = TrafficState(
        x=[0.0, 20.0],
        y=[4.0, wreck_y],
        vx=[19.0, 0.0],
        heading=[0.0, math.pi / 2],
        crashed=[False, True],
    )
    assert state.lane[1] == 0  # the label says "another lane"
    assert occupants(state, (1,)).tolist() == [True, True]
    front, gap = front_in_corridors(state, [1])
    assert front == 1
    assert gap == pytest.approx(20.0 - 1.0 - 2.5)  # the wreck's 2 m width lies along the road
    assert corridor_neighbours(state, 1) == (1, NO_VEHICLE)
    assert longitudinal_gap(state, 1) == pytest.approx(gap)
    shield = SafetyShield(ShieldParams(lane_keeping="headway"))
    for action in (Action.IDLE, Action.FASTER):
        decision = shield.check(state, action)
        assert not decision.allowed and decision.action is Action.SLOWER
        assert decision.gap_margin == pytest.approx(gap - (5.0 + 1.0 * 19.0))
        assert reference_check(state, action).allowed is False


def test_the_mpc_front_vehicle_is_the_wreck_too():
    from marl_ribppo.ego_stack import ego_front

    state = TrafficState(x=[0.0, 40.0], y=[4.0, 1.99], vx=[19.0, 0.0], heading=[0.0, math.pi / 2])
    gap, speed = ego_front(state, 1)
    assert gap == pytest.approx(36.5) and speed == 0.0


@st.composite
def scenes_with_bodies(draw):
    """Scenes with some vehicles at any heading (wrecks) or mid lane change, apart enough
    along the road that no bodies overlap."""
    n = draw(st.integers(1, 6))
    xs = [0.0] + [draw(st.sampled_from([-1, 1])) * (12.0 + 14.0 * k) for k in range(n)]
    ys = [draw(st.floats(-1.5, 9.5))] + [draw(st.floats(-1.9, 9.9)) for _ in range(n)]
    headings = [draw(st.sampled_from([0.0, draw(st.floats(-0.3, 0.3))]))] + [
        draw(st.sampled_from([0.0, draw(st.floats(-math.pi, math.pi))])) for _ in range(n)
    ]
    vx = [draw(st.floats(0.0, 35.0)) for _ in range(n + 1)]
    return TrafficState(x=xs, y=ys, vx=vx, heading=headings)


@settings(max_examples=150, deadline=None)
@given(scenes_with_bodies(), st.sampled_from(list(Action)), st.sampled_from([None, 0, 1, 2]))
def test_the_fused_shield_agrees_with_the_reference_on_rotated_bodies(state, action, target):
    """The fast pass and the plain loop read the same bodies: same decision, same margins."""
    if target is not None and abs(target - int(state.lane[0])) > 1:
        target = None
    fast = SafetyShield().check(state, action, target_lane=target)
    slow = reference_check(state, action, target_lane=target)
    assert (fast.action, fast.allowed, fast.reason) == (slow.action, slow.allowed, slow.reason)
    for a, b in ((fast.gap_margin, slow.gap_margin), (fast.risk, slow.risk)):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize(
    ("y", "heading", "lanes"),
    [
        (4.0, 0.0, (1,)),  # centred: [3, 5] inside lane 1's [2, 6]
        (2.0, 0.0, (0, 1)),  # on the line: [1, 3]
        (5.1, 0.0, (1, 2)),  # [4.1, 6.1] reaches 0.1 m over the line at 6
        (5.0, 0.0, (1,)),  # [4, 6] touches the line only
        (4.0, 0.5, (0, 1, 2)),  # hy = (5 sin 0.5 + 2 cos 0.5) / 2 = 2.076: [1.92, 6.08]
        (-5.0, 0.0, ()),  # wholly off the road
    ],
)
def test_the_lanes_a_body_occupies_by_hand(y, heading, lanes):
    state = TrafficState(x=[0.0], y=[y], vx=[20.0], heading=[heading])
    assert body_lanes(state, 0) == lanes


def test_the_guarded_lanes_keep_the_lane_a_straddling_ego_leaves():
    # Half-way from lane 0 to lane 1, just past the line: its label is lane 1 already, its
    # target lane 1, its body [1.1, 3.1] still reaches 0.9 m into lane 0.
    state = TrafficState(x=[0.0], y=[2.1], vx=[20.0])
    assert state.lane[0] == 1
    assert guarded_lanes(state, 1) == (0, 1)
    assert guarded_lanes(state, 2) == (0, 1, 2)  # a caller's target is always guarded
    assert guarded_lanes(TrafficState(x=[0.0], y=[4.0], vx=[20.0])) == (1,)


def test_a_wreck_in_the_lane_a_straddling_ego_leaves_still_blocks_it():
    """The squeeze campaigns' failure: the ego swerves from lane 0 toward lane 1 away from a
    wreck in lane 0; its label flips to lane 1 before its body has left lane 0. The wreck
    stays the MPC's front vehicle and the shield's lane-keeping front vehicle. (The wreck,
    at 0.3 rad, spans y in [-1.69, 1.69]: lane 0 alone.)"""
    from marl_ribppo.ego_stack import front_row

    state = TrafficState(
        x=[0.0, 20.0], y=[2.1, 0.0], vx=[19.5, 0.0], heading=[-0.05, 0.3], crashed=[False, True]
    )
    assert state.lane.tolist() == [1, 0]
    front, gap = front_row(state, 1)
    assert front == 1 and gap == pytest.approx(longitudinal_gap(state, 1))
    shield = SafetyShield(ShieldParams(lane_keeping="headway"))
    decision = shield.check(state, Action.IDLE, target_lane=1)
    assert not decision.allowed and decision.action is Action.SLOWER
    assert reference_check(state, Action.IDLE, target_lane=1).allowed is False
    # Once its body has left lane 0 ([2.1, 4.1] at y = 3.1), the wreck no longer counts.
    clear = state.replace(y=np.array([3.1, 0.0]), heading=np.array([0.0, 0.3]))
    assert front_row(clear, 1)[0] == NO_VEHICLE
    assert shield.check(clear, Action.IDLE, target_lane=1).allowed


@settings(max_examples=200, deadline=None)
@given(
    ego_y=st.floats(-1.9, 9.9),
    ego_heading=st.floats(-0.4, 0.4),
    other_y=st.floats(-1.9, 9.9),
    other_heading=st.floats(-math.pi, math.pi),
    target=st.sampled_from([None, 0, 1, 2]),
)
def test_a_body_beside_the_ego_body_is_always_in_a_guarded_lane(
    ego_y, ego_heading, other_y, other_heading, target
):
    """Whatever the labels say: a vehicle ahead whose lateral extent overlaps the ego's (both
    centres on the road) occupies a lane the ego guards, so it is the MPC's front vehicle.
    The overlap is an open interval on the road, so some lane's corridor holds part of it,
    and that corridor then holds part of both bodies."""
    state = TrafficState(
        x=[0.0, 30.0],
        y=[ego_y, other_y],
        vx=[20.0, 10.0],
        heading=[ego_heading, other_heading],
    )
    _, hy = half_extents(state.length, state.width, state.heading)
    overlap = min(ego_y + hy[0], other_y + hy[1]) - max(ego_y - hy[0], other_y - hy[1])
    lanes = guarded_lanes(state, target)
    assert int(state.lane[0]) in lanes and (target is None or target in lanes)
    assert set(body_lanes(state, 0)) <= set(lanes)
    if overlap > 1e-9:
        assert occupants(state, lanes)[1]
        assert front_in_corridors(state, lanes)[0] == 1
