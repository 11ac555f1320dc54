"""Behaviour of the multi-agent env: agents, terminations, errors, seeding, infos."""

import math

import numpy as np
import pytest

import marl_ribppo
from marl_ribppo import Action, parallel_env

IDLE = int(Action.IDLE)


def run_episode(env, policy=lambda agent, rng: IDLE, seed=0):
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    history = [(obs, None, None, None, infos)]
    while env.agents:
        out = env.step({a: policy(a, rng) for a in env.agents})
        history.append(out)
    return history


def random_discrete(agent, rng):
    return int(rng.integers(5))


def test_each_agent_leaves_exactly_once_and_never_returns():
    env = parallel_env("dense", hdv_policy="external", max_cycles=60)
    for seed in range(3):
        history = run_episode(env, random_discrete, seed)
        done_count = dict.fromkeys(env.possible_agents, 0)
        for _, _, terms, truncs, _ in history[1:]:
            for agent in terms:
                assert done_count[agent] == 0, f"{agent} stepped after leaving"
                done_count[agent] += int(terms[agent] or truncs[agent])
        assert set(done_count.values()) == {1}


def blocker_scene(**extra):
    """Ego at 25 m/s behind a stopped blocker 40 m ahead (35 m gap), gap constraint off."""
    return {
        "name": "crash",
        "duration": 20.0,
        "ego": {"lane": 1, "speed": 25.0, "desired_speed": 25.0, "front_gap_constraint": False},
        "hdv": [
            {
                "lane": 1,
                "x": 40.0,
                "speed": 0.0,
                "policy": "slow_blocker",
                "params": {"speed": 0.0},
            },
            {"lane": 0, "x": -30.0, "speed": 20.0, "policy": "external"},
        ],
        **extra,
    }


def test_ego_crash_terminates_ego_truncates_others_and_leaves_a_stopped_obstacle():
    env = parallel_env(blocker_scene())
    env.reset(seed=0)
    terms = truncs = infos = None
    while env.agents:
        _, rewards, terms, truncs, infos = env.step({a: IDLE for a in env.agents})
    assert terms == {"ego_0": True, "hdv_1": False}
    assert truncs == {"ego_0": False, "hdv_1": True}
    assert infos["ego_0"]["crashed"] is True and rewards["ego_0"] < 0
    state = env.traffic_state()
    assert state.n_vehicles == 3 and state.crashed[0] and state.crashed[1]
    assert env.episode_summary()["collisions"] == 1


def test_front_gap_constraint_prevents_the_same_crash():
    scene = blocker_scene()
    scene["ego"]["front_gap_constraint"] = True
    scene["hdv"][0]["x"] = 90.0  # 85 m gap: room to stop from 25 m/s at 6 m/s^2 with the jerk ramp
    env = parallel_env(scene, max_cycles=30)
    run_episode(env)
    assert not env.traffic_state().crashed[0]
    assert env.traffic_state().vx[0] < 1.0  # stopped behind the blocker


def test_crashed_hdv_agent_terminates_and_stays_as_an_obstacle():
    scene = {
        "name": "side_swipe",
        "ego": {"lane": 2, "speed": 22.0},
        "hdv": [
            {"lane": 0, "x": -60.0, "speed": 22.0, "policy": "external"},
            {"lane": 1, "x": -60.0, "speed": 22.0, "policy": "external"},
        ],
    }
    env = parallel_env(scene, max_cycles=30)
    env.reset(seed=0)
    left = {}
    for step in range(30):
        actions = {a: (int(Action.LANE_RIGHT) if a == "hdv_0" else IDLE) for a in env.agents}
        _, _, terms, _, _ = env.step(actions)
        for a, t in terms.items():
            if t:
                left[a] = step
        if "hdv_0" in left:
            break
    assert set(left) == {"hdv_0", "hdv_1"}
    assert env.agents == ["ego_0"]
    for _ in range(6):
        env.step({"ego_0": IDLE})
    state = env.traffic_state()
    assert state.crashed[1] and state.crashed[2] and not state.crashed[0]
    assert state.vx[1] == 0.0 and state.vx[2] == 0.0  # wrecks stop (10 m/s^2) and stay


