"""The ego's stack on its own (marl_ribppo.ego_stack): no env, no simulator, hand-built
states. The env and the batched vector env call exactly this component."""

import math

import pytest

from marl_ribppo.actions import Action
from marl_ribppo.ego_stack import EgoStack, solve_pending
from marl_ribppo.env.stats import EpisodeStats
from marl_ribppo.hdv import Accelerate
from marl_ribppo.scenario import load_scenario, safety_overrides
from marl_ribppo.state import TrafficState


def stack(shield="mask", front_gap=True):
    s = EgoStack(load_scenario("normal", **safety_overrides(shield, front_gap)))
    s.reset(25.0)
    return s


def ahead(gap, v_front=20.0, v_ego=20.0, crashed=False):
    """The ego in lane 1 at ``v_ego``, one vehicle ``gap`` m (bumper to bumper, 5 m bodies)
    ahead in its lane."""
    return TrafficState(
        x=[0.0, 5.0 + gap], y=[4.0, 4.0], vx=[v_ego, v_front], crashed=[False, crashed]
    )


def test_a_safe_state_leaves_the_mpc_to_plan_under_the_models_cap():
    s, stats = stack(), EpisodeStats()
    # 60 m behind a vehicle at the ego's 20 m/s: the judge's distance is 29.35 m
    assert s.begin(ahead(60.0), Action.FASTER, 1, 20.0, stats) is None
    ego = s.config.ego
    assert s.mpc_request is not None
    assert s.target_speed == min(25.0 + ego.speed_step, ego.max_speed)
    assert s.executed is Action.FASTER and s.shield_reason.value == "ok"
    cap = s.accel_cap
    assert math.isfinite(cap)
    command = s.finish(None, stats)
    assert isinstance(command, Accelerate) and command.acceleration <= cap
    assert s.request is None and stats.emergency_brakes == 0
    with pytest.raises(RuntimeError, match="without a pending MPC request"):
        s.finish(None, stats)


def test_inside_the_distance_it_responds_within_the_response_time_then_brakes():
    s, stats = stack(), EpisodeStats()
    # 25 m behind at equal speeds: 4.35 m inside d(20, 20) = 29.35 m, and a mild braking
    # restores it by the next step, so within the response time the capped plan does
    state = ahead(25.0)
    assert s.begin(state, Action.IDLE, 1, 20.0, stats) is None
    assert -s.safety.fail_safe_brake < s.accel_cap < 0.0 and s.unsafe_steps == 1
    s.finish(None, stats)
    # still inside at the next step: the proper response is owed, the fail-safe brake
    command = s.begin(state, Action.IDLE, 1, 20.0, stats)
    assert command == Accelerate(-s.safety.fail_safe_brake, 1)
    assert stats.emergency_brakes == 1 and stats.shield_misses == 0
    # a gap nothing milder than the fail-safe can restore: the fail-safe at once
    s.reset(25.0)
    command = s.begin(ahead(5.0, v_front=10.0, v_ego=25.0), Action.IDLE, 1, 25.0, stats)
    assert command == Accelerate(-s.safety.fail_safe_brake, 1)


def test_without_the_safety_layers_a_wreck_still_gets_the_emergency_brake():
    s, stats = stack(shield="off"), EpisodeStats()
    wreck = ahead(40.0, v_front=5.0, v_ego=25.0, crashed=True)
    command = s.begin(wreck, Action.IDLE, 1, 25.0, stats)
    assert command == Accelerate(s.config.mpc.a_min, 1) and stats.emergency_brakes == 1
    assert s.shield is None and not s.guards_invariant


def test_the_batch_interface_solves_what_each_stack_left_pending():
    stacks = [stack(), stack(), stack()]
    stats = [EpisodeStats() for _ in stacks]
    stacks[0].begin(ahead(60.0), Action.IDLE, 1, 20.0, stats[0])
    stacks[2].begin(ahead(80.0), Action.FASTER, 1, 20.0, stats[2])
    results = solve_pending(stacks)
    assert results[1] is None and results[0] is not None and results[2] is not None
    alone = stack()
    alone.begin(ahead(80.0), Action.FASTER, 1, 20.0, EpisodeStats())
    expected = alone.finish(None, EpisodeStats())
    assert stacks[2].finish(results[2], stats[2]) == expected  # batched equals one by one
