"""Example-based tests of the safety shield (paper Section VI): hand-built scenes, hand values."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError, from_mapping
from marl_ribppo.risk import RiskParams
from marl_ribppo.selection import SelectionParams
from marl_ribppo.shield import (
    SafetyShield,
    ShieldDecision,
    ShieldParams,
    ShieldReason,
    bench_shield,
    format_shield_table,
    rss_safe_distance,
    smooth_step,
)
from marl_ribppo.shield.benchmark import random_scene
from marl_ribppo.shield.reference import reference_check, reference_lane_change_risk
from marl_ribppo.state import TrafficState

HEADWAY = ShieldParams(lane_keeping="headway")
"""The paper's rules (a fixed headway, the MOBIL-style rear check), whose hand values the
example tests below pin; the default invariant rule has tests of its own
(tests/shield/test_invariant.py)."""
SHIELD = SafetyShield(HEADWAY)
V = 25.0  # [m/s] ego speed of the hand-built scenes


def scene(*hdvs: tuple[float, int, float], ego_lane: int = 1, lane_count: int = 3) -> TrafficState:
    """The ego at x = 0, centred in ``ego_lane`` at V; HDVs as (x [m], lane, speed [m/s])."""
    xs = [0.0] + [h[0] for h in hdvs]
    ys = [4.0 * ego_lane] + [4.0 * h[1] for h in hdvs]
    vs = [V] + [h[2] for h in hdvs]
    return TrafficState(x=xs, y=ys, vx=vs, lane_count=lane_count)


# --- hand-built scenes ---------------------------------------------------------------------


def test_lane_change_into_an_empty_lane_passes() -> None:
    state = scene((60.0, 1, V), (-60.0, 1, V))  # own lane occupied far away, lane 0 empty
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d == ShieldDecision(Action.LANE_LEFT, True, ShieldReason.OK, d.risk, math.inf)
    assert 0.0 <= d.risk < 1e-3  # only the far own-lane vehicles contribute


def test_fast_vehicle_close_behind_in_the_target_lane_is_lane_change_risk() -> None:
    # Calibration point (b): closing at 5 m/s from 10 m behind (centre to centre).
    state = scene((-10.0, 0, V + 5.0))
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.reason is ShieldReason.LANE_CHANGE_RISK
    assert not d.allowed and d.action is Action.IDLE  # nothing ahead: IDLE is safe
    assert d.risk > SHIELD.params.r_safe
    assert d.gap_margin == math.inf  # no front vehicle in the target lane
    # The same vehicle 10 m behind bumper to bumper is still vetoed.
    assert not SHIELD.check(scene((-15.0, 0, V + 5.0)), Action.LANE_LEFT).allowed
    # The other way is free.
    assert SHIELD.check(state, Action.LANE_RIGHT).allowed


def test_slow_vehicle_close_ahead_turns_faster_and_idle_into_slower() -> None:
    state = scene((20.0, 1, V - 5.0))  # 15 m gap, 30 m needed at 25 m/s
    for proposed in (Action.FASTER, Action.IDLE):
        d = SHIELD.check(state, proposed)
        assert d.action is Action.SLOWER and not d.allowed
        assert d.reason is ShieldReason.LANE_KEEPING_GAP
        assert d.gap_margin == pytest.approx(15.0 - (5.0 + 1.0 * V))
        assert math.isnan(d.risk)
    slower = SHIELD.check(state, Action.SLOWER)
    assert slower.allowed and slower.reason is ShieldReason.OK
    assert slower.gap_margin == d.gap_margin


def test_a_rear_vehicle_the_risk_field_lets_through_is_vetoed_by_the_rear_check() -> None:
    """The campaigns' lane change beside a fast car: the ego at 7 m/s pulls out into a lane
    where a car at 23 m/s is alongside, its centre 1.8 m behind. It overtakes within the
    manoeuvre, so the paper's risk sum (2.24) passes it. The rear check: the gap between
    the bodies is 1.8 - 5 = -3.2 m now and 1.8 + (7 - 23) 1.05 - 5 = -20 m at the end, and
    the rear car would need 16^2 / (2 * 4) = 32 m beyond min_gap to brake to the ego's speed."""
    state = TrafficState(x=[0.0, -1.8], y=[4.0, 8.0], vx=[7.0, 23.0])
    paper = SafetyShield(ShieldParams(lane_keeping="headway", rear_check=False))
    assert paper.check(state, Action.LANE_RIGHT).allowed
    d = SHIELD.check(state, Action.LANE_RIGHT)
    assert d.reason is ShieldReason.TARGET_REAR_GAP and d.action is Action.IDLE
    assert d.risk == pytest.approx(2.2419, abs=1e-4) and d.risk <= SHIELD.params.r_safe
    assert d.gap_margin == pytest.approx(-20.0 - 5.0 - 16.0**2 / 8.0)
    slow_way = reference_check(state, Action.LANE_RIGHT, HEADWAY)
    assert (slow_way.reason, slow_way.gap_margin) == (d.reason, d.gap_margin)
    assert not SHIELD.mask(state)[Action.LANE_RIGHT]
    # A rear car no faster than the ego needs only min_gap (5 m) between the bodies.
    for rear_x, allowed in ((-10.1, True), (-9.9, False)):
        slow = TrafficState(x=[0.0, rear_x], y=[4.0, 8.0], vx=[7.0, 7.0])
        assert SHIELD.check(slow, Action.LANE_RIGHT).allowed is allowed
        assert paper.check(slow, Action.LANE_RIGHT).allowed


