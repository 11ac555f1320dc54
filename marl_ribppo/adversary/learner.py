"""The ``adversary`` learner (`marl_ribppo.ppo.learners.Learner`): PPO for learned HDVs.

Registered in `marl_ribppo.ppo.learners.LEARNERS` when `marl_ribppo.adversary` is imported
(the PPO package does not import the adversary's, which drives an ego that loads ego
runs). Training is `marl_ribppo.adversary.trainer.train_adversary`; a run loads as its
network (`marl_ribppo.adversary.policy.AdversaryNetwork`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from marl_ribppo.ppo.learners import no_scene_mixtures, register_learner
from marl_ribppo.ppo.results import TrainResult

if TYPE_CHECKING:
    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.adversary.policy import AdversaryNetwork


class AdversaryPPO:
    """PPO for learned HDVs (`marl_ribppo.adversary.trainer`), in ``checkpoint.pt``; a run
    loads as its network (`marl_ribppo.adversary.policy.AdversaryNetwork`)."""

    def train(
        self,
        config: AdversaryConfig,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        from marl_ribppo.adversary.trainer import train_adversary

        no_scene_mixtures("adversary", extra_overrides, env_fns)
        return train_adversary(config, run_dir, resume=resume)

    def load(
        self, run_dir: Path, config: AdversaryConfig, mode: str = "greedy"
    ) -> AdversaryNetwork:
        from marl_ribppo.adversary.policy import AdversaryNetwork

        return AdversaryNetwork(run_dir, mode)

    def completed_steps(self, run_dir: Path, config: AdversaryConfig) -> int:
        from marl_ribppo.adversary.config import ADVERSARY_ALGO
        from marl_ribppo.adversary.policy import restore_net
        from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint

        data = load_checkpoint(run_dir / CHECKPOINT, ADVERSARY_ALGO)
        restore_net(run_dir / CHECKPOINT, data)  # the weights fit the network
        return int(data["global_step"])


ADVERSARY_LEARNER = register_learner("adversary", AdversaryPPO())
"""The registered instance (``LEARNERS["adversary"]``)."""


__all__ = ["ADVERSARY_LEARNER", "AdversaryPPO"]
