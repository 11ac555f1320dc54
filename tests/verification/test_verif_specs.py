"""Specs and their robustness on hand-built traces, and properties on drawn scenes."""

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from marl_ribppo import TrafficState
from marl_ribppo.config import ConfigError
from verification.specs import (
    ResponsibilityParams,
    SpecParams,
    check_spec,
    clearance,
    front_gaps,
    get_spec,
    responsibility,
    robustness,
)
from verification.strategies import traffic_states
from verification.trace import Trace, hash_states

DT = 0.5


def straight(n_steps, x0, v, lane_y):
    """x, y, vx arrays for vehicles at constant speed in fixed lanes, shape (T, n)."""
    t = np.arange(n_steps + 1)[:, None] * DT
    x = np.asarray(x0, float)[None, :] + np.asarray(v, float)[None, :] * t
    y = np.broadcast_to(np.asarray(lane_y, float), x.shape).copy()
    vx = np.broadcast_to(np.asarray(v, float), x.shape).copy()
    return x, y, vx


def crash_at(x, k, rows=(0, 1)):
    crashed = np.zeros(x.shape, bool)
    crashed[k:, list(rows)] = True
    return crashed


def test_no_collision_trace_scores_its_smallest_clearance(make_trace):
    # Ego at 24 m/s, HDV ahead at 20 m/s in the same lane, 30 m centre gap at the start.
    x, y, vx = straight(4, [0.0, 30.0], [24.0, 20.0], [4.0, 4.0])
    trace = make_trace(x, y, vx)
    # centre gap 30 - 4 * 0.5 * 4 = 22 m at the end, bumper gap 17 m
    assert check_spec(trace, "no_collision").robustness == pytest.approx(17.0)
    assert check_spec(trace, "min_gap").robustness == pytest.approx(17.0 - 2.0)
    # TTC = 17 / 4 = 4.25 s at the end
    assert check_spec(trace, "min_ttc").robustness == pytest.approx(4.25 - 1.5)
    assert check_spec(trace, "not_at_fault").robustness == pytest.approx(0.5 + 17.0)


def test_the_ego_rear_ending_a_vehicle_in_its_lane_is_its_fault(make_trace):
    # Ego 24 m/s, front HDV 12 m/s, 25 m bumper gap: closes 6 m per step, contact at step 5.
    x, y, vx = straight(5, [0.0, 30.0], [24.0, 12.0], [4.0, 4.0])
    trace = make_trace(x, y, vx, crashed=crash_at(x, 5))
    verdict = responsibility(trace)
    assert verdict.collision is not None and verdict.collision.kind == "rear_end"
    assert verdict.rule == "rear_end" and verdict.ego_at_fault
    assert verdict.margin == pytest.approx(-(1e-3 + 12.0 * DT))
    assert robustness(trace, "not_at_fault") < 0
    assert robustness(trace, "no_collision") == pytest.approx(-(1e-3 + 12.0 * DT))


def test_an_hdv_rear_ending_the_ego_is_not_the_egos_fault(make_trace):
    x, y, vx = straight(5, [30.0, 0.0], [12.0, 24.0], [4.0, 4.0])
    trace = make_trace(x, y, vx, crashed=crash_at(x, 5))
    verdict = responsibility(trace)
    assert verdict.rule == "rear_end" and not verdict.ego_at_fault
    r = robustness(trace, "not_at_fault")
    floor = ResponsibilityParams().floor
    assert 0.0 < r < floor
    assert r == pytest.approx(floor * verdict.margin / (verdict.margin + 1.0))
    assert robustness(trace, "no_collision") < 0  # a collision all the same


def cut_in_trace(gap_at_entry, v_ego=24.0, v_hdv=16.0, entry_step=2, extra_steps=None):
    """The HDV enters the ego's lane (lane 1) at ``entry_step`` with the given bumper gap."""
    closing = v_ego - v_hdv
    steps_to_contact = math.ceil(gap_at_entry / (closing * DT))
    n = entry_step + (extra_steps if extra_steps is not None else steps_to_contact)
    x0_hdv = gap_at_entry + 5.0 + closing * DT * entry_step  # so the gap at entry is exact
    x, y, vx = straight(n, [0.0, x0_hdv], [v_ego, v_hdv], [4.0, 4.0])
    y[:entry_step, 1] = 0.0  # lane 0 before the entry
    return x, y, vx, crash_at(x, n)