def test_goal_distance_is_a_successful_termination():
    env = parallel_env("long_100m", hdv_policy="external")
    history = run_episode(env)
    _, _, terms, truncs, infos = history[-1]
    assert terms["ego_0"] and infos["ego_0"]["goal_reached"]
    assert infos["ego_0"]["distance"] >= 100.0
    assert all(truncs[a] for a in truncs if a != "ego_0" and not terms[a])
    assert env.episode_summary()["goal_reached"]


def test_duration_truncates_everyone():
    env = parallel_env("normal", hdv_policy="external", duration=2.0)
    history = run_episode(env)
    assert len(history) == 1 + 4  # 2 s at 2 Hz
    _, _, terms, truncs, infos = history[-1]
    assert all(truncs.values()) and not any(terms.values())
    assert infos["ego_0"]["time"] == pytest.approx(2.0)


def test_invalid_actions_name_the_agent_and_the_problem():
    env = parallel_env("normal", hdv_policy="external")
    env.reset(seed=0)
    full = dict.fromkeys(env.agents, IDLE)
    with pytest.raises(ValueError, match="invalid action for ego_0: invalid meta-action 7"):
        env.step({**full, "ego_0": 7})
    with pytest.raises(ValueError, match=r"missing actions for live agents \['hdv_1'\]"):
        env.step({a: IDLE for a in env.agents if a != "hdv_1"})
    with pytest.raises(ValueError, match="unknown agent 'hdv_9'"):
        env.step({**full, "hdv_9": IDLE})
    cont = parallel_env("normal", ego={"action": "continuous"})
    cont.reset(seed=0)
    with pytest.raises(
        ValueError, match=r"invalid action for ego_0: expected \(acceleration, steering\)"
    ):
        cont.step({"ego_0": np.array([2.0, 0.0])})
    with pytest.raises(ValueError, match="expected"):
        cont.step({"ego_0": IDLE})


def test_discrete_actions_are_integral_scalars_of_any_numeric_type():
    """SB3, SuperSuit and TorchRL pass numpy integers and 0-d arrays: accepted; a float, a
    bool or an array with a shape is an error, as the docs say."""
    import torch

    env = parallel_env("normal", simulator="numpy")
    for action in (3, np.int64(3), np.uint8(3), np.array(3), torch.tensor(3), "FASTER"):
        env.reset(seed=0)
        env.step({"ego_0": action})
        assert env.ego_stack.executed is Action.FASTER, repr(action)
    env.reset(seed=0)
    for action, message in (
        (3.0, "expected an integer meta-action, got 3.0"),
        (np.float32(3), "expected an integer meta-action"),
        (True, "expected an integer meta-action, got True"),
        (np.array([3]), r"got an array of shape \(1,\)"),
        (torch.tensor([[3]]), r"got an array of shape \(1, 1\)"),
        (np.array(3.0), "expected an integer meta-action"),
    ):
        with pytest.raises(ValueError, match=f"invalid action for ego_0: .*{message}"):
            env.step({"ego_0": action})


def test_the_spaces_dicts_and_an_unknown_agent_in_aec():
    from marl_ribppo import highway_v0

    env = parallel_env("normal", hdv_policy="external", simulator="numpy")
    assert list(env.observation_spaces) == list(env.action_spaces) == env.possible_agents
    assert env.observation_spaces["hdv_1"] == env.observation_space("hdv_1")
    assert env.action_spaces["ego_0"] == env.action_space("ego_0")
    aec = highway_v0.env("normal", simulator="numpy")
    aec.reset(seed=0)
    with pytest.raises(KeyError, match=r"unknown agent 'hdv_99'; possible agents: \['ego_0'\]"):
        aec.observe("hdv_99")
    assert aec.observe("ego_0").shape == aec.observation_space("ego_0").shape


