"""The risk field in the env: infos, time in risky area, image observations."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import marl_ribppo
from marl_ribppo import parallel_env
from marl_ribppo.observations.raster import rasterize
from marl_ribppo.risk import ego_risk, hybrid_risk


def follower(gap_centre: float, **extra):
    """Ego at 24 m/s, an HDV ``gap_centre`` m ahead (centre to centre) holding 24 m/s."""
    return {
        "name": "follow",
        "duration": 5.0,
        "ego": {"lane": 1, "speed": 24.0, "desired_speed": 24.0, "front_gap_constraint": False},
        "hdv": [
            {
                "lane": 1,
                "x": gap_centre,
                "speed": 24.0,
                "policy": "slow_blocker",
                "params": {"speed": 24.0},
            }
        ],
        **extra,
    }


def test_info_risk_is_the_ego_risk_of_the_state_every_step():
    env = parallel_env("dense", max_cycles=10)
    _, infos = env.reset(seed=2)
    assert infos["ego_0"]["risk"] == pytest.approx(ego_risk(env.traffic_state(), env.config.risk))
    while env.agents:
        _, _, _, _, infos = env.step({"ego_0": 1})
        assert infos["ego_0"]["risk"] == pytest.approx(
            ego_risk(env.traffic_state(), env.config.risk)
        )


def test_close_follower_spends_the_whole_episode_in_the_risky_area():
    env = parallel_env(follower(8.0))
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step({"ego_0": 1})
    # 8 m centre to centre: the static term alone is exp(-(8/10)^2) = 0.527 > 0.5; the dynamic
    # term adds between 0 and its value for a slower HDV (the sign of a ~0 speed difference
    # decides which side its sigmoid favours).
    risk = infos["ego_0"]["risk"]
    static = np.exp(-0.64)
    assert static - 1e-3 <= risk <= float(hybrid_risk(-8.0, 0.0, -1e-9)) + 1e-3
    assert risk > env.config.risk_threshold
    summary = env.episode_summary()
    assert summary["risky_time_s"] == pytest.approx(5.0)
    assert summary["risky_time_fraction"] == pytest.approx(1.0)


def test_far_vehicle_gives_no_risky_time_and_threshold_is_a_scenario_key():
    env = parallel_env(follower(60.0))
    env.reset(seed=0)
    while env.agents:
        env.step({"ego_0": 1})
    assert env.episode_summary()["risky_time_s"] == 0.0
    env = parallel_env(follower(60.0, risk_threshold=0.0))
    env.reset(seed=0)
    while env.agents:
        env.step({"ego_0": 1})
    assert env.episode_summary()["risky_time_fraction"] == pytest.approx(1.0)


@pytest.mark.parametrize(("observation", "channels"), [("risk_image", 4), ("scene_image", 3)])
def test_image_observation_is_the_raster_of_the_state(observation, channels):
    env = parallel_env("normal", ego={"observation": observation}, image={"frame_stack": 2})
    obs, _ = env.reset(seed=0)
    space = env.observation_space("ego_0")
    assert space.shape == (2 * channels, 32, 90) and space.contains(obs["ego_0"])
    first = rasterize(env.traffic_state(), env.config.ego_raster, env.config.risk)
    np.testing.assert_array_equal(obs["ego_0"][:channels], first)  # stack filled with frame 0
    np.testing.assert_array_equal(obs["ego_0"][channels:], first)
    obs, *_ = env.step({"ego_0": 1})
    np.testing.assert_array_equal(obs["ego_0"][:channels], first)  # oldest first
    newest = rasterize(env.traffic_state(), env.config.ego_raster, env.config.risk)
    np.testing.assert_array_equal(obs["ego_0"][channels:], newest)


def test_image_observation_passes_the_conformance_checks():
    env = parallel_env("normal", hdv_policy="external", ego={"observation": "risk_image"}, seed=0)
    parallel_api_test(env, num_cycles=10)
    check_env(
        marl_ribppo.gym_env("cut_in", ego={"observation": "scene_image"}, max_cycles=10),
        skip_render_check=True,
    )


def test_image_channels_cannot_be_set_in_the_image_table():
    from marl_ribppo.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="image.channels: the channels follow ego.observation"):
        parallel_env("normal", image={"channels": ["road"]})
    with pytest.raises(ScenarioError, match="image.*ahead"):
        parallel_env("normal", image={"ahead": 60.5})
    with pytest.raises(ScenarioError, match=r"risk.*xi_x"):
        parallel_env("normal", risk={"xi_x": -1.0})
