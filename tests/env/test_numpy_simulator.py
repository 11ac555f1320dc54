"""The env on the numpy simulator (``simulator = "numpy"``) against highway-env, end to end.

`tests/sim/test_sim_vs_highway.py` compares the two backends frame by frame; here whole
envs are compared: the same scenario and seed, every agent's actions drawn from one seeded
generator (from the allowed ones when the shield publishes a mask), and the observations,
rewards, terminations, truncations and infos must agree step for step, in PettingZoo's
parallel view and in the Gymnasium view through an autoresetting vector env (so the final
observation of each episode too).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from pettingzoo.test import parallel_api_test

import marl_ribppo
from marl_ribppo.config import ConfigError
from marl_ribppo.env.backend import WRECK_COLOR
from marl_ribppo.env.highway import HighwayBackend
from marl_ribppo.sim import NumpyBackend

TOLERANCE = 1e-9


def assert_same(a: Any, b: Any, where: str) -> None:
    """Equal values: arrays and floats within `TOLERANCE`, everything else exactly."""
    if isinstance(a, Mapping):
        assert isinstance(b, Mapping) and set(a) == set(b), f"{where}: keys {set(a)} != {set(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, tuple | list):
        assert isinstance(b, tuple | list) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, f"{where}: {a.shape} != {b.shape}"
        if a.dtype == object:  # a vector env's final_obs / final_info: one entry per env
            for index in np.ndindex(a.shape):
                assert_same(a[index], b[index], f"{where}{list(index)}")
        elif a.dtype.kind in "fc":
            np.testing.assert_allclose(a, b, rtol=0, atol=TOLERANCE, err_msg=where)
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) or isinstance(b, float):
        assert abs(float(a) - float(b)) <= TOLERANCE, f"{where}: {a!r} != {b!r}"
    else:
        assert a == b and type(a) is type(b), f"{where}: {a!r} != {b!r}"


def draw_action(env: Any, agent: str, info: Mapping[str, Any], rng: np.random.Generator) -> Any:
    """A random action of the agent's space, among the allowed ones under a mask."""
    space = env.action_space(agent)
    if not hasattr(space, "n"):
        return rng.uniform(-1.0, 1.0, size=space.shape).astype(np.float32)
    mask = info.get("action_mask")
    allowed = np.flatnonzero(mask) if mask is not None else np.arange(space.n)
    return int(rng.choice(allowed))


CASES = [
    ("normal", {"hdv_policy": "external"}),  # every HDV an agent
    ("normal", {"shield": {"mode": "mask"}}),  # the ego samples from the shield's mask
    ("dense", {"hdv_policy": "external", "hdv_action": "continuous"}),
    ("dense", {"ego": {"action": "continuous"}}),
    ("cut_in", {}),  # a scripted cut-in, the ego the only agent
    ("cut_in", {"shield": {"mode": "replace"}, "ego": {"observation": "risk_image"}}),
]


@pytest.mark.parametrize("seed", [0, 7])
@pytest.mark.parametrize(("scenario", "options"), CASES)
def test_the_parallel_env_is_the_same_on_both_simulators(scenario, options, seed):
    kwargs = dict(options)
    hdv_policy = kwargs.pop("hdv_policy", None)
    envs = {
        sim: marl_ribppo.parallel_env(
            scenario, hdv_policy=hdv_policy, max_cycles=30, simulator=sim, **kwargs
        )
        for sim in ("highway", "numpy")
    }
    assert isinstance(envs["highway"]._backend, HighwayBackend)
    assert isinstance(envs["numpy"]._backend, NumpyBackend)
    rngs = {sim: np.random.default_rng(seed) for sim in envs}
    for episode in range(2):
        out = {sim: env.reset(seed=seed + episode) for sim, env in envs.items()}
        assert_same(out["highway"], out["numpy"], f"reset {episode}")
        infos = {sim: out[sim][1] for sim in envs}
        step = 0
        while envs["highway"].agents:
            assert envs["numpy"].agents == envs["highway"].agents
            actions = {
                sim: {a: draw_action(env, a, infos[sim][a], rngs[sim]) for a in env.agents}
                for sim, env in envs.items()
            }
            out = {sim: env.step(actions[sim]) for sim, env in envs.items()}
            assert_same(out["highway"], out["numpy"], f"episode {episode} step {step}")
            assert_same(envs["highway"].state(), envs["numpy"].state(), f"state at step {step}")
            infos = {sim: out[sim][4] for sim in envs}
            step += 1
        assert not envs["numpy"].agents
        assert_same(envs["highway"].episode_summary(), envs["numpy"].episode_summary(), "summary")