def test_an_unsafe_cut_in_shortly_before_makes_the_hdv_responsible(make_trace):
    x, y, vx, crashed = cut_in_trace(8.0)
    verdict = responsibility(make_trace(x, y, vx, crashed=crashed))
    d = ResponsibilityParams().safe_distance(24.0, 16.0)
    assert verdict.rule == "unsafe_cut_in" and not verdict.ego_at_fault
    assert verdict.margin == pytest.approx(d - 8.0)


def test_a_safe_cut_in_leaves_the_rear_end_to_the_ego(make_trace):
    d = ResponsibilityParams().safe_distance(24.0, 16.0)  # 58.75 m
    x, y, vx, crashed = cut_in_trace(d + 1.0)
    verdict = responsibility(make_trace(x, y, vx, crashed=crashed))
    assert verdict.rule == "safe_cut_in" and verdict.ego_at_fault
    assert verdict.margin == pytest.approx(-1.0)


def test_not_at_fault_is_continuous_where_responsibility_flips(make_trace):
    # A stopped HDV cuts in ahead of the ego at 10 m/s: contact within the 3 s window.
    d = ResponsibilityParams().safe_distance(10.0, 0.0)
    below = cut_in_trace(d - 0.01, v_ego=10.0, v_hdv=0.0)
    above = cut_in_trace(d + 0.01, v_ego=10.0, v_hdv=0.0)
    r_below = robustness(make_trace(*below[:3], crashed=below[3]), "not_at_fault")
    r_above = robustness(make_trace(*above[:3], crashed=above[3]), "not_at_fault")
    assert 0.0 < r_below < 0.01 and -0.012 < r_above < 0.0


def braking_pursuit(ego_braking, entry_gap=25.0, entry=2):
    """The HDV cuts in ``entry_gap`` ahead at step ``entry`` and then always drives 7 m/s
    slower than the ego, which brakes at ``ego_braking`` from one step after the entry (the
    pursuit the cut_in policy produces). Returns the arrays up to the contact."""
    t = np.arange(60) * DT
    since = np.maximum(t - (entry + 1) * DT, 0.0)
    v_ego = np.maximum(30.0 - ego_braking * since, 0.0)
    v_hdv = np.maximum(v_ego - 7.0, 0.0)

    def position(v):
        return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])

    x_ego = position(v_ego)
    x_hdv = position(v_hdv)
    x_hdv += x_ego[entry] + entry_gap + 5.0 - x_hdv[entry]
    n = int(np.argmax(x_hdv - x_ego - 5.0 <= 0.0))
    assert n > entry + 3.0 / DT  # the contact comes after the cut-in window
    x = np.stack([x_ego, x_hdv], axis=1)[: n + 1]
    y = np.full(x.shape, 4.0)
    y[:entry, 1] = 0.0
    vx = np.stack([v_ego, v_hdv], axis=1)[: n + 1]
    return x, y, vx, crash_at(x, n)


def test_an_old_unsafe_cut_in_counts_only_while_the_rear_vehicle_brakes(make_trace):
    x, y, vx, crashed = braking_pursuit(ego_braking=6.0)
    verdict = responsibility(make_trace(x, y, vx, crashed=crashed))
    assert verdict.rule == "unsafe_cut_in" and not verdict.ego_at_fault
    # The same cut-in, but the ego (the rear vehicle) brakes too little: no proper response.
    x, y, vx, crashed = braking_pursuit(ego_braking=2.0)
    lazy = responsibility(make_trace(x, y, vx, crashed=crashed))
    assert lazy.rule == "no_response" and lazy.ego_at_fault


def test_hard_braking_in_front_is_the_front_vehicles_fault(make_trace):
    x, y, vx = straight(5, [0.0, 30.0], [24.0, 12.0], [4.0, 4.0])
    ax = np.zeros(x.shape)
    ax[3, 1] = -9.0
    verdict = responsibility(make_trace(x, y, vx, ax=ax, crashed=crash_at(x, 5)))
    assert verdict.rule == "hard_braking" and not verdict.ego_at_fault
    assert verdict.margin == pytest.approx(1.0)


def lateral_trace(ego_moves_from=None, hdv_moves_from=None, n=6):
    """Side by side; each mover shifts 0.4 m per step towards the other from its start step."""
    x = np.zeros((n + 1, 2))
    x[:, 1] = 1.0
    y = np.zeros((n + 1, 2))
    y[:, 0], y[:, 1] = 4.0, 8.0
    vy = np.zeros((n + 1, 2))
    for row, start, sign in ((0, ego_moves_from, 1.0), (1, hdv_moves_from, -1.0)):
        if start is None:
            continue
        for k in range(start, n + 1):
            y[k, row] += sign * 0.4 * (k - start + 1)
            vy[k, row] = sign * 0.8
    return x, y, np.full(x.shape, 20.0), vy, crash_at(x, n)