@pytest.mark.parametrize(
    ("beyond", "margin"),
    [
        ((-2.5, 2, V), 2.5 - 5.0 - 5.0),  # alongside, centre 2.5 m behind: vetoed
        ((16.0, 2, V), 16.0 - 5.0 - 5.0),  # 6 m clear of min_gap ahead: passes
        ((-30.0, 2, V + 10.0), 30.0 - 10.5 - 5.0 - 5.0),  # closest at t = T, still clear
        ((-22.0, 2, V + 10.0), 22.0 - 10.5 - 5.0 - 5.0),  # comes within 1.5 m: vetoed
    ],
)
def test_a_vehicle_alongside_in_the_lane_beyond_vetoes_by_hand(beyond, margin) -> None:
    """The squeeze campaigns' failure: the ego moves from lane 0 into lane 1 while a car in
    lane 2 is alongside and moves into lane 1 too. The lane beyond's nearest vehicles must
    stay min_gap clear of the ego's body along the road, now and over the manoeuvre."""
    state = scene(beyond, ego_lane=0)
    d = SHIELD.check(state, Action.LANE_RIGHT)
    if margin < 0.0:
        assert d.reason is ShieldReason.BEYOND_LANE and d.action is Action.IDLE
        assert d.gap_margin == pytest.approx(margin)
    else:
        assert d.allowed
    slow_way = reference_check(state, Action.LANE_RIGHT)
    assert (slow_way.reason, slow_way.allowed) == (d.reason, d.allowed)
    off = SafetyShield(ShieldParams(beyond_check=False))
    assert off.check(state, Action.LANE_RIGHT).allowed
    # The lane beyond lane 2 is off the road: a lane change into the last lane has none.
    assert SHIELD.check(scene(ego_lane=1), Action.LANE_RIGHT).allowed


@pytest.mark.parametrize(
    ("gap_now", "gap_end", "v_ego", "v_rear", "expected"),
    [
        (30.0, 20.0, 20.0, 30.0, 20.0 - 5.0 - 100.0 / 8.0),  # closing at 10 m/s
        (10.0, 12.0, 22.0, 20.0, 10.0 - 5.0),  # the ego faster: the gap now counts
        (-3.0, 8.0, 30.0, 20.0, -3.0 - 5.0),  # beside it now: vetoed however fast
    ],
)
def test_the_rear_margin_by_hand(gap_now, gap_end, v_ego, v_rear, expected) -> None:
    p = HEADWAY
    assert p.rear_margin(gap_now, gap_end, v_ego, v_rear) == pytest.approx(expected)
    assert ShieldParams(rear_check=False).rear_margin(gap_now, gap_end, v_ego, v_rear) == math.inf


def test_lane_keeping_gap_just_enough_passes() -> None:
    gap = 5.0 + 1.0 * V  # exactly the headway distance: >= passes
    d = SHIELD.check(scene((gap + 5.0, 1, V)), Action.FASTER)
    assert d.allowed and d.gap_margin == 0.0


@pytest.mark.parametrize(("lane", "action"), [(0, Action.LANE_LEFT), (2, Action.LANE_RIGHT)])
def test_leaving_the_road_is_off_road(lane: int, action: Action) -> None:
    d = SHIELD.check(scene(ego_lane=lane), action)
    assert d.reason is ShieldReason.OFF_ROAD and not d.allowed
    assert d.action is Action.IDLE
    assert math.isnan(d.risk)