@pytest.mark.parametrize("scenario", ["normal", "cut_in"])
def test_the_gym_view_autoresets_alike_final_observations_included(scenario):
    # same-step autoreset, as the trainer steps its vector envs
    def vector(sim: str) -> SyncVectorEnv:
        def make() -> Any:
            return marl_ribppo.gym_env(scenario, max_cycles=6, simulator=sim)

        return SyncVectorEnv([make], autoreset_mode=AutoresetMode.SAME_STEP)

    envs = {sim: vector(sim) for sim in ("highway", "numpy")}
    out = {sim: env.reset(seed=3) for sim, env in envs.items()}
    assert_same(out["highway"], out["numpy"], "reset")
    rng = np.random.default_rng(3)
    endings = 0
    for step in range(20):  # several episodes of at most 6 steps
        action = np.array([int(rng.integers(5))])
        out = {sim: env.step(action) for sim, env in envs.items()}
        obs, _, terms, truncs, infos = out["highway"]
        assert_same(out["highway"], out["numpy"], f"step {step}")
        if terms[0] or truncs[0]:
            endings += 1
            assert infos["_final_obs"][0] and infos["final_obs"][0].shape == obs[0].shape
    assert endings >= 3
    for env in envs.values():
        env.close()


def test_parallel_api_on_numpy():
    env = marl_ribppo.parallel_env("normal", hdv_policy="external", seed=0, simulator="numpy")
    parallel_api_test(env, num_cycles=25)
    env = marl_ribppo.parallel_env("normal", seed=0, simulator="numpy")
    parallel_api_test(env, num_cycles=25)


def test_render_on_numpy_draws_the_frames_highway_env_draws():
    frames = {}
    for sim in ("highway", "numpy"):
        env = marl_ribppo.parallel_env(
            "dense", hdv_policy="external", render_mode="rgb_array", simulator=sim
        )
        env.reset(seed=5)
        shots = [env.render()]
        wrecks = [bool(env.traffic_state().crashed.any())]
        for _ in range(4):
            env.step({a: 3 for a in env.agents})  # FASTER: crashes in dense traffic
            shots.append(env.render())
            wrecks.append(bool(env.traffic_state().crashed.any()))
        env.close()
        frames[sim] = np.stack(shots)
        # wrecks are drawn in WRECK_COLOR, whatever their role; nothing else is
        red = [bool((shot == np.array(WRECK_COLOR, np.uint8)).all(axis=-1).any()) for shot in shots]
        assert red == wrecks and wrecks[-1] and not wrecks[0], (red, wrecks)
    assert frames["numpy"].shape == frames["highway"].shape == (5, 150, 600, 3)
    assert frames["numpy"].dtype == np.uint8 and frames["numpy"].max() > 0
    assert len(np.unique(frames["numpy"].reshape(-1, 3), axis=0)) > 4  # road, lines, cars
    np.testing.assert_array_equal(frames["numpy"], frames["highway"])


def test_reconfigure_switches_the_simulator():
    env = marl_ribppo.parallel_env("normal", seed=0)
    assert isinstance(env._backend, HighwayBackend)
    env.reconfigure("normal", simulator="numpy")
    assert isinstance(env._backend, NumpyBackend)
    env.reset(seed=0)
    env.step({"ego_0": 1})


def test_an_unknown_simulator_is_one_error_naming_the_key_and_the_values():
    with pytest.raises(ConfigError) as info:
        marl_ribppo.parallel_env("normal", simulator="bullet")
    message = str(info.value)
    assert "\n" not in message
    assert "simulator" in message and "'highway', 'numpy'" in message and "bullet" in message
    with pytest.raises(ConfigError, match="simulator"):
        marl_ribppo.gym_env("normal", simulator="Numpy")


def test_the_default_is_highway_env_and_a_scenario_dict_records_the_simulator():
    from marl_ribppo.scenario import load_scenario

    assert load_scenario("normal").simulator == "highway"
    data = load_scenario("normal", simulator="numpy").to_dict()
    assert data["simulator"] == "numpy"
    assert load_scenario(data).simulator == "numpy"
    env = marl_ribppo.gym_env(data)
    assert isinstance(env.par_env._backend, NumpyBackend)
