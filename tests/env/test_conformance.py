"""PettingZoo's and Gymnasium's own conformance checks, for every shipped scenario."""

import functools
import warnings

import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)

import marl_ribppo
from marl_ribppo import highway_v0, list_scenarios

SCENARIOS = sorted(list_scenarios())
MODES = ["external", "idm"]  # every HDV an agent / ego the only agent


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api(scenario, mode):
    env = marl_ribppo.parallel_env(scenario, hdv_policy=mode, seed=0)
    parallel_api_test(env, num_cycles=25)
    if mode == "external":
        assert len(env.possible_agents) == 1 + len(env.config.hdv)
    else:
        assert env.possible_agents == ["ego_0"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_seed(scenario, mode):
    parallel_seed_test(
        functools.partial(marl_ribppo.parallel_env, scenario, hdv_policy=mode, max_cycles=20),
        num_cycles=20,
    )


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("scenario", ["normal", "free", "cut_in"])
def test_aec_api_and_seed(scenario, mode):
    """The AEC view (`highway_v0.env`) passes PettingZoo's AEC checks too."""
    api_test(highway_v0.env(scenario, hdv_policy=mode, seed=0), num_cycles=25)
    seed_test(lambda: highway_v0.env(scenario, hdv_policy=mode, max_cycles=20), num_cycles=20)


@pytest.mark.parametrize("mode", MODES)
def test_render(mode):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # 'human' without a display
        render_test(functools.partial(highway_v0.env, "normal", hdv_policy=mode, max_cycles=10))


def test_max_cycles():
    max_cycles_test(highway_v0)


def test_max_cycles_every_scenario_and_mode():
    """max_cycles truncates every agent after exactly that many policy steps."""
    for scenario in SCENARIOS:
        for mode in MODES:
            env = marl_ribppo.parallel_env(scenario, hdv_policy=mode, max_cycles=3, seed=1)
            env.reset()
            steps = 0
            while env.agents:
                _, _, terms, truncs, _ = env.step({a: 1 for a in env.agents})
                steps += 1
            assert steps <= 3
            if steps == 3:
                assert all(truncs.values()) or any(terms.values())


@pytest.mark.parametrize("scenario", ["normal", "cut_in"])
def test_gymnasium_check_env(scenario):
    env = marl_ribppo.gym_env(scenario, seed=0, max_cycles=30)
    check_env(env, skip_render_check=True)


def test_gym_env_is_registered_and_continuous_option_checks():
    import gymnasium

    env = gymnasium.make(marl_ribppo.GYM_ID, scenario="normal", max_cycles=5)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    cont = marl_ribppo.gym_env("normal", ego={"action": "continuous"}, max_cycles=10)
    check_env(cont, skip_render_check=True)


def test_pettingzoo_registry():
    pytest.importorskip("pettingzoo.env_registry", reason="PettingZoo's registry is 1.27+")
    import pettingzoo

    par = pettingzoo.make("parallel", marl_ribppo.PETTINGZOO_ID, max_cycles=4)
    obs, _ = par.reset(seed=0)
    assert set(obs) == {"ego_0"}
    aec = pettingzoo.make("aec", marl_ribppo.PETTINGZOO_ID)
    aec.reset(seed=0)
    assert aec.agent_selection == "ego_0"


def test_an_older_pettingzoo_without_its_registry_still_imports(monkeypatch):
    # pettingzoo < 1.27 (AgileRL's pin) has no pettingzoo.env_registry: registering skips
    # PettingZoo's registry and keeps Gymnasium's, instead of failing the import.
    import sys

    import gymnasium

    monkeypatch.setitem(sys.modules, "pettingzoo.env_registry", None)
    monkeypatch.setitem(sys.modules, "pettingzoo.env_registry.registration", None)
    monkeypatch.delitem(gymnasium.registry, marl_ribppo.GYM_ID)
    marl_ribppo._register()
    assert marl_ribppo.GYM_ID in gymnasium.registry
