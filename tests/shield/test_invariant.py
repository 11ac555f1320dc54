"""The safety model (`marl_ribppo.safety`) and the shield's invariant rule: hand values, the
scenes the rule exists for, and the theorem of docs/shield.md as a property."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError
from marl_ribppo.footprint import guarded_lanes, occupants, state_extents
from marl_ribppo.responsibility import ResponsibilityParams
from marl_ribppo.safety import SafetyModel, invariant_guard, rss_safe_distance
from marl_ribppo.scenario import ScenarioError, load_scenario
from marl_ribppo.shield import SafetyShield, ShieldParams, ShieldReason
from marl_ribppo.state import TrafficState
from verification.strategies import traffic_states

M = SafetyModel()
DT = 0.5  # [s] the policy period
D20 = 29.35  # d(20, 20) = 10 + 0.25 + 21^2 / 10 - 20^2 / 16 [m]
INVARIANT = SafetyShield()
HEADWAY = SafetyShield(ShieldParams(lane_keeping="headway"))


def scene(ego_speed, *hdvs, ego_lane=1):
    """The ego at x = 0 centred in ``ego_lane``; HDVs as (x, y, vx[, vy[, crashed]])."""
    rows = [(0.0, 4.0 * ego_lane, ego_speed, 0.0, False)]
    rows += [(*h, *(0.0, False)[len(h) - 3 :]) for h in hdvs]
    x, y, vx, vy, crashed = (list(c) for c in zip(*rows, strict=True))
    return TrafficState(x=x, y=y, vx=vx, vy=vy, crashed=crashed)


# --- the model is the judge's -------------------------------------------------------------


def test_the_model_has_the_judges_numbers():
    rules = ResponsibilityParams()
    model = SafetyModel.from_rules(rules)
    assert model == SafetyModel()
    assert (model.response_time, model.accel_max, model.brake_min, model.brake_max) == (
        rules.response_time,
        rules.accel_max,
        rules.brake_min,
        rules.brake_max,
    )
    for v_rear, v_front in ((20.0, 20.0), (24.0, 0.0), (30.0, 10.0), (5.0, 30.0)):
        assert float(model.safe_gap(v_rear, v_front)) == pytest.approx(
            rules.safe_distance(v_rear, v_front)
        )
    assert float(model.safe_gap(20.0, 20.0)) == pytest.approx(D20)
    # The shield's default rule carries the same model.
    assert ShieldParams().model == model and ShieldParams().lane_keeping == "invariant"


def test_next_margin_by_hand():
    # Both at 20 m/s, 40 m apart, the ego holding its speed: 40 - 29.35.
    assert float(M.next_margin(40.0, 20.0, 20.0, 0.0, DT)) == pytest.approx(40.0 - D20)
    # The ego accelerating at 2 m/s^2: 10.25 m travelled, 21 m/s at the end; the gap
    # 40 + 10 - 10.25 = 39.75 m against d(21, 20) = 10.5 + 0.25 + 22^2/10 - 25 = 34.15 m.
    assert float(M.next_margin(40.0, 20.0, 20.0, 2.0, DT)) == pytest.approx(39.75 - 34.15)
    # At 2 m/s braking at 6 m/s^2 it stops after 1/3 s, 1/3 m on: d(0, 0) = 0.25 + 1/10.
    assert float(M.next_margin(10.0, 2.0, 0.0, -6.0, DT)) == pytest.approx(10.0 - 1.0 / 3.0 - 0.35)


def test_a_standing_ego_with_a_speed_a_hair_below_zero_is_standing():
    # vx of a stopped ego can come out as -1e-12 (its heading's cosine): no division by 0.
    for v in (-1e-12, 0.0):
        assert float(M.next_margin(10.0, v, 0.0, 0.0, DT)) == pytest.approx(10.0 - 0.35)
        assert float(M.next_margin(10.0, v, 0.0, -6.0, DT)) == pytest.approx(10.0 - 0.35)
    assert np.isfinite(M.max_safe_acceleration(10.0, -1e-12, 0.0, DT))


def test_the_largest_safe_acceleration_leaves_exactly_the_tolerance():
    gaps = np.array([45.0, 31.0, 80.0])
    fronts = np.array([24.0, 24.0, 0.0])
    caps = M.max_safe_acceleration(gaps, 24.0, fronts, DT)
    for gap, v_front, cap in zip(gaps, fronts, caps, strict=True):
        assert float(M.next_margin(gap, 24.0, v_front, cap, DT)) == pytest.approx(M.tolerance)
        assert float(M.next_margin(gap, 24.0, v_front, cap + 0.01, DT)) < M.tolerance
    # Nothing saves a wreck 5 m ahead at 24 m/s: no speed at the step's end is safe.
    assert M.max_safe_acceleration(5.0, 24.0, 0.0, DT) == -math.inf


def test_a_fail_safe_that_cannot_reach_brake_min_is_refused():
    with pytest.raises(ConfigError, match="cannot reach the rules' brake_min"):
        SafetyModel(fail_safe_brake=4.0)
    scenario = {"mpc": {"a_min": -4.0}, "shield": {"mode": "replace"}}
    with pytest.raises(ScenarioError, match="more than the ego's controller can brake"):
        load_scenario("normal", **scenario)
    load_scenario("normal", **{**scenario, "shield": {"mode": "off"}})  # no shield, no claim
    # an IDM driver accelerating beyond the shield's HDV bound contradicts (A2)
    base = load_scenario("normal").to_dict()
    base["hdv"][0]["idm"] = {**base["hdv"][0].get("idm", {}), "comfort_acc_max": 4.0}
    with pytest.raises(ScenarioError, match="accelerates up to 4 m/s"):
        load_scenario({**base, "shield": {"mode": "mask"}})


# --- the scenes ---------------------------------------------------------------------------


def test_a_stopped_vehicle_behind_the_leader_counts():
    # Leader 50 m ahead at 24 m/s (gap 45 m, d = 38.75 m); a vehicle standing 80 m ahead
    # (gap 75 m, 12 m less after the step, against the 74.75 m the ego needs to stop).
    state = scene(24.0, (50.0, 4.0, 24.0), (80.0, 4.0, 0.0))
    assert HEADWAY.check(state, Action.FASTER).allowed  # the headway sees the leader only
    decision = INVARIANT.check(state, Action.FASTER)
    assert decision.reason is ShieldReason.LANE_KEEPING_GAP and decision.action is Action.SLOWER
    assert decision.gap_margin == pytest.approx(75.0 - 12.0 - 74.75 - M.tolerance)
    guard = invariant_guard(state, (1,), M, DT)
    assert guard.binding == 2 and guard.cap < 0.0 and not guard.unsafe


def test_a_faster_vehicle_closing_in_the_target_lane_is_refused():
    # The ego at 20 m/s changes left; a car 45 m behind (bumper to bumper) closes at 10 m/s.
    # The judge asks d(30, 20) = 15 + 0.25 + 31^2/10 - 20^2/16 = 86.35 m behind the ego.
    state = scene(20.0, (-50.0, 0.0, 30.0))
    assert HEADWAY.check(state, Action.LANE_LEFT).allowed
    decision = INVARIANT.check(state, Action.LANE_LEFT)
    assert decision.reason is ShieldReason.TARGET_REAR_GAP and decision.action is Action.IDLE
    assert decision.gap_margin <= 45.0 - 86.35
    assert not INVARIANT.mask(state)[Action.LANE_LEFT]


def test_a_wreck_across_two_lanes_blocks_both():
    # A wreck on the line between lanes 0 and 1, 30 m ahead: inside the 54.35 m the ego
    # needs to stop from 20 m/s, whichever of the two lanes the ego drives in.
    for ego_lane in (0, 1):
        state = scene(20.0, (30.0, 2.0, 3.0, 0.0, True), ego_lane=ego_lane)
        guard = invariant_guard(state, guarded_lanes(state), M, DT)
        assert guard.unsafe and guard.binding == 1
        assert not INVARIANT.check(state, Action.IDLE).allowed
    state = scene(20.0, (30.0, 2.0, 3.0, 0.0, True), ego_lane=2)
    assert not invariant_guard(state, guarded_lanes(state), M, DT).unsafe


def test_no_lane_change_towards_an_hdv_moving_in_alongside():
    # An HDV level with the ego in lane 0 moving towards it at 1 m/s: changing into its
    # lane is refused (it is beside the ego in the target lane); keeping the lane is not,
    # since its body is not yet in the ego's lane (the move is the HDV's own doing).
    state = scene(22.0, (1.0, 0.5, 22.0, 1.0))
    assert not INVARIANT.check(state, Action.LANE_LEFT).allowed
    assert INVARIANT.check(state, Action.IDLE).allowed
    assert invariant_guard(state, (1,), M, DT).binding == -1


# --- the theorem as a property ------------------------------------------------------------


def controller_acceleration(guard, wish, unsafe_steps=None):
    """What the ego's controller commands (`HighwayParallelEnv._ego_command`): the MPC's
    wish capped by the guard, the fail-safe when `SafetyModel.needs_fail_safe` says so
    (``unsafe_steps`` counts this step; by default the guard's own verdict)."""
    if unsafe_steps is None:
        unsafe_steps = int(guard.unsafe)
    if M.needs_fail_safe(guard, unsafe_steps, DT):
        return M.fail_safe()
    return min(wish, guard.cap)


def next_margins(state, lanes, accel, speed=None):
    """(row, `next_margin`) one step ahead, the ego applying ``accel`` from ``speed``
    (default its ``vx``), for every vehicle whose body is in ``lanes`` with its centre at or
    ahead of the ego's (a wreck standing, the others holding their speed)."""
    v0 = float(state.vx[0]) if speed is None else float(speed)
    hx, _ = state_extents(state)
    inside = occupants(state, lanes) & (state.x >= state.x[0])
    inside[0] = False
    for j in np.flatnonzero(inside):
        gap = float(state.x[j] - hx[j] - state.x[0] - hx[0])
        v_front = 0.0 if state.crashed[j] else float(state.vx[j])
        yield int(j), float(M.next_margin(gap, v0, v_front, accel, DT))


@settings(max_examples=3000, deadline=None)
@given(
    state=traffic_states(max_hdvs=6),
    action=st.sampled_from(list(Action)),
    wish=st.floats(-6.0, 3.0),
)
def test_an_approved_action_keeps_the_invariant_one_step_ahead(state, action, wish):
    """Safe now (every vehicle ahead in a guarded lane at the judge's RSS distance) and any
    action the shield approves: against every such vehicle holding its speed (the
    counterfactual by which the monitor blames the ego) the RSS margin one step ahead is
    >= 0. A front vehicle that brakes instead (at most brake_max) makes the pair unsafe by
    its own doing, and the ego's answer is the fail-safe brake (the next property)."""
    decision = INVARIANT.check(state, action)
    target = int(state.lane[0])
    if decision.action.is_lane_change:
        target = min(max(target + decision.action.lane_delta, 0), state.lane_count - 1)
    lanes = guarded_lanes(state, target)
    guard = invariant_guard(state, lanes, M, DT)
    if decision.action.is_lane_change and decision.allowed:
        # an approved lane change heads for a lane whose vehicles ahead are safe now
        assert not invariant_guard(state, (target,), M, DT).unsafe
    if guard.binding == -1 or guard.unsafe:
        return
    accel = controller_acceleration(guard, wish)
    assert accel >= M.fail_safe() and guard.fail_safe_margin >= 0.0  # no shield miss
    for j, margin in next_margins(state, lanes, accel):
        assert margin >= 0.0, (j, margin, accel, guard)


@settings(max_examples=1000, deadline=None)
@given(state=traffic_states(max_hdvs=6), wish=st.floats(-6.0, 3.0))
def test_from_an_unsafe_state_the_ego_responds_properly(state, wish):
    """A vehicle ahead inside the judge's distance (an HDV's cut-in or braking, or the
    spawn). Within the response time (one policy step) the controller either brakes by the
    fail-safe or takes an acceleration that leaves every such vehicle, holding its speed,
    at the RSS distance (plus the tolerance) one step ahead; after it, it brakes by the
    fail-safe, at least brake_min, as the rules' proper response asks."""
    lanes = guarded_lanes(state)
    guard = invariant_guard(state, lanes, M, DT)
    if not guard.unsafe:
        return
    assert M.response_steps(DT) == 1
    late = controller_acceleration(guard, wish, unsafe_steps=2)
    assert -late >= M.brake_min
    accel = controller_acceleration(guard, wish, unsafe_steps=1)
    if accel == M.fail_safe():
        return
    assert accel <= guard.cap
    for j, margin in next_margins(state, lanes, accel):
        assert margin >= M.tolerance - 1e-6, (j, margin, accel, guard)


def test_the_guard_reads_the_speed_along_the_heading_as_the_egos_speed():
    # Mid lane change the ego's speed along the road (vx) is below its speed along its
    # heading; as the heading straightens vx grows back to it whatever the acceleration,
    # so the cap must hold for the larger speed.
    state = scene(20.0, (36.0, 4.0, 21.0))  # 31 m ahead in the ego's lane
    along = invariant_guard(state, (1,), M, DT)
    heading = invariant_guard(state, (1,), M, DT, speed=20.8)
    assert heading.cap < along.cap
    gap = heading.gap
    # the cap leaves exactly the tolerance for an ego at 20.8 m/s
    assert float(M.next_margin(gap, 20.8, 21.0, heading.cap, DT)) == pytest.approx(M.tolerance)
    # a speed below vx changes nothing (vx is the ego's longitudinal speed at least)
    assert invariant_guard(state, (1,), M, DT, speed=19.0).cap == along.cap


@settings(max_examples=1000, deadline=None)
@given(
    state=traffic_states(max_hdvs=6),
    excess=st.floats(0.0, 0.16),
    wish=st.floats(-6.0, 3.0),
)
def test_mid_lane_change_the_cap_holds_for_the_speed_along_the_heading(state, excess, wish):
    """Mid lane change the ego's speed along its heading exceeds ``vx`` (by up to 16%, a
    heading of 30 degrees); the heading straightens within a step, so the longitudinal
    speed of the next step may be anything from ``vx`` to it. Safe now at that speed, the
    controller's acceleration keeps every vehicle ahead in the guarded lanes at the RSS
    distance one step ahead from either end of that range."""
    speed = float(state.vx[0]) * (1.0 + excess)
    lanes = guarded_lanes(state)
    guard = invariant_guard(state, lanes, M, DT, speed=speed)
    if guard.binding == -1 or guard.unsafe:
        return
    accel = controller_acceleration(guard, wish)
    for v0 in (float(state.vx[0]), speed):
        for j, margin in next_margins(state, lanes, accel, speed=v0):
            assert margin >= -1e-9, (j, v0, margin, accel, guard)


def test_the_fail_safe_gap_is_the_stopping_distances_difference():
    model = SafetyModel()
    # braking at 6 from 24 m/s takes 48 m; a front vehicle at 16 m/s braking at 8 takes 16 m
    assert float(model.fail_safe_gap(24.0, 16.0)) == pytest.approx(32.0)
    assert float(model.fail_safe_gap(24.0, 0.0)) == pytest.approx(48.0)
    assert float(model.fail_safe_gap(10.0, 30.0)) == 0.0  # the front one outruns the stop
    # it is the RSS distance with no response time and the fail-safe as the rear braking
    assert float(model.fail_safe_gap(24.0, 16.0)) == pytest.approx(
        rss_safe_distance(24.0, 16.0, 0.0, 0.0, 6.0, 8.0)
    )
    assert model.start_is_plausible(32.0, 24.0, 16.0)
    assert not model.start_is_plausible(31.9, 24.0, 16.0)
    np.testing.assert_array_equal(model.start_is_plausible([31.0, 33.0], 24.0, 16.0), [False, True])
