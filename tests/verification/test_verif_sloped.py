"""The sloped near-miss margin of no_collision and not_at_fault, the body geometry behind it
(`body_contact`), and the samplers that read it, on hand-built traces and drawn scenes."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_verif_specs import DT, one_state_trace, straight

from marl_ribppo import TrafficState
from marl_ribppo.config import ConfigError
from marl_ribppo.responsibility import body_contact, clearance, stack_states
from verification.samplers import BayesSampler, Outcome, make_sampler
from verification.specs import ResponsibilityParams, SpecParams, check_spec, robustness
from verification.strategies import traffic_states
from verification.trace import Trace

FLOOR = ResponsibilityParams().floor
CLEARANCE = SpecParams(robustness="clearance")


def follow(make_trace, closing, final_gap=3.0, steps=4, v_front=20.0):
    """The ego closing in on a vehicle ahead in its lane at ``closing`` m/s; the bumper gap
    shrinks to ``final_gap`` at the last state (the smallest clearance of the trace)."""
    centre = final_gap + 5.0 + closing * DT * steps
    x, y, vx = straight(steps, [0.0, centre], [v_front + closing, v_front], [4.0, 4.0])
    return make_trace(x, y, vx)


# --------------------------------------------------------------------------- values


def test_hand_computed_margin_of_a_closing_follower(make_trace):
    # Closing at 2 m/s; bumper gaps 7, 6, 5, 4, 3 m: ttc = gap / 2, weight (ttc / 4)^2.
    # Per state gap^3 / 64: 5.36, 3.375, 1.95, 1.0, 0.421875 -> the last state decides.
    trace = follow(make_trace, closing=2.0)
    result = check_spec(trace, "no_collision")
    assert result.robustness == pytest.approx(3.0 * (1.5 / 4.0) ** 2)  # 0.421875
    assert result.detail["near_miss"] == {
        "step": 4,
        "partner_row": 1,
        "clearance": pytest.approx(3.0),
        "time_to_contact": pytest.approx(1.5),
    }
    assert result.detail["min_clearance"] == pytest.approx(3.0)
    assert robustness(trace, "not_at_fault") == pytest.approx(FLOOR + 0.421875)
    # The old margin: the smallest box clearance.
    assert robustness(trace, "no_collision", CLEARANCE) == pytest.approx(3.0)
    assert robustness(trace, "not_at_fault", CLEARANCE) == pytest.approx(FLOOR + 3.0)


def test_the_horizon_sets_where_the_clearance_counts_in_full(make_trace):
    trace = follow(make_trace, closing=2.0)  # ttc 1.5 s at the closest state
    assert robustness(trace, "no_collision", SpecParams(ttc_horizon=1.5)) == pytest.approx(3.0)
    assert robustness(trace, "no_collision", SpecParams(ttc_horizon=3.0)) == pytest.approx(0.75)


def test_a_vehicle_keeping_its_distance_beside_the_ego_counts_with_its_clearance(make_trace):
    # Level with the ego in the next lane at the same speed: 2 m lateral gap, never closing.
    x, y, vx = straight(4, [0.0, 1.0], [20.0, 20.0], [4.0, 8.0])
    trace = make_trace(x, y, vx)
    assert robustness(trace, "no_collision") == pytest.approx(2.0)
    assert check_spec(trace, "no_collision").detail["near_miss"]["time_to_contact"] is None


def test_passing_in_the_next_lane_has_no_time_to_contact(make_trace):
    # The ego overtakes a slower vehicle in the next lane: fast closing along the road,
    # but the bodies never overlap across it.
    x, y, vx = straight(4, [0.0, 12.0], [30.0, 20.0], [4.0, 8.0])
    contact = body_contact(make_trace(x, y, vx).stacked)
    assert np.all(np.isinf(contact.time_to_contact))
    assert robustness(make_trace(x, y, vx), "no_collision") == pytest.approx(2.0)


def test_leaving_a_lane_sideways_is_not_a_course_to_contact():
    # The ego moves out of the HDV's lane at 1 m/s; it would reach the HDV's rear along the
    # road in 1 s, but by then it is 1 m further over: 1.5 m of lateral overlap left now.
    a = TrafficState(x=[0.0, 10.0], y=[4.0, 4.5], vx=[30.0, 25.0], vy=[-1.0, 0.0])
    contact = body_contact(stack_states([a]))
    assert contact.time_to_contact[0, 0] == pytest.approx(1.0)  # still overlapping then
    b = TrafficState(x=[0.0, 10.0], y=[4.0, 5.8], vx=[30.0, 25.0], vy=[-1.0, 0.0])
    # 0.2 m of lateral overlap: gone after 0.2 s, before the bodies meet along the road
    assert np.isinf(body_contact(stack_states([b])).time_to_contact[0, 0])


def test_a_body_at_an_angle_is_judged_by_its_rectangle_not_its_box():
    # Mid lane change, heading -0.12 rad (turning away from the HDV ahead on its left): the
    # box around the ego's body reaches 1.29 m to the left, but only at its rear corner;
    # where the HDV is (4 m ahead, 2.2 m to the left) the body reaches 0.8 m. The boxes
    # overlap (no contact), the rectangles are 0.4 m apart.
    state = TrafficState(x=[0.0, 4.0], y=[0.0, 2.2], vx=[20.0, 20.0], heading=[-0.12, 0.0])
    st_ = stack_states([state])
    assert clearance(st_)[0, 0] < 0.0
    assert body_contact(st_).clearance[0, 0] > 0.0
    trace = one_state_trace(state)
    assert robustness(trace, "no_collision", CLEARANCE) == pytest.approx(1e-3)  # pinned
    assert robustness(trace, "no_collision") > 0.1


def test_body_clearance_equals_the_box_clearance_along_the_road(make_trace):
    x, y, vx = straight(3, [0.0, 20.0, -15.0], [24.0, 20.0, 26.0], [4.0, 4.0, 8.0])
    st_ = make_trace(x, y, vx, adversaries=(1, 2)).stacked
    np.testing.assert_allclose(body_contact(st_).clearance, clearance(st_), atol=1e-12)


# --------------------------------------------------------------------------- slope


@pytest.mark.parametrize("spec", ["no_collision", "not_at_fault"])
def test_of_two_near_misses_as_close_the_faster_closing_one_scores_lower(make_trace, spec):
    slow, fast = follow(make_trace, closing=2.0), follow(make_trace, closing=6.0)
    # The same smallest clearance (3 m), so the old margin cannot tell them apart ...
    assert robustness(slow, spec, CLEARANCE) == pytest.approx(robustness(fast, spec, CLEARANCE))
    # ... the sloped one can.
    assert robustness(fast, spec) < robustness(slow, spec)


def test_the_margin_falls_continuously_towards_a_collision(make_trace):
    gaps = (4.0, 2.0, 1.0, 0.5, 0.1)
    values = [robustness(follow(make_trace, 4.0, final_gap=g), "no_collision") for g in gaps]
    assert all(a > b for a, b in itertools.pairwise(values))
    assert values[-1] < 1e-2


# --------------------------------------------------------------------------- sign


def crash_at(x, k, rows=(0, 1)):
    crashed = np.zeros(x.shape, bool)
    crashed[k:, list(rows)] = True
    return crashed


@pytest.mark.parametrize("params", [SpecParams(), CLEARANCE], ids=["sloped", "clearance"])
def test_negative_exactly_with_a_collision(make_trace, params):
    # Ego 24 m/s behind an HDV at 12 m/s: contact at step 5, the ego at fault.
    x, y, vx = straight(5, [0.0, 30.0], [24.0, 12.0], [4.0, 4.0])
    assert robustness(make_trace(x, y, vx), "no_collision", params) > 0.0
    assert robustness(make_trace(x, y, vx), "not_at_fault", params) >= FLOOR
    crashed = make_trace(x, y, vx, crashed=crash_at(x, 5))
    assert robustness(crashed, "no_collision", params) == pytest.approx(-(1e-3 + 12.0 * DT))
    assert robustness(crashed, "not_at_fault", params) < 0.0
    # The HDV rear-ending the ego: a collision, not the ego's fault, below the floor.
    x, y, vx = straight(5, [30.0, 0.0], [12.0, 24.0], [4.0, 4.0])
    hit = make_trace(x, y, vx, crashed=crash_at(x, 5))
    assert robustness(hit, "no_collision", params) < 0.0
    assert 0.0 < robustness(hit, "not_at_fault", params) < FLOOR


def moved(state, t):
    """``state`` translated by ``t`` seconds at its velocities (headings kept)."""
    return TrafficState(
        x=state.x + state.vx * t,
        y=state.y + state.vy * t,
        vx=state.vx,
        vy=state.vy,
        heading=state.heading,
        length=state.length,
        width=state.width,
        lane_count=state.lane_count,
        lane_width=state.lane_width,
    )


def with_headings(state, headings):
    h = np.zeros(state.n_vehicles)
    h[: len(headings)] = headings[: state.n_vehicles]
    return TrafficState(
        x=state.x,
        y=state.y,
        vx=state.vx,
        vy=state.vy,
        heading=h,
        lane_count=state.lane_count,
        lane_width=state.lane_width,
    )


def trace_of(states, crash_step=None, partner=1):
    crashed = np.zeros((len(states), states[0].n_vehicles), bool)
    if crash_step is not None:
        crashed[crash_step:, [0, partner]] = True
    states = [
        TrafficState(
            x=s.x,
            y=s.y,
            vx=s.vx,
            vy=s.vy,
            heading=s.heading,
            crashed=crashed[k],
            lane_count=s.lane_count,
            lane_width=s.lane_width,
            time=k * DT,
        )
        for k, s in enumerate(states)
    ]
    steps = len(states) - 1
    return Trace(
        states=tuple(states),
        proposed=(1,) * steps,
        executed=(1,) * steps,
        shield_reason=("ok",) * steps,
        target_lane=(1,) * steps,
        policy_period=DT,
    )


@given(
    traffic_states(),
    st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7),
    st.integers(1, 4),
    st.booleans(),
)
def test_the_sign_says_collision_on_drawn_scenes(state, headings, steps, collide):
    """Whatever the scene (vehicles at angles, overlapping boxes along the way): without a
    collision both specs are positive (not_at_fault at least the floor), with one
    no_collision is negative; the collision branch does not depend on the margin."""
    state = with_headings(state, headings)
    states = [moved(state, k * DT) for k in range(steps + 1)]
    crash = steps if collide and state.n_vehicles > 1 else None
    trace = trace_of(states, crash)
    for params in (SpecParams(), CLEARANCE):
        nc = robustness(trace, "no_collision", params)
        naf = robustness(trace, "not_at_fault", params)
        if crash is None:
            assert nc > 0.0 and naf >= FLOOR
        else:
            assert nc < 0.0 and naf < FLOOR
    if crash is not None:
        assert robustness(trace, "no_collision") == robustness(trace, "no_collision", CLEARANCE)
        assert robustness(trace, "not_at_fault") == robustness(trace, "not_at_fault", CLEARANCE)


@given(traffic_states(), st.lists(st.floats(-0.4, 0.4), min_size=7, max_size=7))
def test_the_time_to_contact_is_when_the_bodies_touch(state, headings):
    """Moved on by its time to contact, a pair's bodies touch (clearance 0); halfway there
    they are still apart; the margin is positive exactly where the bodies are apart and at
    most their clearance."""
    state = with_headings(state, headings)
    contact = body_contact(stack_states([state]))
    for j, (c, t) in enumerate(zip(contact.clearance[0], contact.time_to_contact[0], strict=True)):
        if c > 0.0 and math.isfinite(t):
            later = body_contact(stack_states([moved(state, t)])).clearance[0, j]
            half = body_contact(stack_states([moved(state, 0.5 * t)])).clearance[0, j]
            assert abs(later) < 1e-6 and half > 0.0
        assert (t == 0.0) == (c <= 0.0)
    if state.n_vehicles > 1:
        m = robustness(one_state_trace(state), "no_collision")
        c_min = float(contact.clearance.min())
        assert m <= max(c_min, 1e-3) + 1e-12
        assert (m > 1e-3) <= (c_min > 0.0)


# --------------------------------------------------------------------------- parameters


def test_the_margin_is_a_checked_spec_parameter():
    assert SpecParams().robustness == "sloped"
    assert SpecParams.from_dict({"robustness": "clearance"}).robustness == "clearance"
    with pytest.raises(ConfigError, match=r"spec\.robustness: must be one of 'sloped', "):
        SpecParams(robustness="slopped")
    with pytest.raises(ConfigError, match=r"spec_params\.robustness: must be one of"):
        SpecParams.from_dict({"robustness": "ttc"})
    with pytest.raises(ConfigError, match=r"ttc_horizon: must be in \(0.0, 100.0\]"):
        SpecParams(ttc_horizon=0.0)
    assert SpecParams.from_dict(SpecParams().to_dict()) == SpecParams()


# --------------------------------------------------------------------------- bayes


def ball(family, centre, radius):
    def f(point):
        u = family.to_unit(dict(zip(family.names, point, strict=True)))
        return float(np.linalg.norm(u - np.asarray(centre))) - radius

    return f


def drive(sampler, f, budget, batch=1, stop=True):
    points, first = [], None
    while len(points) < budget:
        proposals = sampler.ask(min(batch, budget - len(points)))
        outcomes = []
        for p in proposals:
            points.append(p.point)
            outcomes.append(Outcome(f(p.point)))
            if outcomes[-1].robustness < 0 and first is None:
                first = len(points)
        if first is not None and stop:
            break
        sampler.tell(proposals, outcomes)
    return points, first


@pytest.fixture(scope="module")
def family():
    from verification.families import get_family

    return get_family("brake_check")


def test_bayes_is_deterministic_in_its_seed_and_replays(family):
    f = ball(family, [0.9, 0.8, 0.3], 0.05)
    a, _ = drive(make_sampler("bayes", family, 14, 7), f, 14, stop=False)
    b, _ = drive(make_sampler("bayes", family, 14, 7), f, 14, batch=3, stop=False)
    c, _ = drive(make_sampler("bayes", family, 14, 8), f, 14, stop=False)
    assert a == b and a != c
    pts = np.asarray(a)
    assert np.all(pts >= family.low) and np.all(pts <= family.high)
    # Resuming: a fresh sampler told the recorded outcomes proposes the same next point.
    fresh = make_sampler("bayes", family, 14, 7)
    for point in a[:10]:
        (p,) = fresh.ask(1)
        assert p.point == point
        fresh.tell([p], [Outcome(f(point))])
    assert fresh.ask(1)[0].point == a[10]


def test_bayes_refuses_a_second_ask_before_the_tell(family):
    sampler = BayesSampler(family, 20, 0)
    proposals = sampler.ask(10)  # the initial design, 5 points
    assert len(proposals) == sampler.params.initial == 5
    sampler.tell(proposals, [Outcome(1.0)] * 5)
    sampler.ask(1)
    with pytest.raises(RuntimeError, match="before tell"):
        sampler.ask(1)


def test_bayes_finds_a_planted_small_failure_region_fast(family):
    """A ball of 0.2% of the box: random needs about 470 evaluations; bayes under 40."""
    f = ball(family, [0.9, 0.8, 0.3], 0.08)
    for seed in range(2):
        _, first = drive(make_sampler("bayes", family, 60, seed), f, 60)
        assert first is not None and first <= 40, (seed, first)
