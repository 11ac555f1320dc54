"""The multi-agent highway, version 0, in PettingZoo's module convention.

    from marl_ribppo import highway_v0
    env = highway_v0.parallel_env("normal", max_cycles=200)   # ParallelEnv
    aec = highway_v0.env("normal")                             # AEC, as parallel_to_aec
    raw = highway_v0.raw_env("normal")                         # the unwrapped ParallelEnv

Registered with PettingZoo's registry as ``marl_ribppo/highway-v0`` (parallel and AEC), so
``pettingzoo.make("parallel", "marl_ribppo/highway-v0")`` works once marl_ribppo is imported.
See `marl_ribppo.env.parallel` for agents, spaces, rewards and terminations.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.env import AECEnv
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from marl_ribppo.env.parallel import HighwayParallelEnv, parallel_env

__all__ = ["env", "parallel_env", "raw_env"]


def raw_env(*args: Any, **kwargs: Any) -> HighwayParallelEnv:
    """The unwrapped parallel environment (same arguments as `parallel_env`)."""
    return parallel_env(*args, **kwargs)


class _HighwayAEC(parallel_to_aec_wrapper):
    """PettingZoo's parallel-to-AEC conversion, with an unknown agent named in the error."""

    def observe(self, agent: str) -> Any:
        if agent not in self.possible_agents:
            raise KeyError(f"unknown agent {agent!r}; possible agents: {self.possible_agents}")
        return super().observe(agent)


def env(*args: Any, **kwargs: Any) -> AECEnv[str, Any, Any]:
    """The AEC version of the environment, as PettingZoo's ``parallel_to_aec`` makes it
    (its conversion, wrapped to enforce the call order)."""
    return OrderEnforcingWrapper(_HighwayAEC(parallel_env(*args, **kwargs)))