def test_off_road_with_a_close_front_vehicle_falls_back_to_slower() -> None:
    d = SHIELD.check(scene((12.0, 0, V - 3.0), ego_lane=0), Action.LANE_LEFT)
    assert d.reason is ShieldReason.OFF_ROAD and d.action is Action.SLOWER


def test_short_gap_ahead_in_the_target_lane_is_target_gap() -> None:
    # 10 m gap to an equally fast car ahead in lane 0: the field alone would let it pass.
    state = scene((15.0, 0, V))
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.risk <= SHIELD.params.r_safe
    assert d.reason is ShieldReason.TARGET_GAP and d.action is Action.IDLE
    # At equal speeds the gap after the manoeuvre is the gap now.
    assert d.gap_margin == pytest.approx(10.0 - (5.0 + V))


def test_target_gap_is_reported_before_lane_change_risk() -> None:
    state = scene((8.0, 0, V))  # 3 m gap: both checks fail
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.risk > SHIELD.params.r_safe
    assert d.reason is ShieldReason.TARGET_GAP


def test_target_gap_uses_the_gap_at_the_end_of_the_manoeuvre() -> None:
    # 20 m gap now to a car 10 m/s faster: 20 + 10 T m when the ego arrives.
    T = SHIELD.params.duration
    state = scene((25.0, 0, V + 10.0))
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.gap_margin == pytest.approx(20.0 + 10.0 * T - (5.0 + V))


def test_vetoed_lane_change_with_a_short_own_gap_becomes_slower() -> None:
    state = scene((-10.0, 0, V + 5.0), (15.0, 1, V - 5.0))
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.reason is ShieldReason.LANE_CHANGE_RISK and d.action is Action.SLOWER


def test_lane_change_away_from_a_slower_front_vehicle() -> None:
    # 20 m gap, 30 m needed: lane keeping is broken, but lane 0 is empty.
    state = scene((25.0, 1, V - 5.0))
    assert not SHIELD.check(state, Action.IDLE).allowed
    d = SHIELD.check(state, Action.LANE_LEFT)
    assert d.allowed and d.action is Action.LANE_LEFT
    # 10 m gap: the field of the car being closed on while the ego leaves is too high.
    d = SHIELD.check(scene((15.0, 1, V - 5.0)), Action.LANE_LEFT)
    assert d.reason is ShieldReason.LANE_CHANGE_RISK and d.action is Action.SLOWER


def test_mid_lane_change_uses_the_target_lane() -> None:
    # Half-way from lane 1 to lane 0 (y = 2.5, still nearest lane 1), heading for lane 0.
    state = TrafficState(x=[0.0, 15.0], y=[2.5, 4.0], vx=[V, V - 5.0])
    # Lane keeping looks at lane 1 and lane 0: the slow car in lane 1 counts.
    assert not SHIELD.check(state, Action.IDLE, target_lane=0).allowed
    # LANE_LEFT moves the target from 0 to -1: off the road.
    d = SHIELD.check(state, Action.LANE_LEFT, target_lane=0)
    assert d.reason is ShieldReason.OFF_ROAD
    # LANE_RIGHT turns back to lane 1, behind the slow car: too close.
    d = SHIELD.check(state, Action.LANE_RIGHT, target_lane=0)
    assert d.reason is ShieldReason.TARGET_GAP
    _, _, y = SHIELD.lane_change_trajectory(state, +1, target_lane=0)
    assert y[-1] == pytest.approx(4.0) and y[0] > 2.5


def test_rss_lane_keeping_rule() -> None:
    rss = SafetyShield(ShieldParams(lane_keeping="rss"))
    state = scene((60.0, 1, V))  # 55 m gap: fine for the headway rule, short for RSS
    assert SHIELD.check(state, Action.IDLE).allowed
    d = rss.check(state, Action.IDLE)
    assert d.reason is ShieldReason.LANE_KEEPING_GAP
    assert d.gap_margin == pytest.approx(55.0 - rss_safe_distance(V, V))


