"""Reward components and the balanced reward against hand-computed values."""

import math

import numpy as np
import pytest

from marl_ribppo import parallel_env
from marl_ribppo.reward import (
    REWARD_COMPONENTS,
    BalancedReward,
    BalanceParams,
    RewardWeights,
    balance_weight,
    reward_components,
)


def test_components_hand_values():
    w = RewardWeights(
        collision=3.0,
        risk=0.2,
        risk_cap=2.0,
        lane_change=0.1,
        efficiency=1.0,
        efficiency_shape="desired",
        speed_tolerance=10.0,
        constant=0.1,
    )
    r = reward_components(
        speed=22.0, desired_speed=24.0, crashed=False, lane_change_started=True, risk=0.5, weights=w
    )
    assert r["safety"] == pytest.approx(-0.1)  # -0.2 * 0.5
    assert r["stability"] == pytest.approx(-0.1)
    assert r["efficiency"] == pytest.approx(0.8)  # 1 - 2 / 10
    assert r["constant"] == pytest.approx(0.1)
    assert r["total"] == pytest.approx(0.7)
    crash = reward_components(30.0, 24.0, True, False, 5.0, w)
    assert crash["safety"] == pytest.approx(-3.0 - 0.2 * 2.0)  # risk capped at 2
    assert crash["efficiency"] == pytest.approx(0.4)
    assert reward_components(50.0, 24.0, False, False, 0.0, w)["efficiency"] == 0.0


def test_the_default_efficiency_rewards_higher_speed_as_the_paper_does():
    """r_e = clip(v / 30, 0, 1): every m/s counts; the desired speed does not enter."""
    w = RewardWeights()
    assert w.efficiency_shape == "speed" and w.speed_range == (0.0, 30.0)
    values = [
        reward_components(v, 24.0, False, False, 0.0, w)["efficiency"]
        for v in (0, 6, 15, 22.5, 27, 30, 35)
    ]
    assert values == pytest.approx([0.0, 0.2, 0.5, 0.75, 0.9, 1.0, 1.0])
    assert reward_components(27.0, 0.0, False, False, 0.0, w)["efficiency"] == pytest.approx(0.9)
    # the highway-env-style range [20, 30] leaves every speed below 20 m/s unrewarded
    hw = RewardWeights(speed_range=(20.0, 30.0))
    assert reward_components(18.0, 24.0, False, False, 0.0, hw)["efficiency"] == 0.0
    assert reward_components(22.5, 24.0, False, False, 0.0, hw)["efficiency"] == pytest.approx(0.25)


def test_the_default_collision_penalty_outweighs_a_step_at_top_speed():
    """A crash costs more than ten steps of the largest efficiency and constant reward."""
    w = RewardWeights()
    crash = reward_components(30.0, 24.0, True, False, 0.0, w)
    best = reward_components(30.0, 24.0, False, False, 0.0, w)
    assert w.collision == 10.0
    assert crash["total"] == pytest.approx(best["total"] - 10.0)
    assert -crash["safety"] > 9 * best["total"]
    with pytest.raises(ValueError, match="reward.speed_range"):
        RewardWeights(speed_range=(30.0, 20.0))


def test_balance_weight_bounds_and_monotonicity():
    p = BalanceParams(min_balance=0.2, max_balance=1.0, risk_gain=1.0, count_gain=0.25)
    assert balance_weight(0.0, 0, p) == 0.2
    assert balance_weight(1.0, 2, p) == pytest.approx(0.2 + 0.8 * math.tanh(1.5))
    values = [balance_weight(r, n, p) for r, n in [(0, 0), (0.1, 0), (0.1, 1), (1.0, 3), (5.0, 6)]]
    assert values == sorted(values) and all(0.2 <= v < 1.0 for v in values)
    with pytest.raises(ValueError, match="min_balance"):
        BalanceParams(min_balance=0.9, max_balance=0.5)


def test_balanced_reward_uses_the_mean_of_earlier_steps():
    p = BalanceParams(min_balance=0.5, max_balance=0.5)  # constant balance 0.5
    b = BalancedReward(p)
    assert b(1.0, 0.0, 0) == 1.0  # no history: the current reward
    assert b(0.0, 0.0, 0) == pytest.approx(0.5 * 1.0 + 0.5 * 0.0)
    assert b(2.0, 0.0, 0) == pytest.approx(0.5 * 0.5 + 0.5 * 2.0)  # mean of (1, 0) = 0.5
    assert b.average == pytest.approx(1.0)  # mean of (1, 0, 2)
    b.reset()
    assert b.average is None and b(3.0, 0.0, 0) == 3.0


def test_balanced_reward_moving_average_option():
    p = BalanceParams(min_balance=0.0, max_balance=0.0, average="moving", moving_beta=0.99)
    b = BalancedReward(p)
    b(1.0, 0.0, 0)
    b(0.0, 0.0, 0)
    # r_ave after (1, 0): 0.99 * 1 + 0.01 * 0 = 0.99; balance 0: r = r_ave
    assert b(5.0, 0.0, 0) == pytest.approx(0.99)


def test_env_reports_components_that_sum_to_the_reward():
    env = parallel_env("dense", max_cycles=8)
    env.reset(seed=1)
    for _ in range(8):
        _, rewards, _, _, infos = env.step({"ego_0": 2})
        info = infos["ego_0"]
        assert info["rewards"].shape == (len(REWARD_COMPONENTS),)
        assert rewards["ego_0"] == pytest.approx(float(np.sum(info["rewards"])))
        assert info["reward_raw"] == rewards["ego_0"]
        efficiency = info["rewards"][REWARD_COMPONENTS.index("efficiency")]
        expected = min(max(info["speed"] / 30.0, 0.0), 1.0)
        assert efficiency == pytest.approx(expected)
        if not env.agents:
            break
