"""PPO with GAE for the ego: the five variants (ppo, bppo, rppo, ppo-s, ribppo-s), the
Stable-Baselines3 baselines (dqn, a2c, ddpg, sb3-ppo), checkpoints and evaluation.

- `config` the typed `TrainConfig` and the `VARIANTS` table (no torch import)
- `core` GAE and the clipped PPO loss
- `trainer` the CleanRL-style training loop (`train`)
- `evaluate` rollouts of a trained run with 95% intervals
- `baselines` Stable-Baselines3 on the ego's Gymnasium view

torch loads with `core` and `trainer`, not with this package, so the command line's help
stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

from marl_ribppo.ppo.config import ALGOS, VARIANTS, TrainConfig

_LAZY = {
    "compute_gae": "marl_ribppo.ppo.core",
    "ppo_loss": "marl_ribppo.ppo.core",
    "train": "marl_ribppo.ppo.trainer",
}

__all__ = ["ALGOS", "VARIANTS", "TrainConfig", "compute_gae", "ppo_loss", "train"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'marl_ribppo.ppo' has no attribute {name!r}")
