"""The shield in the env: replacement, int8 masks in infos, intervention counts."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from marl_ribppo import Action, parallel_env
from marl_ribppo.env.parallel import SHIELD_REASONS
from marl_ribppo.scenario import ScenarioError
from marl_ribppo.shield import SafetyShield, ShieldReason


def test_replacement_executes_the_shield_decision_and_counts_it():
    # LANE_LEFT from the leftmost lane is OFF_ROAD: the shield turns it into IDLE.
    env = parallel_env(
        {"name": "edge", "ego": {"lane": 0}}, shield={"mode": "replace"}, max_cycles=4
    )
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"ego_0": int(Action.LANE_LEFT)})
    info = infos["ego_0"]
    assert info["shield_intervened"] is True
    assert SHIELD_REASONS[info["shield_reason"]] is ShieldReason.OFF_ROAD
    assert "action_mask" not in info  # replacement only
    _, _, _, _, infos = env.step({"ego_0": int(Action.IDLE)})
    assert infos["ego_0"]["shield_intervened"] is False and infos["ego_0"]["shield_reason"] == 0
    summary = env.episode_summary()
    assert summary["shield_interventions"] == 1
    assert summary["shield_interventions_by_reason"]["off_road"] == 1


def test_mask_mode_publishes_int8_masks_that_agree_with_the_shield():
    env = parallel_env("dense", shield={"mode": "mask"}, max_cycles=12)
    _, infos = env.reset(seed=3)
    shield = SafetyShield(env.config.shield_params)
    rng = np.random.default_rng(0)
    for _ in range(12):
        mask = infos["ego_0"]["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (5,)
        target = env._backend.vehicles[0].target_lane
        expected = shield.mask(env.traffic_state(), target_lane=target)
        np.testing.assert_array_equal(mask.astype(bool), expected)
        allowed = np.flatnonzero(mask)
        _, _, _, _, infos = env.step({"ego_0": int(rng.choice(allowed))})
        assert infos["ego_0"]["shield_intervened"] is False  # masked choices always pass
        if not env.agents:
            break


def test_shield_prevents_collisions_a_random_ego_otherwise_has():
    def collisions(shield_on: bool) -> int:
        total = 0
        rng = np.random.default_rng(5)
        for seed in range(3):
            env = parallel_env(
                "dense",
                seed=seed,
                shield={"mode": "replace" if shield_on else "off"},
                ego={"front_gap_constraint": shield_on},
            )
            env.reset()
            while env.agents:
                env.step({"ego_0": int(rng.integers(5))})
            total += env.episode_summary()["collisions"]
        return total

    assert collisions(False) >= 2
    assert collisions(True) == 0


def test_parallel_api_with_masks_in_infos():
    env = parallel_env("normal", hdv_policy="external", shield={"mode": "mask"}, seed=0)
    parallel_api_test(env, num_cycles=15)


def test_shield_configuration_errors():
    with pytest.raises(ScenarioError, match="shield.mode: must be one of 'off', 'replace', 'mask'"):
        parallel_env("normal", shield={"mode": "sometimes"})
    with pytest.raises(ScenarioError, match="r_sfe.*did you mean 'r_safe'"):
        parallel_env("normal", shield={"mode": "mask", "params": {"r_sfe": 3.0}})
    with pytest.raises(
        ScenarioError, match="shield.params.risk: the shield uses the scenario's \\[risk\\]"
    ):
        parallel_env("normal", shield={"params": {"risk": {}}})
    with pytest.raises(ScenarioError, match="needs ego.action = 'discrete'"):
        parallel_env("normal", shield={"mode": "replace"}, ego={"action": "continuous"})


def test_the_shield_reads_the_scenario_risk_table():
    env = parallel_env(
        "normal", shield={"mode": "replace", "params": {"r_safe": 7.5}}, risk={"w_d": 0.5}
    )
    assert env.ego_stack.shield is not None
    assert env.ego_stack.shield.params.r_safe == 7.5 and env.ego_stack.shield.params.risk.w_d == 0.5