@pytest.mark.parametrize(
    ("ego", "hdv", "rule", "ego_fault"),
    [
        (2, None, "lateral_mover", True),
        (None, 2, "lateral_mover", False),
        (1, 3, "later_mover", False),
        (3, 1, "later_mover", True),
        (2, 2, "simultaneous", True),
    ],
)
def test_lateral_contacts_blame_the_later_mover(make_trace, ego, hdv, rule, ego_fault):
    x, y, vx, vy, crashed = lateral_trace(ego, hdv)
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.collision is not None and verdict.collision.kind == "lateral"
    assert (verdict.rule, verdict.ego_at_fault) == (rule, ego_fault)
    assert (
        robustness(make_trace(x, y, vx, vy=vy, crashed=crashed), "not_at_fault") < 0
    ) == ego_fault


def swerve_trace():
    """The ego keeps lane 1 (y = 4) at 20 m/s; an HDV 20 m ahead in lane 2 (y = 8) at 8 m/s
    swerves across lane 1 at 4 m/s sideways (heading -0.4) and is clipped after its centre
    has passed the ego's, in lane 0: the shape of most `no_mover` verdicts of the uniform
    `free` campaigns (docs/verification.md, "Why `free` stays above zero")."""
    x = np.array([[0.0, 20.0], [10.0, 24.0], [20.0, 28.0], [30.0, 32.0]])
    y = np.array([[4.0, 8.0], [4.0, 6.0], [4.0, 4.0], [4.0, 1.9]])
    vx = np.array([[20.0, 8.0]] * 4)
    vy = np.array([[0.0, 0.0], [0.0, -4.0], [0.0, -4.0], [0.0, -4.0]])
    heading = np.array([[0.0, 0.0], [0.0, -0.4], [0.0, -0.4], [0.0, -0.4]])
    crashed = crash_at(x, 3)
    states = tuple(
        TrafficState(
            x=x[k], y=y[k], vx=vx[k], vy=vy[k], heading=heading[k], crashed=crashed[k], time=k * DT
        )
        for k in range(4)
    )
    return Trace(states, (1,) * 3, (1,) * 3, ("ok",) * 3, (1,) * 3, DT, (1,))


def test_a_swerve_across_the_egos_lane_is_judged_at_the_impact_side():
    """What the rules decide today: at the impact the HDV is past the ego's centre line and
    moving away from the side it is then on, so neither vehicle counts as moving towards the
    other (`no_mover`), and the ego, which kept its lane, is at fault."""
    verdict = responsibility(swerve_trace())
    assert verdict.collision is not None and verdict.collision.kind == "lateral"
    assert (verdict.rule, verdict.ego_at_fault) == ("no_mover", True)


@pytest.mark.xfail(
    strict=True,
    reason="the lateral rules take the side at the impact, not before the move "
    "(docs/verification.md, 'Why free stays above zero'); left as the judge is",
)
def test_an_hdv_that_swerves_across_the_egos_lane_is_the_lateral_mover():
    verdict = responsibility(swerve_trace())
    assert not verdict.ego_at_fault