def test_closing_lane_keeping_rule() -> None:
    closing = SafetyShield(ShieldParams(lane_keeping="closing"))
    # A leader 12.5 m/s slower, 42 m between the bodies: the headway rule asks for
    # 5 + 1 s x 25 m/s = 30 m; the closing rule adds 12.5^2 / (2 x 2 m/s^2) = 39.0625 m.
    state = scene((47.0, 1, V - 12.5))
    assert SHIELD.check(state, Action.IDLE).allowed
    d = closing.check(state, Action.IDLE)
    assert d.reason is ShieldReason.LANE_KEEPING_GAP and d.action is Action.SLOWER
    assert d.gap_margin == pytest.approx(42.0 - (5.0 + 25.0 + 39.0625))
    assert closing.check(state, Action.SLOWER).allowed
    # As fast a leader, or a faster one: nothing to shed, the two rules agree.
    for v_front in (V, V + 3.0):
        same = scene((47.0, 1, v_front))
        assert closing.check(same, Action.IDLE).gap_margin == pytest.approx(12.0)
        assert SHIELD.check(same, Action.IDLE).gap_margin == pytest.approx(12.0)
    p = ShieldParams(lane_keeping="closing", closing_brake=4.0, time_headway=1.5, min_gap=2.0)
    assert p.safe_distance(30.0, 20.0) == pytest.approx(2.0 + 45.0 + 100.0 / 8.0)
    assert p.safe_distance(20.0, 30.0) == pytest.approx(2.0 + 30.0)


def test_no_hdvs_at_all() -> None:
    state = TrafficState(x=[0.0], y=[4.0], vx=[V])
    assert SHIELD.mask(state).tolist() == [True] * 5
    assert SHIELD.lane_change_risk(state, -1) == 0.0


def test_constant_acceleration_prediction_stops_at_zero_speed() -> None:
    shield = SafetyShield(ShieldParams(prediction="constant_acceleration", duration=2.0))
    state = TrafficState(x=[0.0, 30.0], y=[4.0, 0.0], vx=[V, 2.0], ax=[0.0, -4.0])
    x, _, v = shield.predict(state, np.array([1]))
    assert v.min() == 0.0 and np.all(np.diff(x[:, 0]) >= 0.0)
    assert x[-1, 0] == pytest.approx(30.0 + 2.0**2 / (2 * 4.0))  # stopped after 0.5 m


# --- RSS --------------------------------------------------------------------------------------


def test_rss_two_cars_at_24_mps_need_about_84_m() -> None:
    # Written out with literals: rho 1, a_max 3.5, b_min 4, b_max 8.
    hand = 24 * 1 + 3.5 * 1**2 / 2 + (24 + 1 * 3.5) ** 2 / (2 * 4) - 24**2 / (2 * 8)
    assert rss_safe_distance(24.0, 24.0) == pytest.approx(hand, rel=1e-12)
    assert 84.0 < hand < 84.5
    p = ShieldParams(lane_keeping="rss")
    assert p.safe_distance(24.0, 24.0) == pytest.approx(hand, rel=1e-12)


def test_rss_other_hand_values() -> None:
    # Standing rear car: only the response-time acceleration and the stop after it.
    assert rss_safe_distance(0.0, 0.0) == pytest.approx(3.5 / 2 + 3.5**2 / 8)
    # A front car much faster: the bracket is negative, clipped to 0.
    assert rss_safe_distance(5.0, 40.0) == 0.0
    # Custom parameters: rho 0.5, a_max 2, b_min 5, b_max 10, v_r 20, v_f 10.
    hand = 20 * 0.5 + 2 * 0.5**2 / 2 + (20 + 0.5 * 2) ** 2 / (2 * 5) - 10**2 / (2 * 10)
    assert rss_safe_distance(20.0, 10.0, 0.5, 2.0, 5.0, 10.0) == pytest.approx(hand)
    with pytest.raises(ValueError, match="brake_min"):
        rss_safe_distance(20.0, 10.0, brake_min=0.0)


def test_headway_rule_by_hand() -> None:
    p = ShieldParams(lane_keeping="headway", min_gap=4.0, time_headway=1.5)
    assert p.safe_distance(20.0, 99.0) == 4.0 + 1.5 * 20.0


# --- the lane-change cubic --------------------------------------------------------------------


def test_smooth_step_endpoints_and_slopes() -> None:
    assert smooth_step(0.0) == 0.0 and smooth_step(1.0) == 1.0 and smooth_step(0.5) == 0.5
    h = 1e-6
    for u in (0.0, 1.0):  # central differences of the polynomial (defined beyond [0, 1])
        slope = (float(smooth_step(u + h)) - float(smooth_step(u - h))) / (2 * h)
        assert abs(slope) < 1e-9
    assert (float(smooth_step(0.5 + h)) - float(smooth_step(0.5 - h))) / (2 * h) == pytest.approx(
        1.5
    )


