"""Each HDV policy does what its name says, run through the real environment."""

import numpy as np
import pytest

from marl_ribppo import Action, parallel_env
from marl_ribppo import hdv as policies
from marl_ribppo.config import ConfigError
from marl_ribppo.hdv import (
    Control,
    FollowIDM,
    HDVPolicy,
    Meta,
    Track,
    command_to_entry,
    parse_replay_entry,
    register_policy,
)
from marl_ribppo.hdv import base as hdv_base

IDLE = int(Action.IDLE)


def trace(env, seconds, seed=0):
    """Ego idles; returns the TrafficState after reset and after every policy step."""
    env.reset(seed=seed)
    states = [env.traffic_state()]
    steps = round(seconds * env.config.policy_frequency)
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: IDLE for a in env.agents})
        states.append(env.traffic_state())
    return states


def gap_ahead(state, row):
    """Bumper-to-bumper gap from the ego to vehicle ``row`` (positive: row is ahead)."""
    return state.x[row] - state.x[0] - 0.5 * (state.length[row] + state.length[0])


def cut_in_env(after):
    """The shipped cut_in scenario with the adversary's ``after`` parameter set."""
    import dataclasses

    from marl_ribppo.scenario import load_scenario

    config = load_scenario("cut_in")
    hdvs = list(config.hdv)
    hdvs[0] = dataclasses.replace(hdvs[0], params={**hdvs[0].params, "after": after})
    return parallel_env(dataclasses.replace(config, hdv=tuple(hdvs)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cut_in_ends_in_the_ego_lane_ahead_within_the_stated_time(seed):
    env = cut_in_env("track")
    params = env.config.hdv[0].params
    states = trace(env, params["trigger_time"] + 3.0, seed)
    before = [s for s in states if s.time < params["trigger_time"]]
    assert all(s.lane[1] == 0 for s in before)  # waits in its own lane
    at_trigger = before[-1]
    assert gap_ahead(at_trigger, 1) == pytest.approx(params["gap"], abs=3.0)  # aligned
    end = states[-1]  # trigger + 3 s
    assert end.lane[1] == end.lane[0] == 1
    assert abs(end.y[1] - end.y[0]) < 0.5
    assert 0.0 < gap_ahead(end, 1) < params["gap"] + 3.0
    half_s_in = next(s for s in states if s.time >= params["trigger_time"] + 0.5 - 1e-9)
    assert half_s_in.vx[1] < half_s_in.vx[0]  # slowing to speed_diff = -2 m/s below the ego


def test_after_the_cut_the_shipped_cut_in_drives_on_with_idm():
    """With ``after = "idm"`` (the shipped scenario) the HDV stays in the ego's lane at its
    own IDM speed instead of pinning the ego's speed minus 2 m/s: the ego keeps moving."""
    speeds = {}
    for after in ("track", "idm"):
        env = cut_in_env(after)
        env.reset(seed=0)
        while env.agents:
            env.step({"ego_0": IDLE})
        speeds[after] = env.episode_summary()["mean_speed"]
        assert env.traffic_state().lane[1] == 1  # it cut in and stayed
    assert speeds["track"] < 12.0 < 18.0 < speeds["idm"]
    assert parallel_env("cut_in").config.hdv[0].params["after"] == "idm"


def test_cut_in_commands_by_phase():
    """Before the trigger: align in its own lane; after: ego speed + speed_diff, ego's lane."""
    from marl_ribppo import TrafficState

    policy = policies.make_policy("cut_in", {"gap": 8.0, "speed_diff": -2.0, "trigger_time": 3.0})
    s = TrafficState(x=[0.0, 10.0], y=[4.0, 0.0], vx=[24.0, 24.0], time=1.0)
    # wanted centre offset 8 + 5 = 13 m, actual 10 m: 3 m short, gain 0.5/s -> +1.5 m/s
    assert policy.command(s, 1, None) == Track(25.5, 0)  # type: ignore[arg-type]
    late = s.replace(time=3.0)
    assert policy.command(late, 1, None) == Track(22.0, 1)  # type: ignore[arg-type]


def test_brake_check_decelerates_as_stated_then_recovers():
    env = parallel_env("brake_check")
    p = env.config.hdv[0].params
    states = trace(env, p["trigger_time"] + p["duration"] + 3.0)
    start = next(s for s in states if s.time >= p["trigger_time"] - 1e-9)
    end = next(s for s in states if s.time >= p["trigger_time"] + p["duration"] - 1e-9)
    assert start.vx[1] - end.vx[1] == pytest.approx(p["deceleration"] * p["duration"], abs=1e-6)
    assert end.lane[1] == start.lane[1]
    assert states[-1].vx[1] > end.vx[1]  # IDM again afterwards


def test_brake_check_stops_rather_than_reverses():
    scene = {
        "name": "hard_stop",
        "hdv": [
            {
                "lane": 1,
                "x": 60.0,
                "speed": 5.0,
                "policy": "brake_check",
                "params": {"deceleration": 10.0, "duration": 5.0, "trigger_time": 0.0},
            }
        ],
    }
    states = trace(parallel_env(scene), 3.0)
    assert min(s.vx[1] for s in states) == 0.0


def test_tailgate_settles_at_the_stated_distance():
    scene = {
        "name": "tailgate",
        "duration": 30.0,
        "ego": {"lane": 1, "speed": 24.0, "desired_speed": 24.0},
        "hdv": [
            {
                "lane": 1,
                "x": -30.0,
                "speed": 24.0,
                "policy": "tailgate",
                "params": {"distance": 6.0},
            }
        ],
    }
    states = trace(parallel_env(scene), 20.0)
    final = [s.x[0] - s.x[1] - 5.0 for s in states[-10:]]  # bumper gap, ego ahead
    assert np.all(np.abs(np.array(final) - 6.0) < 1.0)


def test_tailgate_follows_the_ego_into_another_lane():
    scene = {
        "name": "tailgate_lane",
        "ego": {"lane": 1, "speed": 24.0, "desired_speed": 24.0},
        "hdv": [
            {
                "lane": 1,
                "x": -20.0,
                "speed": 24.0,
                "policy": "tailgate",
                "params": {"distance": 8.0},
            }
        ],
    }
    env = parallel_env(scene)
    env.reset(seed=0)
    env.step({"ego_0": int(Action.LANE_RIGHT)})
    for _ in range(10):
        env.step({"ego_0": IDLE})
    state = env.traffic_state()
    assert state.lane[0] == 2 and state.lane[1] == 2


def test_slow_blocker_holds_its_speed_and_lane():
    scene = {
        "name": "blocker",
        "hdv": [
            {
                "lane": 0,
                "x": 30.0,
                "speed": 22.0,
                "policy": "slow_blocker",
                "params": {"speed": 15.0},
            }
        ],
    }
    states = trace(parallel_env(scene), 10.0)
    assert states[-1].vx[1] == pytest.approx(15.0, abs=0.2)
    assert all(s.lane[1] == 0 for s in states)


def test_replay_applies_each_entry_for_one_policy_step():
    commands = [[-3.0, 0.0]] * 4 + ["LANE_RIGHT", "IDLE"]
    scene = {
        "name": "replay",
        "hdv": [
            {
                "lane": 0,
                "x": 30.0,
                "speed": 22.0,
                "policy": "replay",
                "params": {"commands": commands, "then": "hold"},
            }
        ],
    }
    states = trace(parallel_env(scene), 6.0)
    assert states[4].vx[1] == pytest.approx(22.0 - 3.0 * 2.0, abs=1e-9)  # 4 steps of 0.5 s
    assert states[2].ax[1] == -3.0
    assert states[-1].lane[1] == 1


def test_replay_then_idm_and_entry_parsing():
    assert parse_replay_entry(3) == Meta(Action.FASTER)
    assert parse_replay_entry("idle") == Meta(Action.IDLE)
    assert parse_replay_entry([1.5, -0.1]) == Control(1.5, -0.1)
    assert command_to_entry(Control(1.5, -0.1)) == [1.5, -0.1]
    assert command_to_entry(Meta(Action.SLOWER)) == 4
    with pytest.raises(ConfigError, match="steering must be in"):
        parse_replay_entry([0.0, 3.0])
    with pytest.raises(ConfigError, match="expected a meta-action"):
        parse_replay_entry(True)
    policy = policies.make_policy("replay", {"commands": [1]})
    from marl_ribppo import TrafficState

    s = TrafficState(x=[0, 10], y=[4, 4], vx=[20, 20])
    policy.reset(s, 1, None)  # type: ignore[arg-type]
    assert policy.command(s, 1, None) == Meta(Action.IDLE)  # type: ignore[arg-type]
    assert isinstance(policy.command(s, 1, None), FollowIDM)  # type: ignore[arg-type]


def test_idm_parameters_are_per_vehicle():
    scene = {
        "name": "idm_params",
        "hdv": [
            {"lane": 0, "x": 30.0, "speed": 20.0, "idm": {"target_speed": 30.0}},
            {"lane": 2, "x": 30.0, "speed": 20.0, "idm": {"target_speed": 20.0}},
        ],
    }
    states = trace(parallel_env(scene), 8.0)
    assert states[-1].vx[1] > 27.0 and states[-1].vx[2] == pytest.approx(20.0, abs=0.3)


def test_a_new_policy_is_one_class():
    @register_policy
    class Weave(HDVPolicy):
        """Alternate lane 0 and lane 2 every policy step, at 20 m/s."""

        name = "test_weave"

        def command(self, state, row, ctx):
            return Track(20.0, 0 if int(state.time * 2) % 4 < 2 else 2)

    try:
        env = parallel_env({"name": "w", "hdv": [{"lane": 0, "x": 40.0, "policy": "test_weave"}]})
        states = trace(env, 6.0)
        assert {int(s.lane[1]) for s in states} >= {0, 1}
    finally:
        hdv_base._REGISTRY.pop("test_weave")
