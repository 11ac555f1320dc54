"""Reward components (paper Section IV.B) and the balanced reward (Section V). Pure numpy.

Step reward of the ego, R_t = r_s + r_st + r_e + r_a, with weights in `RewardWeights`:

- safety     r_s  = -collision * crashed - risk * min(R_ego, risk_cap)
                   (a collision penalty and a penalty on the hybrid risk at the ego)
- stability  r_st = -lane_change * [a lane change started this step]
- efficiency r_e  = efficiency * clip((v - v_low) / (v_high - v_low), 0, 1)
                   with [v_low, v_high] = speed_range (default [0, 30] m/s): every m/s
                   earns more, as in the paper's r_e (efficiency_shape = "speed", the
                   default); with efficiency_shape =
                   "desired", efficiency * max(0, 1 - |v - v_desired| / speed_tolerance)
                   instead (1 at the desired speed, 0 at speed_tolerance away)
- constant   r_a  = constant

The paper leaves the weights open. The defaults (collision 10, speed_range [0, 30] m/s) are
chosen so that crashing never pays: with highway-env's reward_speed_range of [20, 30] m/s
and a collision penalty of 3, following the `normal` flow's traffic at about 18 m/s earns
only the constant term, and a policy that always asks for FASTER and collides in 70% of
the episodes earns more than one that holds its speed and never collides (24.4 against
8.9 per episode; docs/study.md, "The first runs, and why the reward weights changed", and
``docs/study/fixed_policies.py``).

The balanced reward (`BalancedReward`) blends the current step reward with the mean of the
episode's earlier step rewards,

    r_t = (1 - b_t) * r_ave + b_t * r_current,

with the *balance* b_t (the paper's gamma; named so that it cannot be confused with the
discount factor) rising with the aggregated hybrid risk around the ego and the number of
surrounding HDVs:

    b_t = min_balance + (max_balance - min_balance) * tanh(risk_gain * R_t + count_gain * n_t)

so b_t lies in [min_balance, max_balance): calm steps lean on the episode's average (a
smooth, low-variance signal), risky crowded steps weigh the current outcome. ``r_ave`` is
the plain mean of the earlier step rewards (the paper's final definition; on the first step
there is no history and r_t = r_current); ``average = "moving"`` uses the paper's moving
average r_ave <- beta r_ave + (1 - beta) r_prev instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from marl_ribppo.config import ConfigError, check_bounds, param


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the step reward components (the scenario's ``[reward]`` table)."""

    collision: float = param(10.0, lo=0.0)
    """Penalty of a collision (r_s)."""
    risk: float = param(0.2, lo=0.0)
    """Penalty per unit of hybrid risk at the ego (r_s)."""
    risk_cap: float = param(2.0, lo=0.0, lo_open=True)
    """Risk above this value is not penalised further (r_s)."""
    lane_change: float = param(0.1, lo=0.0)
    """Penalty per lane change started (r_st)."""
    efficiency: float = param(1.0, lo=0.0)
    """Weight of the speed term (r_e)."""
    efficiency_shape: str = param("speed", choices=("speed", "desired"))
    """r_e rewards higher speeds over ``speed_range`` ("speed", the paper's), or closeness to
    the MPC's desired speed ("desired")."""
    speed_range: tuple[float, float] = param((0.0, 30.0), lo=0.0, hi=60.0, unit="m/s")
    """"speed" shape: r_e rises linearly from 0 at the low end to ``efficiency`` at the high
    end [m/s]."""
    speed_tolerance: float = param(10.0, lo=0.0, lo_open=True, unit="m/s")
    """"desired" shape: speed error at which r_e reaches 0 [m/s]."""
    constant: float = param(0.1, lo=-10.0, hi=10.0)
    """Constant reward per step (r_a)."""

    def __post_init__(self) -> None:
        check_bounds(self, "reward")
        low, high = self.speed_range
        if not low < high:
            raise ConfigError(f"reward.speed_range: low must be below high, got {[low, high]}")


DEFAULT_REWARD = RewardWeights()

