"""Learned adversarial HDVs: PPO-trained HDV policies with a responsibility-aware reward.

- `reward`: `AdversaryWeights`, `AdversaryReward` (the terms, judged by
  `marl_ribppo.responsibility`), `TERMS`;
- `env`: `AdversaryEnv`, the PettingZoo env seen from the adversary slots, the ego frozen
  behind its shield and MPC;
- `config`: `AdversaryConfig` (a run's ``config.toml``);
- `trainer`: `train_adversary`, PPO with one policy shared by the trained HDVs;
- `learner`: the ``adversary`` learner of `marl_ribppo.ppo.learners.LEARNERS` (registered
  on import of this package);
- `policy`: ``policy = "adversary"`` (entry point), a finished run as an HDV policy;
- `evaluate`: `evaluate_adversary`, the ego-at-fault and adversary-at-fault rates.

torch loads with the trainer and the policy's network, not with this package.
"""

from __future__ import annotations

from marl_ribppo.adversary import learner as learner  # registers LEARNERS["adversary"]
from marl_ribppo.adversary.config import AdversaryConfig, load_adversary_config
from marl_ribppo.adversary.reward import TERMS, AdversaryReward, AdversaryWeights

__all__ = [
    "TERMS",
    "AdversaryConfig",
    "AdversaryReward",
    "AdversaryWeights",
    "load_adversary_config",
]
