"""PPO with GAE for the ego: the five variants (ppo, bppo, rppo, ppo-s, ribppo-s), the
Stable-Baselines3 baselines (dqn, a2c, ddpg, sb3-ppo), checkpoints and evaluation.

- `config` the typed `TrainConfig` and the `VARIANTS` table
- `core` GAE and the clipped PPO loss
- `trainer` the CleanRL-style training loop (`train`)
- `evaluate` rollouts of a trained run with 95% intervals
- `baselines` Stable-Baselines3 on the ego's Gymnasium view
"""

from marl_ribppo.ppo.config import ALGOS, VARIANTS, TrainConfig
from marl_ribppo.ppo.core import compute_gae, ppo_loss

__all__ = ["ALGOS", "VARIANTS", "TrainConfig", "compute_gae", "ppo_loss"]