def test_trajectory_is_the_corrected_cubic_of_the_design_notes() -> None:
    """y(x) = -w/2 + (3w/4)(x/x_r)^2 - (w/4)(x/x_r)^3 over 0 <= x <= 2 x_r, shifted."""
    shield = SafetyShield(ShieldParams(n_samples=40))
    state = scene()  # lane 1 at y = 4, change right to lane 2 at y = 8
    t, x, y = shield.lane_change_trajectory(state, +1)
    w, x_r = 4.0, shield.params.x_r(V)
    assert x_r == pytest.approx(V * shield.params.duration / 2)
    cubic = -w / 2 + (3 * w / 4) * (x / x_r) ** 2 - (w / 4) * (x / x_r) ** 3
    np.testing.assert_allclose(y - 4.0, cubic + w / 2, atol=1e-12)
    np.testing.assert_allclose(t, np.arange(1, 41) * shield.params.duration / 40)
    np.testing.assert_allclose(x, V * t)
    assert y[-1] == pytest.approx(8.0, abs=1e-12) and x[-1] == pytest.approx(2 * x_r)


def test_trajectory_starts_where_the_ego_is_mid_lane_change() -> None:
    shield = SafetyShield(ShieldParams(n_samples=1000))
    state = TrafficState(x=[0.0], y=[2.9], vx=[V])  # drifting from lane 1 towards lane 0
    _, _, y = shield.lane_change_trajectory(state, -1)
    assert y[0] == pytest.approx(2.9, abs=1e-5) and y[-1] == pytest.approx(0.0, abs=1e-12)
    # Zero lateral slope at both ends: the first and last steps are second order.
    assert abs(y[1] - y[0]) < 1e-4 and abs(y[-1] - y[-2]) < 1e-4


def test_profile_sums_to_the_lane_change_risk() -> None:
    state = scene((-12.0, 0, V + 4.0), (30.0, 0, V), (35.0, 1, V - 2.0))
    profile = SHIELD.lane_change_profile(state, -1)
    assert profile.cumulative[-1] == pytest.approx(SHIELD.lane_change_risk(state, -1), rel=1e-12)
    np.testing.assert_allclose(profile.total, profile.static + profile.dynamic)
    assert profile.risk_set.tolist() == [1, 2, 3]


# --- the reference loop agrees ---------------------------------------------------------------


@pytest.mark.parametrize("prediction", ["constant_velocity", "constant_acceleration"])
@pytest.mark.parametrize("rule", ["headway", "closing", "rss"])
def test_reference_loop_matches_on_random_scenes(prediction: str, rule: str) -> None:
    params = ShieldParams(prediction=prediction, lane_keeping=rule)
    shield = SafetyShield(params)
    rng = np.random.default_rng(7)
    for _ in range(40):
        state = random_scene(
            rng, n_hdvs=int(rng.integers(0, 9)), lane_count=int(rng.integers(2, 5))
        )
        lanes = [None, *range(state.lane_count)]
        target = lanes[int(rng.integers(len(lanes)))]
        for action in Action:
            fast = shield.check(state, action, target_lane=target)
            slow = reference_check(state, action, params, target)
            _assert_same(fast, slow, params.r_safe)


def test_reference_loop_matches_with_other_field_exponents_and_weights() -> None:
    for risk in (
        RiskParams(rho=2.0, lam=0.5, w_s=0.5, w_d=2.0),
        RiskParams(rho=1.5, lam=1.5),
        RiskParams(w_s=0.0),
        RiskParams(w_d=0.0, k_v=0.0),
    ):
        params = ShieldParams(risk=risk)
        shield = SafetyShield(params)
        rng = np.random.default_rng(11)
        for _ in range(15):
            state = random_scene(rng)
            for direction in (-1, 1):
                target = int(state.lane[0]) + direction
                fast = shield.lane_change_risk(state, direction)
                slow = reference_lane_change_risk(state, params, target)
                assert fast == pytest.approx(slow, rel=1e-9, abs=1e-12)


def _assert_same(fast: ShieldDecision, slow: ShieldDecision, r_safe: float) -> None:
    if not math.isnan(slow.risk) and abs(slow.risk - r_safe) < 1e-9:
        return  # a comparison at the threshold may round either way
    assert (fast.action, fast.allowed, fast.reason) == (slow.action, slow.allowed, slow.reason)
    if math.isnan(slow.risk):
        assert math.isnan(fast.risk)
    else:
        assert fast.risk == pytest.approx(slow.risk, rel=1e-9, abs=1e-9)
    if math.isinf(slow.gap_margin):
        assert fast.gap_margin == slow.gap_margin
    else:
        assert fast.gap_margin == pytest.approx(slow.gap_margin, rel=1e-9, abs=1e-9)