REWARD_COMPONENTS = ("safety", "stability", "efficiency", "constant")
"""Order of the components in ``infos["ego_0"]["rewards"]`` (r_s, r_st, r_e, r_a)."""


def components_array(components: dict[str, float]) -> np.ndarray:
    """The components as a float64 array in `REWARD_COMPONENTS` order.

    The env reports this array, not the dict, so that tensor-based consumers (TorchRL's
    PettingZoo wrapper builds a spec from every info value) can stack infos.
    """
    return np.array([components[name] for name in REWARD_COMPONENTS], dtype=np.float64)


def reward_components(
    speed: float,
    desired_speed: float,
    crashed: bool,
    lane_change_started: bool,
    risk: float,
    weights: RewardWeights = DEFAULT_REWARD,
) -> dict[str, float]:
    """The four components and their sum, as reported in ``infos["ego_0"]["rewards"]``."""
    w = weights
    safety = -w.collision * float(crashed) - w.risk * min(max(risk, 0.0), w.risk_cap)
    stability = -w.lane_change * float(lane_change_started)
    if w.efficiency_shape == "speed":
        low, high = w.speed_range
        efficiency = w.efficiency * min(max((speed - low) / (high - low), 0.0), 1.0)
    else:
        efficiency = w.efficiency * max(0.0, 1.0 - abs(speed - desired_speed) / w.speed_tolerance)
    constant = w.constant
    return {
        "safety": safety,
        "stability": stability,
        "efficiency": efficiency,
        "constant": constant,
        "total": safety + stability + efficiency + constant,
    }


@dataclass(frozen=True)
class BalanceParams:
    """The balanced reward's weighting (see the module docstring)."""

    min_balance: float = param(0.2, lo=0.0, hi=1.0)
    """Weight of the current reward on a calm step (no risk, no surrounding HDV)."""
    max_balance: float = param(1.0, lo=0.0, hi=1.0)
    """Supremum of the weight of the current reward."""
    risk_gain: float = param(1.0, lo=0.0, unit="1/risk")
    """How fast the balance rises with the aggregated hybrid risk."""
    count_gain: float = param(0.25, lo=0.0, unit="1/vehicle")
    """How fast the balance rises with the number of surrounding HDVs."""
    average: str = param("mean", choices=("mean", "moving"))
    """r_ave: plain mean of the earlier step rewards, or the moving average."""
    moving_beta: float = param(0.99, lo=0.0, hi=1.0)
    """Decay of the moving average (the paper's 0.99)."""

    def __post_init__(self) -> None:
        check_bounds(self, "balance")
        if self.min_balance > self.max_balance:
            raise ConfigError(
                f"balance.min_balance: ({self.min_balance}) must not exceed max_balance "
                f"({self.max_balance})"
            )


def balance_weight(risk: float, n_surrounding: int, params: BalanceParams) -> float:
    """b_t in [min_balance, max_balance): rises with the risk and the surrounding count."""
    drive = params.risk_gain * max(risk, 0.0) + params.count_gain * max(n_surrounding, 0)
    return params.min_balance + (params.max_balance - params.min_balance) * math.tanh(drive)


class BalancedReward:
    """Stateful per-episode balanced reward; call `reset` at every episode start."""

    def __init__(self, params: BalanceParams | None = None) -> None:
        self.params = params or BalanceParams()
        self.reset()

    def reset(self) -> None:
        self._sum = 0.0
        self._count = 0
        self._moving: float | None = None

    @property
    def average(self) -> float | None:
        """r_ave over the earlier steps of the episode (None before the first step)."""
        if self._count == 0:
            return None
        if self.params.average == "mean":
            return self._sum / self._count
        return self._moving

    def __call__(self, reward: float, risk: float, n_surrounding: int) -> float:
        """The balanced reward of this step; records ``reward`` for the later steps."""
        average = self.average
        if average is None:
            balanced = reward
        else:
            b = balance_weight(risk, n_surrounding, self.params)
            balanced = (1.0 - b) * average + b * reward
        self._sum += reward
        self._count += 1
        beta = self.params.moving_beta
        self._moving = (
            reward if self._moving is None else beta * self._moving + (1.0 - beta) * reward
        )
        return balanced
