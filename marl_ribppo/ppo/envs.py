"""The ego's training environments: the Gymnasium view, the balanced reward, episode metrics.

`EpisodeMetrics` wraps the ego's Gymnasium view: it returns the training reward (the
balanced reward for the variants that use it, the raw R_t otherwise) and, on the last step
of an episode, adds ``info["episode_metrics"]`` with the raw and training returns, the length,
whether the ego crashed, its mean speed and speed spread, the time in a risky area, the
distance, the lane changes and the shield's interventions. Vector envs step several of
them in worker processes (highway-env) or on one batched simulator (numpy).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from marl_ribppo.reward import BalancedReward, BalanceParams


class EpisodeMetrics(gym.Wrapper[np.ndarray, Any, np.ndarray, Any]):
    """Training reward and per-episode metrics of the ego (see the module docstring)."""

    def __init__(
        self, env: gym.Env[np.ndarray, Any], balanced: bool, balance: BalanceParams | None = None
    ) -> None:
        super().__init__(env)
        self.balancer = BalancedReward(balance) if balanced else None
        self._reset_stats()

    def _reset_stats(self) -> None:
        self._raw = 0.0
        self._train = 0.0
        self._speeds: list[float] = []
        self._crashed = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if self.balancer is not None:
            self.balancer.reset()
        self._reset_stats()
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._record(*self.env.step(action))

    def step_begin(self, action: Any) -> None:
        """`step`'s first half, for a batched vector env (`EgoHighwayEnv.step_begin`)."""
        self.env.step_begin(action)  # type: ignore[attr-defined]

    def step_end(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """`step`'s second half, once the frames are simulated."""
        return self._record(*self.env.step_end())  # type: ignore[attr-defined]

    def _record(
        self,
        obs: np.ndarray,
        reward: SupportsFloat,
        terminated: bool,
        truncated: bool,
        info: dict[str, Any],
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        raw = float(reward)
        train = raw
        if self.balancer is not None:
            train = self.balancer(raw, float(info["risk"]), int(info["n_surrounding"]))
        self._raw += raw
        self._train += train
        self._speeds.append(float(info["speed"]))
        self._crashed = self._crashed or bool(info["crashed"])
        info["reward_train"] = train
        if terminated or truncated:
            summary = self.env.unwrapped.episode_summary()  # type: ignore[attr-defined]
            speeds = np.asarray(self._speeds)
            info["episode_metrics"] = {
                "return_raw": self._raw,
                "return_train": self._train,
                "length": len(self._speeds),
                "collision": float(self._crashed),
                "mean_speed": float(speeds.mean()),
                "speed_std": float(speeds.std()),
                "distance_m": float(summary["distance_m"]),
                "lane_changes": float(summary["lane_changes"]),
                "risky_time_s": float(summary["risky_time_s"]),
                "risky_time_fraction": float(summary["risky_time_fraction"]),
                "shield_interventions": float(summary.get("shield_interventions", 0)),
                "emergency_brakes": float(summary.get("emergency_brakes", 0)),
                "shield_misses": float(summary.get("shield_misses", 0)),
            }
        return obs, train, terminated, truncated, info


def make_env_fn(
    scenario: str,
    overrides: dict[str, Any],
    balanced: bool,
    max_cycles: int | None,
    seed: int,
) -> Callable[[], gym.Env[np.ndarray, Any]]:
    """A picklable-by-closure thunk building one wrapped ego env (for vector envs)."""

    def thunk() -> gym.Env[np.ndarray, Any]:
        from marl_ribppo.env.gym_env import gym_env
        from marl_ribppo.rundir import die_with_parent

        die_with_parent()  # a worker process ends with the trainer, however it ends
        env = gym_env(scenario, seed=seed, max_cycles=max_cycles, **overrides)
        return EpisodeMetrics(env, balanced=balanced)

    return thunk


def make_vector_env(
    scenario: str,
    overrides: dict[str, Any],
    balanced: bool,
    num_envs: int,
    seed: int,
    max_cycles: int | None = None,
) -> gym.vector.VectorEnv:
    """``num_envs`` ego envs (same-step autoreset), stepped as `vector_env_for` says."""
    from marl_ribppo.scenario import load_scenario

    fns = [
        make_env_fn(scenario, overrides, balanced, max_cycles, seed + i) for i in range(num_envs)
    ]
    return vector_env_for(fns, load_scenario(scenario, **overrides).simulator)


def vector_env_for(
    fns: list[Callable[[], gym.Env[Any, Any]]], simulator: str
) -> gym.vector.VectorEnv:
    """The thunks' envs as one vector env (same-step autoreset): on the numpy simulator, in
    this process on one batched simulator (`marl_ribppo.env.vector.BatchedVectorEnv`: the
    envs' outer layer offers ``step_begin`` / ``step_end``); on highway-env, in worker
    processes when there are several."""
    if simulator == "numpy":
        from marl_ribppo.env.vector import BatchedVectorEnv

        return BatchedVectorEnv(fns)
    return vector_env_of(fns)


def vector_env_of(fns: list[Callable[[], gym.Env[Any, Any]]]) -> gym.vector.VectorEnv:
    """The thunks' envs as one vector env: in worker processes when there are several."""
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    if len(fns) == 1:
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