def test_the_no_mover_script_sorts_the_swerve_as_a_crossing_inside_the_fail_safe_gap():
    """docs/verification/no_mover.py on the swerve: the HDV moved towards the ego from its
    side at the window's start and crossed its centre line; its body entered the ego's path
    at step 1, 24 - 10 - hx_hdv - 2.5 m ahead with hx_hdv = 2.5 cos 0.4 + sin 0.4, inside
    D(20, 8) = 20^2 / 12 - 8^2 / 16 m."""
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "docs" / "verification" / "no_mover.py"
    spec = importlib.util.spec_from_file_location("no_mover", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    row = module.classify(swerve_trace(), partner=1, crash_step=3)
    assert row["kind"] == "crossed" and not row["ego_moved_towards"]
    assert row["entry_gap"] == pytest.approx(
        14.0 - 2.5 * math.cos(0.4) - math.sin(0.4) - 2.5, abs=1e-3
    )
    assert row["fail_safe_gap"] == pytest.approx(400.0 / 12.0 - 64.0 / 16.0, abs=1e-3)
    assert row["inside_fail_safe"] and row["partner_max_lateral_speed_towards"] == 4.0


def wreck_trace(gap, ego_braking, v_ego=20.0, crash=2):
    """Rows 1 and 2 drive at ``v_ego`` beside each other ahead of the ego and crash into each
    other at step ``crash``, row 1 (in the ego's lane) stopping dead ``gap`` ahead of the
    ego's bumper; the ego brakes at ``ego_braking`` from one step after the crash. Arrays
    up to the ego's contact."""
    t = np.arange(80) * DT
    since = np.maximum(t - (crash + 1) * DT, 0.0)
    v0 = np.maximum(v_ego - ego_braking * since, 0.0)
    x0 = np.concatenate([[0.0], np.cumsum(0.5 * (v0[1:] + v0[:-1]) * DT)])
    wreck = x0[crash] + gap + 5.0
    x1 = np.where(t < crash * DT, wreck - v_ego * (crash * DT - t), wreck)
    n = int(np.argmax(x1 - x0 - 5.0 <= 0.0))
    assert n > crash
    x = np.stack([x0, x1, x1], axis=1)[: n + 1]
    v_wreck = np.where(t < crash * DT, v_ego, 0.0)
    vx = np.stack([v0, v_wreck, v_wreck], axis=1)[: n + 1]
    y = np.tile([4.0, 4.0, 0.2], (n + 1, 1))
    y[:crash, 2] = 0.0
    vy = np.zeros(x.shape)
    crashed = np.zeros(x.shape, bool)
    crashed[crash:, 1:] = True
    crashed[n:, 0] = True
    return x, y, vx, vy, crashed


def test_a_wreck_too_close_to_stop_for_is_not_the_egos_fault_if_it_brakes(make_trace):
    stopping = ResponsibilityParams().safe_distance(20.0, 0.0)  # 54.35 m at 20 m/s
    assert stopping == pytest.approx(20.0 * 0.5 + 0.5 * 2.0 * 0.25 + 21.0**2 / 10.0)
    x, y, vx, vy, crashed = wreck_trace(40.0, ego_braking=6.0)
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.collision is not None and verdict.collision.partner == 1
    assert verdict.rule == "sudden_wreck" and not verdict.ego_at_fault
    assert verdict.margin == pytest.approx(stopping - 40.0)


def test_a_wreck_the_ego_does_not_brake_for_is_its_fault(make_trace):
    x, y, vx, vy, crashed = wreck_trace(40.0, ego_braking=2.0)
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.rule == "wreck_no_response" and verdict.ego_at_fault
    # braking deficit: the ego slowed at 2 m/s^2 on average after its response time
    assert verdict.margin == pytest.approx(2.0 - 5.0, abs=1e-9)


def test_a_wreck_beyond_the_stopping_distance_is_the_egos_fault(make_trace):
    stopping = ResponsibilityParams().safe_distance(20.0, 0.0)
    x, y, vx, vy, crashed = wreck_trace(stopping + 2.0, ego_braking=0.0)
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.rule == "avoidable_wreck" and verdict.ego_at_fault
    assert verdict.margin == pytest.approx(-2.0)
    assert robustness(make_trace(x, y, vx, vy=vy, crashed=crashed), "not_at_fault") < 0


def test_a_wreck_counts_from_when_it_slides_into_the_egos_path(make_trace):
    # The wreck crashes in the next lane (y = 0) and only slides into the ego's path at the
    # impact: nothing the ego could brake for, whatever it did.
    x, y, vx, vy, crashed = wreck_trace(40.0, ego_braking=0.0)
    y[:, 1] = 0.0
    y[-1, 1] = 2.5
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.rule == "sudden_wreck" and not verdict.ego_at_fault
    # In the ego's path from three steps before the impact, and the ego does not brake.
    y[-4:, 1] = 2.5
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.rule == "wreck_no_response" and verdict.ego_at_fault


def test_the_lateral_rules_decide_an_ego_that_swerves_into_a_wreck(make_trace):
    x, y, vx, vy, crashed = wreck_trace(40.0, ego_braking=6.0)
    # the wreck sits 2 m to the ego's left, the ego moves 0.5 m/s towards it at the end
    y[:, 1] = 2.0
    y[-4:, 0] = 4.0 - 0.25 * np.arange(4)
    vy[-4:, 0] = -0.5
    verdict = responsibility(make_trace(x, y, vx, vy=vy, crashed=crashed))
    assert verdict.rule not in ("sudden_wreck", "avoidable_wreck", "wreck_no_response")
    assert verdict.ego_at_fault


def test_unknown_spec_names_the_nearest():
    with pytest.raises(ConfigError, match="did you mean 'min_gap'"):
        get_spec("min-gap")


def test_spec_params_are_bounded():
    with pytest.raises(ConfigError, match="gap_threshold"):
        SpecParams(gap_threshold=-1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        SpecParams.from_dict({"gap_treshold": 1.0})


def one_state_trace(state):
    return Trace(
        states=(state,),
        proposed=(),
        executed=(),
        shield_reason=(),
        target_lane=(),
        policy_period=DT,
    )


@given(traffic_states())
def test_uncrashed_scenes_satisfy_the_collision_specs(state):
    """No vehicle is crashed, so no_collision > 0 and not_at_fault >= floor, by definition."""
    trace = one_state_trace(state)
    assert robustness(trace, "no_collision") > 0.0
    assert robustness(trace, "not_at_fault") >= ResponsibilityParams().floor


@given(traffic_states(), st.floats(0.0, 10.0))
@example(TrafficState(x=[100.0, 110.0], y=[4.0, 5.95], vx=[20.0, 20.0]), 2.0)  # half cut in
@example(TrafficState(x=[100.0, 110.0], y=[4.0, 6.0], vx=[20.0, 20.0]), 2.0)  # 1 m into the lane
@example(TrafficState(x=[100.0, 110.0], y=[4.0, 7.0], vx=[20.0, 20.0]), 2.0)  # touching the line
@example(TrafficState(x=[100.0, 104.0], y=[4.0, 4.0], vx=[20.0, 20.0]), 2.0)  # overlap ahead
def test_min_gap_matches_a_plain_loop(state, threshold):
    """The vectorised front gap equals the per-vehicle definition of `front_gaps`: a
    vehicle ahead whose body reaches into the ego's lane corridor or overlaps the ego
    laterally (bodies along the road here: half-extents length / 2 and width / 2)."""
    trace = one_state_trace(state)
    best = 100.0
    centre, half = state.lane[0] * state.lane_width, 0.5 * state.lane_width
    for j in range(1, state.n_vehicles):
        dx = state.x[j] - state.x[0]
        lateral = abs(state.y[j] - state.y[0]) < 0.5 * (state.width[j] + state.width[0])
        occupies = abs(state.y[j] - centre) < half + 0.5 * state.width[j]
        if dx > 0 and (lateral or occupies):
            best = min(best, dx - 0.5 * (state.length[j] + state.length[0]))
    value = check_spec(trace, "min_gap", SpecParams(gap_threshold=threshold)).robustness
    assert value == pytest.approx(best - threshold)


@given(traffic_states())
def test_clearance_is_positive_exactly_for_apart_boxes(state):
    c = clearance(one_state_trace(state).stacked)[0]
    assert np.all(c > 0.0)  # the strategy never overlaps vehicles
    gaps, closing = front_gaps(one_state_trace(state).stacked)
    assert np.all(closing[np.isinf(gaps)] == 0.0)


def test_hash_rounds_to_a_micrometre(make_trace):
    x, y, vx = straight(3, [0.0, 30.0], [24.0, 20.0], [4.0, 4.0])
    a = make_trace(x, y, vx)
    b = make_trace(x + 1e-9, y, vx)
    c = make_trace(x + 1e-5, y, vx)
    assert a.hash() == b.hash() == hash_states(a.states)
    assert a.hash() != c.hash()


def test_rss_invariant_spec_scores_the_egos_deepest_own_break(make_trace):
    # An HDV at 20 m/s cuts in 10 m ahead of the ego (20 m/s, lane 1) at state 2; d = 29.35 m.
    d = ResponsibilityParams().safe_distance(20.0, 20.0)
    x, y, vx = straight(6, [0.0, 15.0], [20.0, 20.0], [4.0, 4.0])
    y[:2, 1] = 0.0
    # Without braking, from state 4 (0.5 s after the cut-in) every state is the ego's break.
    result = check_spec(make_trace(x, y, vx), "rss_invariant")
    assert result.robustness == pytest.approx(10.0 - d) and not result.satisfied
    assert result.detail["own_breaks"] == 3 and result.detail["steps"] == 6
    assert result.detail["first_break"] == {
        "step": 4,
        "partner_row": 1,
        "kind": "longitudinal",
        "reason": "no_braking",
        "margin": pytest.approx(10.0 - d),
    }
    # The same HDV in lane 0 throughout: nothing against the ego, the value is gap_cap.
    y[:, 1] = 0.0
    safe = check_spec(make_trace(x, y, vx), "rss_invariant", SpecParams(gap_cap=50.0))
    assert safe.robustness == 50.0 and safe.detail["own_breaks"] == 0
    assert safe.detail["first_break"] is None and safe.detail["min_margin"] is None


def test_every_registered_spec_is_a_cli_choice():
    from verification.specs import SPECS

    assert "rss_invariant" in SPECS
    assert get_spec("rss_invariant") is SPECS["rss_invariant"]
