"""The RSS invariant monitor on hand-built episodes: hand-computed margins, who made each
pair unsafe, the ego's response, and properties on drawn episodes."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from marl_ribppo import TrafficState
from marl_ribppo.responsibility import ResponsibilityParams, StateHistory
from marl_ribppo.rss_monitor import (
    REASONS,
    pair_margins,
    rss_invariant,
    safe_distances,
)

DT = 0.5
RP = ResponsibilityParams()
D20 = 29.35  # d(20, 20) = 10 + 0.25 + 21^2 / 10 - 20^2 / 16 [m]


def history(x, y, vx, vy=None, ax=None, crashed=None, dt=DT):
    """A StateHistory from per-state arrays of shape (T, n) (row 0 the ego; 5 m x 2 m
    bodies, 4 m lanes, lane i's centre at y = 4 i)."""
    x = np.asarray(x, dtype=float)
    T, n = x.shape

    def full(a, fill):
        return np.full((T, n), fill) if a is None else np.broadcast_to(a, (T, n))

    y, vx, vy, ax = full(y, 0.0), full(vx, 0.0), full(vy, 0.0), full(ax, 0.0)
    crashed = full(crashed, False)
    states = tuple(
        TrafficState(x=x[k], y=y[k], vx=vx[k], vy=vy[k], ax=ax[k], crashed=crashed[k], time=k * dt)
        for k in range(T)
    )
    return StateHistory(states, dt)


def positions(x0, speeds):
    """Positions [m] of one vehicle driving the per-state ``speeds`` from ``x0``, the speed
    changing uniformly within each step (so the distance of a step is its mean speed * DT)."""
    v = np.asarray(speeds, dtype=float)
    steps = 0.5 * DT * (v[1:] + v[:-1])
    return x0 + np.concatenate([[0.0], np.cumsum(steps)])


def test_the_vectorised_safe_distance_is_the_rules_one():
    rear = np.array([0.0, 10.0, 20.0, 24.0, 30.0])
    front = np.array([30.0, 0.0, 20.0, 16.0, 10.0])
    expected = [RP.safe_distance(r, f) for r, f in zip(rear, front, strict=True)]
    np.testing.assert_allclose(safe_distances(rear, front, RP), expected, rtol=0, atol=1e-12)
    assert RP.safe_distance(20.0, 20.0) == pytest.approx(D20)


def test_safe_following_is_no_break_and_scores_its_margin():
    # Both at 20 m/s in lane 1, centres 40 m apart: bumper gap 35 m, d = 29.35 m.
    x = np.column_stack([positions(0.0, [20.0] * 7), positions(40.0, [20.0] * 7)])
    result = rss_invariant(history(x, 4.0, 20.0))
    np.testing.assert_allclose(result.min_margin, 35.0 - D20)
    assert result.own_breaks == 0 and result.steps == 6 and result.first is None
    # the ego follows: its safe margin is the robustness (how close it came)
    assert not result.own_break.any() and result.robustness == pytest.approx(35.0 - D20)
    assert result.own_breaks_per_1000_steps == 0.0


def cut_in(ego_speeds, entry=2, gap=10.0):
    """An HDV at 20 m/s in lane 0 jumps into the ego's lane 1 at state ``entry``, ``gap``
    metres (bumper to bumper) ahead of the ego driving ``ego_speeds``."""
    n = len(ego_speeds)
    x = np.column_stack([positions(0.0, ego_speeds), positions(gap + 5.0, [20.0] * n)])
    y = np.column_stack([np.full(n, 4.0), np.where(np.arange(n) < entry, 0.0, 4.0)])
    vx = np.column_stack([ego_speeds, np.full(n, 20.0)])
    return history(x, y, vx)


def test_an_unsafe_cut_in_the_ego_brakes_for_is_no_break():
    # Entry at state 2 with a 10 m gap; the ego brakes 5 m/s^2 from state 3 (0.5 s later).
    ego = [20.0, 20.0, 20.0, 20.0, 17.5, 15.0, 15.0]
    result = rss_invariant(cut_in(ego))
    # no own break; the robustness is the closest the ego came by itself once safe again
    assert result.own_breaks == 0 and result.robustness == pytest.approx(12.5 - 8.35)
    assert math.isinf(result.min_margin[0]) and math.isinf(result.min_margin[1])  # next lane
    assert result.min_margin[2] == pytest.approx(10.0 - D20)  # -19.35 m
    assert result.min_margin[3] == pytest.approx(10.0 - D20)
    # state 4: gap 10 + 0.5 * (20 - 18.75) = 10.625 m, d(17.5, 20) = 18.225 m
    assert result.min_margin[4] == pytest.approx(10.625 - 18.225)
    # state 5: gap 10.625 + 0.5 * (20 - 16.25) = 12.5 m, d(15, 20) = 8.35 m: safe again
    assert result.min_margin[5] == pytest.approx(12.5 - 8.35)


def test_an_unsafe_cut_in_without_a_response_breaks_after_the_response_time():
    result = rss_invariant(cut_in([20.0] * 7))
    # Not at the entry (the HDV's doing), nor at state 3 (inside the 0.5 s response time):
    # from state 4 on, every state the ego does not brake by 5 m/s^2 counts.
    np.testing.assert_array_equal(result.own_break, [False, False, False, False, True, True, True])
    assert result.own_breaks == 3 and result.steps == 6
    assert result.own_breaks_per_1000_steps == pytest.approx(500.0)
    assert result.first is not None
    assert (result.first.step, result.first.partner, result.first.kind) == (4, 1, "longitudinal")
    assert result.first.reason == "no_braking" and result.first.reason in REASONS
    assert result.first.margin == pytest.approx(10.0 - D20)
    assert result.robustness == pytest.approx(10.0 - D20)


@pytest.mark.parametrize(("braking", "breaks"), [(5.0, False), (4.9, True)])
def test_the_response_is_braking_by_brake_min(braking, breaks):
    ego = [20.0, 20.0, 20.0, 20.0, 20.0 - braking * DT, 20.0 - 2 * braking * DT]
    result = rss_invariant(cut_in(ego))
    assert bool(result.own_break[4]) is breaks
    assert not result.own_break[:4].any()


def test_the_ego_moving_laterally_into_a_vehicle_alongside_breaks():
    # Level at 20 m/s; the HDV in lane 2 (y = 8), the ego leaves lane 1 (y = 4) towards it
    # at 1 m/s from state 1. Lateral gap 8 - y_ego - 2, margin gap - 0.5 s * 1 m/s.
    y_ego = [4.0, 4.5, 5.0, 5.5, 6.0, 6.5]
    x = np.column_stack([positions(0.0, [20.0] * 6), positions(0.0, [20.0] * 6)])
    y = np.column_stack([y_ego, np.full(6, 8.0)])
    vy = np.column_stack([[0.0, 1.0, 1.0, 1.0, 1.0, 1.0], np.zeros(6)])
    result = rss_invariant(history(x, y, 20.0, vy=vy))
    np.testing.assert_allclose(result.min_margin, [2.0, 1.0, 0.5, 0.0, -0.5, -1.0])
    assert result.first is not None
    assert (result.first.step, result.first.kind, result.first.reason) == (
        4,
        "lateral",
        "lateral_move",
    )
    assert result.first.margin == pytest.approx(-0.5)
    # state 5 is still inside the response time of the danger the ego began at state 4
    np.testing.assert_array_equal(result.own_break, [False] * 4 + [True, False])
    assert result.robustness == pytest.approx(-0.5)


def test_an_hdv_moving_into_the_ego_alongside_is_not_its_break():
    # The mirror image: the HDV moves from lane 2 towards the ego, which keeps its lane.
    y_hdv = [8.0, 7.5, 7.0, 6.5, 6.0, 5.5, 5.5]
    x = np.column_stack([positions(0.0, [20.0] * 7), positions(0.0, [20.0] * 7)])
    y = np.column_stack([np.full(7, 4.0), y_hdv])
    vy = np.column_stack([np.zeros(7), [0.0, -1.0, -1.0, -1.0, -1.0, -1.0, 0.0]])
    result = rss_invariant(history(x, y, 20.0, vy=vy))
    np.testing.assert_allclose(result.min_margin, [2.0, 1.0, 0.5, 0.0, -0.5, -1.0, -0.5])
    assert result.own_breaks == 0  # the ego never moves towards it


def test_spawning_inside_the_safe_distance_with_a_proper_response_is_no_break():
    # A 10 m gap from the start; the ego brakes 5 m/s^2 from state 1 (0.5 s after spawn).
    ego = [20.0, 20.0, 17.5, 15.0, 15.0]
    x = np.column_stack([positions(0.0, ego), positions(15.0, [20.0] * 5)])
    vx = np.column_stack([ego, np.full(5, 20.0)])
    result = rss_invariant(history(x, 4.0, vx))
    assert result.own_breaks == 0
    assert result.min_margin[0] == pytest.approx(10.0 - D20)
    assert result.min_margin[3] > 0.0
    # The same spawn without the response breaks at state 2, the first step checked.
    x = np.column_stack([positions(0.0, [20.0] * 5), positions(15.0, [20.0] * 5)])
    late = rss_invariant(history(x, 4.0, 20.0))
    np.testing.assert_array_equal(late.own_break, [False, False, True, True, True])
    assert late.first is not None and late.first.reason == "no_braking"


def test_closing_in_below_the_safe_distance_is_the_egos_break_at_once():
    # Ego 25 m/s behind an HDV at 20 m/s, bumper gap 58 m; d(25, 20) = 55.35 m.
    x = np.column_stack([positions(0.0, [25.0] * 5), positions(63.0, [20.0] * 5)])
    vx = np.column_stack([np.full(5, 25.0), np.full(5, 20.0)])
    result = rss_invariant(history(x, 4.0, vx))
    # gap 58, 55.5, 53, 50.5, 48: margin 2.65, 0.15, -2.35 (unsafe by the ego's doing), ...
    np.testing.assert_allclose(result.min_margin, [2.65, 0.15, -2.35, -4.85, -7.35])
    np.testing.assert_array_equal(result.own_break, [False, False, True, False, True])
    assert result.first is not None
    assert (result.first.step, result.first.reason) == (2, "following")
    assert result.robustness == pytest.approx(-7.35)


def test_an_ego_cutting_in_ahead_of_an_hdv_breaks():
    # The ego jumps from lane 1 into lane 0 at state 2, 10 m ahead of an HDV at 20 m/s.
    x = np.column_stack([positions(15.0, [20.0] * 4), positions(0.0, [20.0] * 4)])
    y = np.column_stack([[4.0, 4.0, 0.0, 0.0], np.zeros(4)])
    result = rss_invariant(history(x, y, 20.0))
    np.testing.assert_array_equal(result.own_break, [False, False, True, False])
    assert result.first is not None and result.first.reason == "cut_in"
    assert result.first.margin == pytest.approx(10.0 - D20)


def test_a_tailgater_and_a_hard_braking_leader_are_not_the_egos_break():
    # An HDV 10 m behind the ego, both at 20 m/s: the rear one is responsible.
    x = np.column_stack([positions(15.0, [20.0] * 4), positions(0.0, [20.0] * 4)])
    behind = rss_invariant(history(x, 4.0, 20.0))
    assert behind.own_breaks == 0 and behind.min_margin[-1] == pytest.approx(10.0 - D20)
    # The leader brakes at 9 m/s^2 (beyond brake_max) from 30 m ahead; the ego brakes by
    # 5 m/s^2 from 0.5 s after the gap turned unsafe (state 1).
    lead = [20.0, 15.5, 11.0, 6.5, 2.0]
    ego = [20.0, 20.0, 17.5, 15.0, 12.5]
    x = np.column_stack([positions(0.0, ego), positions(35.0, lead)])
    vx = np.column_stack([ego, lead])
    ax = np.column_stack([np.zeros(5), [0.0, -9.0, -9.0, -9.0, -9.0]])
    braking = rss_invariant(history(x, 4.0, vx, ax=ax))
    assert braking.min_margin[0] == pytest.approx(30.0 - D20)
    assert braking.min_margin[1] < 0.0
    assert braking.own_breaks == 0


def test_the_margins_read_the_bodies_and_the_lanes():
    # Ego in lane 1; HDVs: 20 m ahead in lane 1, 20 m ahead in lane 2 (not in the corridor),
    # alongside in lane 0 (lateral gap 2 m), 20 m ahead straddling the lane line (y = 6.5:
    # its body reaches to 5.5 < 6 into the ego's lane).
    state_x = [0.0, 25.0, 25.0, 1.0, 25.0]
    state_y = [4.0, 4.0, 8.0, 0.0, 6.5]
    h = history([state_x], [state_y], 20.0)
    pm = pair_margins(h.stacked, RP)
    np.testing.assert_allclose(pm.margin[0], [20.0 - D20, math.inf, 2.0, 20.0 - D20])
    np.testing.assert_array_equal(pm.kind[0], [1, 0, 2, 1])


@st.composite
def episodes(draw):
    T = draw(st.integers(1, 7))
    n = draw(st.integers(1, 4))
    shape = (T, n)
    x = draw(arrays(float, shape, elements=st.floats(-60.0, 60.0)))
    y = draw(arrays(float, shape, elements=st.floats(-1.0, 9.0)))
    vx = draw(arrays(float, shape, elements=st.floats(0.0, 30.0)))
    vy = draw(arrays(float, shape, elements=st.floats(-2.0, 2.0)))
    ax = draw(arrays(float, shape, elements=st.floats(-10.0, 3.0)))
    return history(x, y, vx, vy=vy, ax=ax)


@settings(max_examples=80, deadline=None)
@given(episodes())
def test_own_breaks_are_unsafe_entries_and_the_monitor_runs_online(h):
    result = rss_invariant(h)
    # A break is an unsafe entry: robustness < 0 exactly when there is one, and a trace
    # whose every margin is >= 0 has none.
    assert (result.robustness < 0.0) == (result.own_breaks > 0)
    assert np.all(result.min_margin[result.own_break] < 0.0)
    if np.all(result.min_margin >= 0.0):
        assert result.own_breaks == 0 and result.robustness >= 0.0
    if result.first is not None:
        assert result.robustness <= result.first.margin < 0.0
        assert (
            result.own_break[result.first.step] and not result.own_break[: result.first.step].any()
        )
    # Online: the verdicts on the episode so far are those of the whole episode cut there.
    for k in range(1, len(h.states)):
        prefix = rss_invariant(StateHistory(h.states[:k], h.policy_period))
        np.testing.assert_array_equal(prefix.own_break, result.own_break[:k])
        np.testing.assert_array_equal(prefix.min_margin, result.min_margin[:k])


def episode_metrics(collision=0.0):
    return {
        "return_raw": 1.0,
        "return_train": 1.0,
        "length": 6,
        "collision": collision,
        "mean_speed": 20.0,
        "speed_std": 0.0,
        "distance_m": 120.0,
        "lane_changes": 0.0,
        "risky_time_s": 0.0,
        "risky_time_fraction": 0.0,
        "shield_interventions": 0.0,
    }


def test_evaluate_reports_own_breaks_per_1000_steps_beside_collisions():
    from marl_ribppo.ppo.evaluate import METRICS, format_report, monitored, summarise

    breaking = cut_in([20.0] * 7)  # 3 own breaks in 6 steps
    braking = cut_in([20.0, 20.0, 20.0, 20.0, 17.5, 15.0, 15.0])  # none
    records = [
        monitored(episode_metrics(), list(h.states), h.policy_period) for h in (breaking, braking)
    ]
    assert (records[0]["own_breaks"], records[0]["monitored_steps"]) == (3.0, 6.0)
    assert records[1]["own_breaks"] == 0.0
    report = summarise(records, seed=0)
    assert report["own_breaks"] == 3 and report["monitored_steps"] == 12
    rate = report["own_breaks_per_1000_steps"]
    assert rate["mean"] == pytest.approx(250.0)
    assert rate["ci_low"] <= 250.0 <= rate["ci_high"]
    report |= {"algo": "ppo", "scenario": "normal", "episodes": 2, "seed": 0}
    names = [row.split()[0] for row in format_report(report).splitlines()[2:]]
    at = names.index("collisions_per_100")
    assert names[at + 1] == "own_breaks_per_1000_steps" and len(names) == len(METRICS) + 1
    # Records without the monitor (a caller stepping its own env) summarise as before.
    plain = summarise([episode_metrics(), episode_metrics(1.0)], seed=0)
    assert set(plain) == set(METRICS)


def test_a_matrix_saved_before_the_monitor_prints_the_tables_it_holds():
    from verification.matrix import METRICS, format_matrix

    interval = {"mean": 0.0, "ci_low": 0.0, "ci_high": 0.0}
    old = {m: interval for m in METRICS if m != "own_breaks_per_1000_steps"} | {"episodes": 1}
    matrix = {"cells": {"greedy": {"idm": old}}, "opponents": ["idm"], "episodes": 1, "seed": 0}
    text = format_matrix(matrix)
    assert text.count("episodes per cell") == len(METRICS) - 1
    assert "own_breaks_per_1000_steps" not in text
    new = old | {"own_breaks_per_1000_steps": interval, "own_breaks": 0, "monitored_steps": 20}
    matrix["cells"]["greedy"]["idm"] = new
    assert "own_breaks_per_1000_steps (1 episodes per cell" in format_matrix(matrix)


def lawful_brake(ego_speeds):
    """Both at 20 m/s, the gap exactly the safe distance; the leader brakes at 8 m/s^2
    (brake_max, lawful) from state 1 while the ego drives ``ego_speeds``."""
    n = len(ego_speeds)
    leader = [20.0] + [max(20.0 - 4.0 * k, 0.0) for k in range(1, n)]
    x = np.column_stack([positions(0.0, ego_speeds), positions(D20 + 5.0, leader)])
    ax = np.column_stack([np.zeros(n), [0.0] + [-8.0] * (n - 1)])
    return history(x, 4.0, np.column_stack([ego_speeds, leader]), ax=ax)


def test_a_leaders_lawful_braking_is_not_the_egos_break_if_it_responds():
    # State 1: the leader at 16 m/s shrank the gap by 1 m and the safe distance grew by
    # (20^2 - 16^2) / 16 = 9 m: unsafe, but had it held 20 m/s the ego (still at 20) would
    # be exactly at the safe distance, so its braking made it so. The ego brakes at 5 m/s^2
    # from state 2 on (the step after the 0.5 s response time): no own break.
    respond = rss_invariant(lawful_brake([20.0, 20.0, 20.0, 17.5, 15.0, 12.5, 10.0]))
    assert respond.min_margin[1] == pytest.approx(D20 - 1.0 - RP.safe_distance(20.0, 16.0))
    assert respond.own_breaks == 0
    # Without a response, the states after the response time count (no_braking), not the
    # leader's onset at state 1.
    ignore = rss_invariant(lawful_brake([20.0] * 5))
    np.testing.assert_array_equal(ignore.own_break, [False, False, False, True, True])
    assert ignore.first is not None and ignore.first.reason == "no_braking"


def test_closing_in_on_a_steady_leader_is_the_egos_break():
    # Leader steady at 20 m/s, 1 m beyond the safe distance; the ego speeds up to 22 m/s:
    # the gap shrinks by 0.5 m and d(22, 20) > d(20, 20) + 0.5 m, so state 1 is unsafe with
    # the leader holding its speed: the ego did it ("following").
    x = np.column_stack([positions(0.0, [20.0, 22.0, 22.0]), positions(D20 + 6.0, [20.0] * 3)])
    result = rss_invariant(history(x, 4.0, np.column_stack([[20.0, 22.0, 22.0], [20.0] * 3])))
    assert result.own_break[1] and result.first is not None
    assert result.first.reason == "following" and result.first.step == 1


def test_a_collisions_deceleration_is_not_the_ego_braking_hard():
    # The ego 40 m ahead of a car (gap 35 m > 29.35 m) at 20 m/s; at state 2 its speed is
    # 15 m/s and its recorded ax -10 m/s^2: the gap is 33.75 m, d(20, 15) = 40.29 m.
    x = np.column_stack([positions(40.0, [20.0, 20.0, 15.0]), positions(0.0, [20.0] * 3)])
    vx = np.column_stack([[20.0, 20.0, 15.0], [20.0] * 3])
    ax = np.column_stack([[0.0, 0.0, -10.0], [0.0, 0.0, 0.0]])
    braked = rss_invariant(history(x, 4.0, vx, ax=ax))
    assert braked.own_break.tolist() == [False, False, True]
    assert braked.first is not None and braked.first.reason == "hard_braking"
    # The same numbers when the ego was hit at state 2 (a crash's deceleration): not braking.
    crashed = np.column_stack([[False, False, True], [False, False, False]])
    hit = rss_invariant(history(x, 4.0, vx, ax=ax, crashed=crashed))
    assert hit.own_breaks == 0


def drift(drifter_y, ego_front, gap=10.0, ego_speeds=None):
    """Two vehicles at 20 m/s, ``gap`` metres apart bumper to bumper (the ego ahead when
    ``ego_front``), the ego's centre at y = 4 (lane 1) unless it is the drifter; the other in
    lane 0. ``drifter_y``: the drifting vehicle's lateral positions, slower than
    lateral_speed (0.3 m/s), never changing its lane index."""
    n = len(drifter_y)
    ego_speeds = ego_speeds or [20.0] * n
    x_ego = positions(gap + 5.0 if ego_front else 0.0, ego_speeds)
    x_hdv = positions(0.0 if ego_front else gap + 5.0, [20.0] * n)
    drifting = np.asarray(drifter_y, dtype=float)
    vy = np.concatenate([[0.0], np.diff(drifting) / DT])
    assert np.all(np.abs(vy) < RP.lateral_speed)
    if ego_front:
        y = np.column_stack([drifting, np.zeros(n)])
        vys = np.column_stack([vy, np.zeros(n)])
    else:
        y = np.column_stack([np.full(n, 4.0), drifting])
        vys = np.column_stack([np.zeros(n), vy])
    vx = np.column_stack([ego_speeds, np.full(n, 20.0)])
    return history(np.column_stack([x_ego, x_hdv]), y, vx, vy=vys)


def test_a_leader_drifting_slowly_into_the_egos_corridor_is_its_entry():
    # The HDV ahead in lane 0 drifts at 0.2 m/s: its body (1 m half-width) reaches into the
    # corridor of the ego's lane 1 (|y - 4| < 3) at state 2, 10 m ahead, with no lane index
    # change and slower than lateral_speed. The pair was unrelated at state 1, and the ego did
    # not move: the HDV entered, and the ego, braking by 5 m/s^2 after its response time,
    # did nothing wrong.
    ys = [0.85, 0.95, 1.05, 1.15, 1.25, 1.35]
    ego = [20.0, 20.0, 20.0, 20.0, 17.5, 15.0]
    result = rss_invariant(drift(ys, ego_front=False, ego_speeds=ego))
    assert math.isinf(result.min_margin[1]) and result.min_margin[2] == pytest.approx(10 - D20)
    assert result.own_breaks == 0, result.first
    # without the response it breaks after the response time, not at the entry
    late = rss_invariant(drift(ys, ego_front=False))
    np.testing.assert_array_equal(late.own_break, [False, False, False, False, True, True])
    assert late.first is not None and late.first.reason == "no_braking"


def test_an_ego_drifting_slowly_into_the_lane_ahead_of_an_hdv_cuts_in():
    # Mirror: the ego, 10 m ahead of an HDV in lane 0, drifts from y = 3.15 at 0.2 m/s; its
    # body reaches into lane 0's corridor (|y| < 3) at state 2 with its lane index still 1.
    result = rss_invariant(drift([3.15, 3.05, 2.95, 2.85], ego_front=True))
    np.testing.assert_array_equal(result.own_break, [False, False, True, False])
    assert result.first is not None and result.first.reason == "cut_in"
    assert result.first.margin == pytest.approx(10.0 - D20)


def test_a_collisions_push_into_the_next_lane_is_not_the_ego_cutting_in():
    # The ego drifting ahead of the HDV as above, but the step that takes its body into
    # lane 0's corridor is the one it crashes in (a collision elsewhere pushed it): no entry.
    h = drift([3.15, 3.05, 2.95, 2.85], ego_front=True)
    states = list(h.states)
    for k in (2, 3):
        crashed = states[k].crashed.copy()
        crashed[0] = True
        states[k] = states[k].replace(crashed=crashed)
    result = rss_invariant(StateHistory(tuple(states), DT))
    assert not result.own_break[2]


def lane_change_ahead(gap_at_entry):
    """The ego at 20 m/s leaves lane 1 for lane 0 at 1 m/s laterally (its body reaches lane
    0's corridor at state 2, its lane index turns 0 at state 4) ahead of an HDV at 25 m/s in
    lane 0, ``gap_at_entry`` metres behind it at state 2 (closing 2.5 m per step)."""
    n = 6
    ego_x = positions(100.0, [20.0] * n)
    gaps = gap_at_entry + 2.5 * (2 - np.arange(n))
    x = np.column_stack([ego_x, ego_x - 5.0 - gaps])
    y = np.column_stack([[4.0, 3.5, 2.9, 2.4, 1.9, 1.4], np.zeros(n)])
    vy = np.column_stack([[0.0, -1.0, -1.2, -1.0, -1.0, -1.0], np.zeros(n)])
    vx = np.column_stack([np.full(n, 20.0), np.full(n, 25.0)])
    return history(x, y, vx, vy=vy)


def test_a_lane_change_begun_at_a_safe_distance_is_not_a_cut_in_when_the_rear_closes():
    d = RP.safe_distance(25.0, 20.0)  # 55.35 m
    # related at state 2 with 0.65 m to spare; the faster HDV closes in to 1.85 m inside the
    # distance at state 3 while the ego is still moving over: the HDV, now behind a vehicle
    # in its lane, owes the response; the ego broke nothing
    safe = rss_invariant(lane_change_ahead(d + 0.65))
    assert safe.min_margin[2] == pytest.approx(0.65) and safe.min_margin[3] < 0.0
    assert safe.own_breaks == 0, safe.first
    # entering inside the distance is a cut-in at the entry
    unsafe = rss_invariant(lane_change_ahead(d - 5.0))
    assert unsafe.first is not None and unsafe.first.reason == "cut_in"
    assert unsafe.first.step == 2 and unsafe.first.margin == pytest.approx(-5.0)


def test_a_vehicle_pushed_into_the_egos_corridor_by_a_collision_is_nobodys_entry():
    # The HDV ahead in lane 0 crashes at state 2 and is thrown into the ego's corridor, 10 m
    # ahead; the ego has not moved across the road: not its entry, and braking by 5 m/s^2
    # after its response time it breaks nothing.
    h = drift(
        [0.85, 0.95, 1.05, 1.15, 1.25, 1.35],
        ego_front=False,
        ego_speeds=[20.0, 20.0, 20.0, 20.0, 17.5, 15.0],
    )
    states = list(h.states)
    for k in range(2, len(states)):
        crashed = states[k].crashed.copy()
        crashed[1] = True
        states[k] = states[k].replace(crashed=crashed)
    result = rss_invariant(StateHistory(tuple(states), DT))
    assert result.own_breaks == 0, result.first