def test_every_agent_s_info_has_one_structure_and_the_safety_keys():
    """Consumers that group agents (TorchRL's one group, skrl) stack the infos: every agent
    has the ego's keys, HDVs at neutral values; the ego reports its RSS margin and shield
    misses."""
    env = parallel_env("normal", hdv_policy="external", simulator="numpy", shield={"mode": "mask"})
    _, infos = env.reset(seed=0)
    for _ in range(4):
        keys = {a: sorted(i) for a, i in infos.items()}
        assert len({tuple(k) for k in keys.values()}) == 1, keys
        for key, value in infos["ego_0"].items():
            other = infos["hdv_1"][key]
            assert type(other) is type(value), key
            assert np.shape(other) == np.shape(value), key
        assert infos["hdv_1"]["executed_action"] == -1 and infos["hdv_1"]["target_lane"] == -1
        assert infos["hdv_1"]["action_mask"].tolist() == [1] * len(Action)
        before = env.traffic_state()
        _, _, _, _, infos = env.step(dict.fromkeys(env.agents, IDLE))
    # the margin is the judge's, against every vehicle ahead in the ego's lane, at the
    # state the step began from (the ego keeps its lane: its speed is its vx)
    from marl_ribppo.responsibility import ResponsibilityParams

    rules = ResponsibilityParams()
    margins = [
        float(before.x[j] - before.x[0] - 5.0)
        - rules.safe_distance(float(before.vx[0]), float(before.vx[j]))
        for j in range(1, before.n_vehicles)
        if before.lane[j] == before.lane[0] and before.x[j] > before.x[0]
    ]
    ego = infos["ego_0"]
    assert ego["shield_miss"] is False
    assert ego["rss_margin"] == pytest.approx(min(margins), abs=1e-6)


def test_step_before_reset_and_after_the_end():
    env = parallel_env("normal", duration=0.5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"ego_0": IDLE})
    run_episode(env)
    assert env.step({}) == ({}, {}, {}, {}, {})  # a finished episode steps as a no-op
    with pytest.raises(RuntimeError, match="episode is over.*call reset"):
        env.step({"ego_0": IDLE})


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"hdv_policy": "kamikaze"}, ValueError, "unknown HDV policy 'kamikaze'"),
        ({"hdv_policy": 3}, TypeError, "hdv_policy must be"),
        ({"render_mode": "ascii"}, ValueError, "render_mode must be one of"),
        ({"max_cycles": 0}, ValueError, "max_cycles must be a positive integer"),
    ],
)
def test_bad_constructor_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        parallel_env("normal", **kwargs)


def test_no_nan_in_observations_or_infos_and_observations_in_space():
    env = parallel_env("dense", hdv_policy="external", max_cycles=40)
    for obs, rewards, _, _, infos in run_episode(env, random_discrete, seed=4):
        for agent, o in obs.items():
            assert o.dtype == np.float32 and env.observation_space(agent).contains(o)
        for info in infos.values():
            for value in info.values():
                assert not (isinstance(value, float) and math.isnan(value))
        for r in (rewards or {}).values():
            assert math.isfinite(r)


def test_spaces_are_cached_and_their_seeding_survives_reset():
    env = parallel_env("normal", hdv_policy="external")
    space = env.action_space("hdv_0")
    assert space is env.action_space("hdv_0") and env.observation_space(
        "ego_0"
    ) is env.observation_space("ego_0")
    space.seed(7)
    expected = [space.sample() for _ in range(5)]
    space.seed(7)
    env.reset(seed=1)
    env.step(dict.fromkeys(env.agents, IDLE))
    env.reset(seed=2)
    assert [space.sample() for _ in range(5)] == expected
    with pytest.raises(KeyError, match="unknown agent"):
        env.action_space("hdv_42")


def test_constructor_seed_seeds_the_first_reset_only():
    a, _ = parallel_env("normal", seed=5).reset()
    b, _ = parallel_env("normal").reset(seed=5)
    np.testing.assert_array_equal(a["ego_0"], b["ego_0"])
    env = parallel_env("normal", seed=5)
    first, _ = env.reset()
    second, _ = env.reset()
    assert not np.array_equal(first["ego_0"], second["ego_0"])
    again, _ = env.reset(seed=5, options={"unknown_option": 1})
    np.testing.assert_array_equal(again["ego_0"], first["ego_0"])


def test_agent_names_follow_scenario_rows():
    env = parallel_env("cut_in", hdv_policy="external")
    assert env.possible_agents == ["ego_0", "hdv_0", "hdv_1", "hdv_2"]
    scene = marl_ribppo.load_scenario("normal").to_dict()
    scene["hdv"][2]["policy"] = "external"
    env = parallel_env(scene)
    assert env.possible_agents == ["ego_0", "hdv_2"]
    obs, _ = env.reset(seed=0)
    state = env.traffic_state()
    own = obs["hdv_2"].reshape(-1, 6)[0]
    assert own[2] == pytest.approx(state.vx[3] / 40.0, abs=1e-6)  # row 3 is hdv_2


