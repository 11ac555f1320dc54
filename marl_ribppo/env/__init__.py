"""The environment layer: the only part of marl_ribppo that touches highway-env.

- `parallel` the PettingZoo ``ParallelEnv`` (`parallel_env`, `HighwayParallelEnv`)
- `gym_env` the single-agent Gymnasium view of the ego
- `vector` `BatchedVectorEnv`: B ego envs on one batched numpy simulator
- `backend` highway-env road and vehicles behind a small interface
- `policies` the HDV policy registry (pure: commands from a `TrafficState`)
- `mpc` the ego's longitudinal MPC (cvxpy)
- `observations` numpy kinematics observations; `render` pygame frames

Submodules load lazily so that importing the pure parts (policies, MPC parameters) does not
pull in highway-env.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "parallel_env": "marl_ribppo.env.parallel",
    "HighwayParallelEnv": "marl_ribppo.env.parallel",
    "gym_env": "marl_ribppo.env.gym_env",
    "EgoHighwayEnv": "marl_ribppo.env.gym_env",
    "BatchedVectorEnv": "marl_ribppo.env.vector",
    "batched_vector_env": "marl_ribppo.env.vector",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'marl_ribppo.env' has no attribute {name!r}")
