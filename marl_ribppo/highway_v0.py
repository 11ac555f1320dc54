"""The multi-agent highway, version 0, in PettingZoo's module convention.

    from marl_ribppo import highway_v0
    env = highway_v0.parallel_env("normal", max_cycles=200)   # ParallelEnv
    aec = highway_v0.env("normal")                             # AEC, via parallel_to_aec
    raw = highway_v0.raw_env("normal")                         # the unwrapped ParallelEnv

Registered with PettingZoo's registry as ``marl_ribppo/highway-v0`` (parallel and AEC), so
``pettingzoo.make("parallel", "marl_ribppo/highway-v0")`` works once marl_ribppo is imported.
See `marl_ribppo.env.parallel` for agents, spaces, rewards and terminations.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec
from pettingzoo.utils.env import AECEnv

from marl_ribppo.env.parallel import HighwayParallelEnv, parallel_env

__all__ = ["env", "parallel_env", "raw_env"]


def raw_env(*args: Any, **kwargs: Any) -> HighwayParallelEnv:
    """The unwrapped parallel environment (same arguments as `parallel_env`)."""
    return parallel_env(*args, **kwargs)


def env(*args: Any, **kwargs: Any) -> AECEnv[str, Any, Any]:
    """The AEC version of the environment, through ``parallel_to_aec``."""
    return parallel_to_aec(parallel_env(*args, **kwargs))
