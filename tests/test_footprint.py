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
    corridor_neighbours,
    front_in_corridors,
    half_extents,
    longitudinal_gap,
    occupants,
)
from marl_ribppo.shield import SafetyShield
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
    shield = SafetyShield()
    for action in (Action.IDLE, Action.FASTER):
        decision = shield.check(state, action)
        assert not decision.allowed and decision.action is Action.SLOWER
        assert decision.gap_margin == pytest.approx(gap - (5.0 + 1.0 * 19.0))
        assert reference_check(state, action).allowed is False


def test_the_mpc_front_vehicle_is_the_wreck_too():
    from marl_ribppo.env.parallel import HighwayParallelEnv

    state = TrafficState(x=[0.0, 40.0], y=[4.0, 1.99], vx=[19.0, 0.0], heading=[0.0, math.pi / 2])
    gap, speed = HighwayParallelEnv._ego_front(state, 1)
    assert gap == pytest.approx(36.5) and speed == 0.0


@st.composite
def scenes_with_bodies(draw):
    """Scenes with some vehicles at any heading (wrecks) or mid lane change, apart enough
    along the road that no bodies overlap."""
    n = draw(st.integers(1, 6))
    xs = [0.0] + [draw(st.sampled_from([-1, 1])) * (12.0 + 14.0 * k) for k in range(n)]
    ys = [draw(st.floats(-1.5, 9.5))] + [draw(st.floats(-1.9, 9.9)) for _ in range(n)]
    headings = [0.0] + [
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