# --- parameters ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"r_safe": -1.0}, "r_safe"),
        ({"duration": 0.0}, "duration"),
        ({"n_samples": 0}, "n_samples"),
        ({"n_samples": 2.5}, "n_samples"),
        ({"prediction": "kalman"}, "prediction"),
        ({"lane_keeping": "fixed"}, "lane_keeping"),
        ({"min_gap": -1.0}, "min_gap"),
        ({"time_headway": "1s"}, "time_headway"),
        ({"rss_brake_min": 0.0}, "rss_brake_min"),
        ({"closing_brake": 0.0}, "closing_brake"),
        ({"rss_brake_max": 3.0}, "rss_brake_max"),
        ({"risk": {"w_s": 1.0}}, "risk"),
        ({"selection": None}, "selection"),
    ],
)
def test_bad_parameters_name_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=f"ShieldParams.{field}"):
        ShieldParams(**changes)  # type: ignore[arg-type]


def test_parameters_load_from_a_mapping() -> None:
    p = from_mapping(
        ShieldParams,
        {"r_safe": 3.0, "risk": {"w_d": 2.0}, "selection": {"gap_threshold": 25.0}},
    )
    assert p.r_safe == 3.0 and p.risk.w_d == 2.0 and p.selection.gap_threshold == 25.0
    with pytest.raises(ConfigError, match="r_saf"):
        from_mapping(ShieldParams, {"r_saf": 3.0})
    assert dataclasses.replace(p, n_samples=20).n_samples == 20
    assert isinstance(p.selection, SelectionParams)


def test_defaults() -> None:
    p = HEADWAY
    assert (p.duration, p.n_samples, p.r_safe, p.min_gap, p.time_headway) == (
        1.05,
        10,
        2.5,
        5.0,
        1.0,
    )
    assert (p.response_time, p.rss_accel_max, p.rss_brake_min, p.rss_brake_max) == (
        1.0,
        3.5,
        4.0,
        8.0,
    )
    assert p.prediction == "constant_velocity" and p.lane_keeping == "headway"
    assert p.rear_check and p.rear_brake == 4.0 and p.beyond_check


def test_bad_direction_and_action() -> None:
    with pytest.raises(ValueError, match="direction"):
        SHIELD.lane_change_risk(scene(), 2)
    with pytest.raises(ValueError, match="meta-action"):
        SHIELD.check(scene(), 7)


# --- benchmark (smoke: no timing is asserted) ------------------------------------------------


def test_bench_shield_reports_every_call() -> None:
    table = bench_shield(repeats=20, seed=1)
    for key in ("check", "mask", "reference"):
        assert set(table[key]) == {"calls", "median_us", "p99_us", "per_second"}
        assert table[key]["median_us"] > 0
    text = format_shield_table(table)
    assert "50 us target" in text and "reference loop" in text


def test_one_state_asked_about_twice_is_scanned_once_and_answered_as_by_a_fresh_shield(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An env asks for the mask of a state and then checks the action taken in it (a
    verifier checks it once more): the second question reuses the first one's pass, and
    every answer is the one a fresh shield gives."""
    shield = SafetyShield()
    scans, keeps = [], []
    compute_scan, compute_keeping = shield._compute_scan, shield._compute_keeping_margin
    monkeypatch.setattr(shield, "_compute_scan", lambda *a: (scans.append(1), compute_scan(*a))[1])
    monkeypatch.setattr(
        shield, "_compute_keeping_margin", lambda *a: (keeps.append(1), compute_keeping(*a))[1]
    )
    rng = np.random.default_rng(7)
    for k in range(40):
        state = random_scene(rng)
        target = int(state.lane[0]) if k % 2 else None
        mask = shield.mask(state, target_lane=target)
        decisions = [shield.check(state, a, target_lane=target) for a in Action]
        decisions += [shield.check(state, a, target_lane=target) for a in Action]
        fresh = [SafetyShield().check(state, a, target_lane=target) for a in Action]
        assert decisions == fresh + fresh
        assert mask.tolist() == [d.allowed for d in fresh]
        assert len(scans) == k + 1 and len(keeps) == k + 1  # one pass of each per state
    shield.check(state.replace(), Action.IDLE, target_lane=target)  # the same numbers, anew
    assert len(keeps) == 41