def test_infos_report_speed_lane_crash_and_ego_distance():
    env = parallel_env("normal", hdv_policy="external")
    _, infos = env.reset(seed=0)
    assert set(infos["hdv_0"]) >= {"speed", "lane", "crashed"}
    assert {"distance", "goal_reached", "target_speed"} <= set(infos["ego_0"])
    _, _, _, _, infos = env.step(dict.fromkeys(env.agents, IDLE))
    state = env.traffic_state()
    assert infos["hdv_1"]["speed"] == pytest.approx(state.vx[2])
    assert infos["ego_0"]["distance"] == pytest.approx(state.x[0] - 100.0)


def test_faster_and_slower_move_the_mpc_target_within_bounds():
    env = parallel_env("normal", ego={"speed_step": 2.0, "max_speed": 30.0, "desired_speed": 24.0})
    _, infos = env.reset(seed=0)
    assert infos["ego_0"]["target_speed"] == 24.0
    _, _, _, _, infos = env.step({"ego_0": int(Action.FASTER)})
    assert infos["ego_0"]["target_speed"] == 26.0
    for _ in range(5):
        _, _, _, _, infos = env.step({"ego_0": int(Action.FASTER)})
    assert infos["ego_0"]["target_speed"] == 30.0
    _, _, _, _, infos = env.step({"ego_0": int(Action.SLOWER)})
    assert infos["ego_0"]["target_speed"] == 28.0


def test_from_the_speed_faster_and_slower_step_from_the_ego_speed_not_the_target():
    ego = {"speed_step": 2.0, "max_speed": 30.0, "desired_speed": 24.0, "speed": 22.0}
    wound = parallel_env("normal", ego=ego)
    relative = parallel_env("normal", ego=ego | {"speed_step_from": "speed"})
    for env in (wound, relative):
        env.reset(seed=0)

    def speed() -> float:  # along the heading: what the MPC is fed
        return relative._backend.speed(0)

    for _ in range(6):  # the MPC gains at most 3 m/s^2 x 0.5 s = 1.5 m/s a step
        _, _, _, _, wound_infos = wound.step({"ego_0": int(Action.FASTER)})
        before = speed()
        _, _, _, _, infos = relative.step({"ego_0": int(Action.FASTER)})
        assert infos["ego_0"]["target_speed"] == min(before + 2.0, 30.0)
        assert infos["ego_0"]["executed_action"] == int(Action.FASTER)
    assert wound_infos["ego_0"]["target_speed"] == 30.0  # 24 + 6 x 2, capped
    before = speed()
    assert before < 30.0 - 2.0  # so one SLOWER from the speed lands below the target
    _, _, _, _, infos = relative.step({"ego_0": int(Action.SLOWER)})
    assert infos["ego_0"]["target_speed"] == before - 2.0
    _, _, _, _, infos = wound.step({"ego_0": int(Action.SLOWER)})
    assert infos["ego_0"]["target_speed"] == 28.0  # still above the speed
    assert wound.traffic_state().vx[0] < 28.0


def test_from_the_speed_the_target_stays_within_zero_and_max_speed():
    # starting at 35 m/s with max_speed 20: SLOWER from the speed would be 33
    env = parallel_env(
        "normal",
        ego={"speed": 35.0, "max_speed": 20.0, "desired_speed": 20.0, "speed_step_from": "speed"},
    )
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"ego_0": int(Action.SLOWER)})
    assert infos["ego_0"]["target_speed"] == 20.0
    env = parallel_env("normal", ego={"speed": 1.0, "speed_step_from": "speed"})
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"ego_0": int(Action.SLOWER)})
    assert infos["ego_0"]["target_speed"] == 0.0


def test_lane_change_action_moves_the_ego_and_is_counted():
    env = parallel_env({"name": "empty", "ego": {"lane": 1}}, max_cycles=8)
    env.reset(seed=0)
    env.step({"ego_0": int(Action.LANE_LEFT)})
    for _ in range(5):
        env.step({"ego_0": IDLE})
    state = env.traffic_state()
    assert state.lane[0] == 0 and abs(state.y[0]) < 0.3
    assert env.episode_summary()["lane_changes"] == 1
    env.step({"ego_0": int(Action.LANE_LEFT)})  # already leftmost: stays on the road
    env.step({"ego_0": IDLE})
    assert env.traffic_state().lane[0] == 0


