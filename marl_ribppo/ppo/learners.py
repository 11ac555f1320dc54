"""The learner interface: what training, resuming and evaluating need of an algorithm.

Every algorithm ``train --algo`` takes is a `Variant` (`marl_ribppo.ppo.config.VARIANTS`:
its observation, network, reward and shield) whose ``learner`` names a `Learner` in
`LEARNERS`. Two are registered:

- ``torch_ppo``: the project's PPO (`marl_ribppo.ppo.trainer`, on the one core of
  `marl_ribppo.ppo.core`), for the five variants of the paper's ablation;
- ``sb3``: a thin adapter over Stable-Baselines3 (`marl_ribppo.ppo.baselines`), for the
  paper's baselines DQN, A2C, DDPG and SB3's PPO.

A new learner is one file with a class that satisfies `Learner` and the `Policy` its runs
load as, registered with `register_learner` and `marl_ribppo.ppo.policy.POLICIES` (the
inference side, which never reaches a training loop), and one `VARIANTS` entry per
algorithm it trains; nothing else branches on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from marl_ribppo.ppo.results import TrainingInterrupted, TrainResult
from marl_ribppo.registry import Registry

if TYPE_CHECKING:
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.policy import Policy


class Learner(Protocol):
    """An algorithm's training and inference, behind one interface."""

    shield_mode: str
    """How ``--shield on`` puts the shield in this learner's stack: ``mask`` (the policy
    picks among the allowed actions) or ``replace`` (the shield replaces a vetoed action)."""

    def train(
        self,
        config: TrainConfig,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        """Train ``config`` into ``run_dir`` (continuing its checkpoint when ``resume``)."""

    def load(self, run_dir: Path, config: TrainConfig, mode: str = "greedy") -> Policy:
        """The run's policy (``greedy`` or ``sample``), acting through ``Policy.act``."""

    def completed_steps(self, run_dir: Path, config: TrainConfig) -> int:
        """Environment steps the run's checkpoint holds (a `CheckpointError` if unusable)."""


class TorchPPO:
    """The project's PPO: `marl_ribppo.ppo.trainer`, checkpoints in ``checkpoint.pt``."""

    shield_mode = "mask"

    def train(
        self,
        config: TrainConfig,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        from marl_ribppo.ppo.trainer import train

        return train(config, run_dir, resume, extra_overrides, env_fns)

    def load(self, run_dir: Path, config: TrainConfig, mode: str = "greedy") -> Policy:
        from marl_ribppo.ppo.policy import TorchPolicy

        return TorchPolicy(run_dir, config, mode)  # as `policy.POLICIES` loads it

    def completed_steps(self, run_dir: Path, config: TrainConfig) -> int:
        from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint
        from marl_ribppo.ppo.policy import restore_agent

        data = load_checkpoint(run_dir / CHECKPOINT, config.algo)
        restore_agent(run_dir / CHECKPOINT, config, data)  # the weights fit the run's network
        return int(data["global_step"])


class StableBaselines3:
    """Stable-Baselines3's algorithms (`marl_ribppo.ppo.baselines`), in ``sb3_model.zip``."""

    shield_mode = "replace"

    def train(
        self,
        config: TrainConfig,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        from marl_ribppo.config import ConfigError
        from marl_ribppo.ppo.baselines import train_sb3

        if extra_overrides or env_fns is not None:
            raise ConfigError(
                f"{config.algo}: Stable-Baselines3 baselines train on their scenario only "
                "(no scenario overrides or mixtures of scenes)"
            )
        import torch

        torch.set_num_threads(config.torch_threads)  # no oversubscription, as our PPO's
        result: TrainResult = train_sb3(config, run_dir, resume=resume)
        return result

    def load(self, run_dir: Path, config: TrainConfig, mode: str = "greedy") -> Policy:
        from marl_ribppo.ppo.policy import SB3Policy

        return SB3Policy(run_dir, config, mode)  # as `policy.POLICIES` loads it

    def completed_steps(self, run_dir: Path, config: TrainConfig) -> int:
        from marl_ribppo.ppo.policy import SB3_MODEL, sb3_steps

        return sb3_steps(run_dir / SB3_MODEL)


LEARNERS: Registry[Learner] = Registry("learner", "learners")
"""Every learner by the name a `Variant`'s ``learner`` gives."""


def register_learner(name: str, learner: Learner) -> Learner:
    """Add ``learner`` under ``name`` (what `Variant.learner` refers to); returns it."""
    return LEARNERS.register(name, learner)


register_learner("torch_ppo", TorchPPO())
register_learner("sb3", StableBaselines3())


def learner_for(config: TrainConfig) -> Learner:
    """The learner that trains and loads ``config.algo``."""
    return LEARNERS.lookup(config.variant.learner)


__all__ = [
    "LEARNERS",
    "Learner",
    "StableBaselines3",
    "TorchPPO",
    "TrainResult",
    "TrainingInterrupted",
    "learner_for",
    "register_learner",
]
