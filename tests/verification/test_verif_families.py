"""Manoeuvre families build valid scenarios; the squeeze and target_lane_cut policies do
what their names say, run through the real environment."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo import Action, parallel_env
from marl_ribppo import hdv as policies
from marl_ribppo.config import ConfigError
from marl_ribppo.scenario import load_scenario
from verification.evaluate import build_scenario
from verification.families import FAMILIES, get_family, longitudinal_families
from verification.strategies import family_points

IDLE = int(Action.IDLE)


def test_every_family_has_a_benign_point_inside_its_box():
    for family in FAMILIES.values():
        for dim, value in zip(family.dimensions, family.benign, strict=True):
            assert dim.low <= value <= dim.high, (family.id, dim.name)
            assert dim.unit, (family.id, dim.name)
        assert family.point(family.benign_point()) == family.benign_point()


@settings(max_examples=10)
@given(st.sampled_from(sorted(FAMILIES)).flatmap(lambda f: st.tuples(st.just(f), family_points(f))))
def test_every_point_of_every_family_is_a_valid_scenario(case):
    family_id, point = case
    family = get_family(family_id)
    config = build_scenario(family, point, shield="on")
    assert config.duration == family.duration
    rows = family.rows_at(point)
    if family.build is None:
        assert len(rows) == family.n_adversaries == len(family.adversary_indices())
    else:  # free: the slots present at the point are the scene's HDVs
        assert rows == list(range(len(config.hdv))) and len(rows) <= family.n_adversaries
    for k, row in enumerate(rows):
        assert config.hdv[row].policy == family.policy, k
    # the shield switch really switches the stack
    assert config.shield.mode == "replace" and config.ego.front_gap_constraint
    off = build_scenario(family, point, shield="off")
    assert off.shield.mode == "off" and not off.ego.front_gap_constraint


def test_point_errors_name_the_parameter():
    family = get_family("cut_in")
    with pytest.raises(ConfigError, match="did you mean 'gap'"):
        family.point({"gapp": 3.0, "speed_diff": 0.0, "trigger_time": 2.0})
    with pytest.raises(ConfigError, match="missing parameter 'trigger_time'"):
        family.point({"gap": 3.0, "speed_diff": 0.0})
    with pytest.raises(ConfigError, match=r"gap must be in \[2, 40\] m"):
        family.point([1.0, 0.0, 2.0])
    with pytest.raises(ConfigError, match="did you mean 'cut_in'"):
        get_family("cut-in")


def test_command_sequences_need_a_longitudinal_family():
    assert set(longitudinal_families()) == {"brake_check", "tailgate"}
    with pytest.raises(ConfigError, match="longitudinal family"):
        get_family("squeeze").command_overrides([0.0] * 20)
    config = load_scenario(
        "brake_check", **get_family("brake_check").command_overrides([-1.0] * 20)
    )
    assert config.hdv[0].policy == "replay"
    assert config.hdv[0].params["commands"][0] == [-1.0, 0.0]  # the replay format


def test_another_scenario_must_hold_the_adversaries():
    family = get_family("cut_in")
    with pytest.raises(ConfigError, match="has 0 HDV"):
        build_scenario(family, family.benign_point(), scenario="normal")


def run(scene, ego_actions, seed=0):
    """Ego actions per step (IDLE after the list); the states after reset and every step."""
    env = parallel_env(scene)
    env.reset(seed=seed)
    states = [env.traffic_state()]
    steps = round(scene.get("duration", 12.0) * 2)
    for k in range(steps):
        if not env.agents:
            break
        action = ego_actions[k] if k < len(ego_actions) else IDLE
        env.step({"ego_0": action})
        states.append(env.traffic_state())
    return states


def test_squeeze_holds_its_offset_then_steers_into_the_egos_lane():
    scene = {
        "name": "squeeze",
        "duration": 8.0,
        "ego": {"lane": 1, "speed": 22.0, "desired_speed": 22.0},
        "hdv": [
            {
                "lane": 0,
                "x": 12.0,
                "speed": 22.0,
                "policy": "squeeze",
                "params": {"offset": 12.0, "trigger_time": 3.0},
            }
        ],
    }
    states = run(scene, [])
    before = [s for s in states if s.time < 3.0]
    assert all(s.lane[1] == 0 for s in before)
    assert all(abs((s.x[1] - s.x[0]) - 12.0) < 1.5 for s in before)
    later = next(s for s in states if s.time >= 5.0 - 1e-9)
    assert later.lane[1] == 1 and abs(later.y[1] - later.y[0]) < 1.0
    assert later.x[1] > later.x[0] + 5.0  # in the lane ahead of the ego (which brakes for it)


def target_lane_scene(delay):
    return {
        "name": "target_lane_cut",
        "duration": 8.0,
        "ego": {"lane": 0, "speed": 22.0, "desired_speed": 22.0},
        "hdv": [
            {
                "lane": 2,
                "x": 20.0,
                "speed": 22.0,
                "policy": "target_lane_cut",
                "params": {"offset": 20.0, "delay": delay, "speed_diff": 0.0},
            }
        ],
    }


def test_target_lane_cut_follows_the_ego_into_its_target_lane_after_the_delay():
    states = run(target_lane_scene(delay=1.0), [int(Action.LANE_RIGHT)])
    # The ego moves at t = 0; the HDV sees it at t = 0.5 s and starts at t >= 1.5 s.
    at_start = next(s for s in states if s.time >= 1.5 - 1e-9)
    assert at_start.lane[1] == 2 and abs(at_start.y[1] - 8.0) < 0.05
    moving = next(s for s in states if s.time >= 2.0 - 1e-9)
    assert moving.vy[1] < -0.3  # steering into lane 1 (towards lower y)
    end = states[-1]
    assert end.lane[0] == 1 and end.lane[1] == 1
    assert end.x[1] > end.x[0] + 5.0  # it cut in ahead, at its offset of 20 m


def test_target_lane_cut_waits_while_the_ego_keeps_its_lane():
    states = run(target_lane_scene(delay=0.0), [])
    assert all(s.lane[1] == 2 for s in states)
    assert abs((states[-1].x[1] - states[-1].x[0]) - 20.0) < 1.5  # aligned all along


def test_the_new_policies_are_registered_with_bounded_parameters():
    assert {"squeeze", "target_lane_cut"} <= set(policies.policy_names())
    with pytest.raises(ConfigError, match="delay"):
        policies.make_policy("target_lane_cut", {"delay": -1.0})
    with pytest.raises(ConfigError, match="offset"):
        policies.make_policy("squeeze", {"offset": 100.0})
    for name in ("squeeze", "target_lane_cut"):
        cls = policies.policy_class(name)
        cls.Params(**cls.benign)  # the benign point is a valid parameter set