def test_continuous_ego_action_bypasses_the_mpc():
    env = parallel_env({"name": "empty", "ego": {"action": "continuous", "speed": 20.0}})
    env.reset(seed=0)
    v0 = env.traffic_state().vx[0]
    env.step({"ego_0": np.array([1.0, 0.0], dtype=np.float32)})  # +5 m/s^2 for 0.5 s
    assert env.traffic_state().vx[0] == pytest.approx(v0 + 2.5, abs=1e-6)


@pytest.mark.parametrize("simulator", ["highway", "numpy"])
def test_a_continuous_ego_leaving_the_road_crashes_into_its_barrier(simulator):
    env = parallel_env(
        {"name": "empty", "simulator": simulator, "ego": {"action": "continuous", "speed": 20.0}}
    )
    env.reset(seed=0)
    steer_left = np.array([0.0, -1.0], dtype=np.float32)
    for _ in range(40):
        assert not env.traffic_state().off_road(0)
        _, rewards, terms, truncs, infos = env.step({"ego_0": steer_left})
        if terms["ego_0"] or truncs["ego_0"]:
            break
        assert not infos["ego_0"]["off_road"] and not infos["ego_0"]["crashed"]
    else:
        pytest.fail("the ego steered to one side for 40 steps and stayed on the road")
    state = env.traffic_state()
    # the step that took the ego's centre past the edge of lane 0 (y < -2 m) ends it
    assert terms["ego_0"] and not truncs["ego_0"]
    assert state.off_road(0) and state.y[0] < -0.5 * state.lane_width
    assert not state.crashed[0]  # the simulator saw no collision
    assert infos["ego_0"]["off_road"] and infos["ego_0"]["crashed"]
    safety = infos["ego_0"]["rewards"][0]
    assert safety <= -env.config.reward.collision  # the collision penalty (plus any risk)
    assert rewards["ego_0"] == pytest.approx(infos["ego_0"]["reward_raw"])
    summary = env.episode_summary()
    assert summary["off_road"] and summary["collisions"] == 1
    assert env.agents == []


def test_off_road_is_the_centre_beyond_an_outer_lane_edge():
    from marl_ribppo.state import TrafficState

    # 3 lanes 4 m wide: centres at 0, 4 and 8 m, edges at -2 and 10 m
    ys = [-2.01, -1.99, 9.99, 10.01]
    state = TrafficState(x=[0, 10, 20, 30], y=ys, vx=[20.0] * 4, lane_count=3, lane_width=4.0)
    assert [state.off_road(k) for k in range(4)] == [True, False, False, True]


def test_learned_hdv_policy_is_called_with_observations():
    calls = []

    def slow_down(obs):
        calls.append(obs.shape)
        return int(Action.SLOWER)

    env = parallel_env("normal", hdv_policy=slow_down, max_cycles=6)
    env.reset(seed=0)
    v0 = env.traffic_state().vx[1:].copy()
    for _ in range(6):
        env.step({"ego_0": IDLE})
    assert len(calls) == 6 * 4 and set(calls) == {(36,)}
    assert np.all(env.traffic_state().vx[1:] < v0 - 4.0)


def test_state_and_render():
    env = parallel_env("normal", render_mode="rgb_array")
    env.reset(seed=0)
    s = env.state()
    assert s.shape == env.state_space.shape and s.dtype == np.float32
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # a real picture, not a blank frame
    env.close()


def test_a_reconfigured_env_runs_exactly_like_a_new_one():
    """Switching scenarios between episodes keeps the compiled MPC and the observers, and
    the episode is the one a new env would run (same hash of every state)."""
    import hashlib

    from marl_ribppo.config import ConfigError

    def run(env, seed):
        env.reset(seed=seed)
        digest = hashlib.sha256()
        while env.agents:
            env.step({"ego_0": 3})
            digest.update(np.round(env.traffic_state().as_array(), 6).tobytes())
        return digest.hexdigest()

    fresh = run(parallel_env("cut_in"), 4)
    reused = parallel_env("normal")
    run(reused, 1)
    mpc = reused.ego_stack.mpc
    reused.reconfigure("cut_in")
    assert run(reused, 4) == fresh and reused.ego_stack.mpc is mpc
    assert reused.state_space.shape == (4 * 10,)
    with pytest.raises(ConfigError, match="differs from 'cut_in' in lane_count"):
        reused.reconfigure("normal", lane_count=4)
