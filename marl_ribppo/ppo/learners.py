"""The learner interface: what training, resuming and evaluating need of an algorithm.

A `Learner` trains a config into a run directory, reports how far a run's checkpoint has
got, and loads a finished run's policy; every one is registered in `LEARNERS` by name.
Three are:

- ``torch_ppo``: the project's PPO for the ego (`marl_ribppo.ppo.trainer`), for the five
  variants of the paper's ablation;
- ``sb3``: a thin adapter over Stable-Baselines3 (`marl_ribppo.ppo.baselines`), for the
  paper's baselines DQN, A2C, DDPG and SB3's PPO;
- ``adversary``: PPO for the learned HDVs (`marl_ribppo.adversary.learner`, registered
  when `marl_ribppo.adversary` is imported), one policy shared by the trained slots,
  against a frozen ego.

The two PPO learners run the one loop of `marl_ribppo.ppo.loop` over the arithmetic of
`marl_ribppo.ppo.core`. An ego learner (`EgoLearner`) also says how ``--shield on`` puts the
shield in its stack; every algorithm ``train --algo`` takes is a `Variant`
(`marl_ribppo.ppo.config.VARIANTS`) whose ``learner`` names one.

A new learner is one file with a class that satisfies `Learner` (and the `Policy` its runs
load as, registered in `marl_ribppo.ppo.policy.POLICIES` for the inference side, which never
reaches a training loop), registered with `register_learner`, and for an ego learner one
`VARIANTS` entry per algorithm it trains; nothing else branches on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, cast

from marl_ribppo.ppo.results import TrainingInterrupted, TrainResult
from marl_ribppo.registry import Registry

if TYPE_CHECKING:
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.policy import Policy

ConfigT = TypeVar("ConfigT", contravariant=True)
PolicyT = TypeVar("PolicyT", covariant=True)


class Learner(Protocol[ConfigT, PolicyT]):
    """An algorithm's training and inference, behind one interface: ``ConfigT`` is what a
    run is (its ``config.toml``), ``PolicyT`` what a finished run acts through."""

    def train(
        self,
        config: ConfigT,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        """Train ``config`` into ``run_dir`` (continuing its checkpoint when ``resume``).
        ``extra_overrides`` (scenario overrides) and ``env_fns`` (the environments'
        thunks, a mixture of scenes) are for learners that take them; the others refuse
        them with a `ConfigError`."""

    def load(self, run_dir: Path, config: ConfigT, mode: str = "greedy") -> PolicyT:
        """The run's policy (``greedy`` or ``sample``)."""

    def completed_steps(self, run_dir: Path, config: ConfigT) -> int:
        """Environment steps the run's checkpoint holds (a `CheckpointError` if unusable)."""


class EgoLearner(Learner["TrainConfig", "Policy"], Protocol):
    """A learner of the ego's policy (what `Variant.learner` names)."""

    shield_mode: str
    """How ``--shield on`` puts the shield in this learner's stack: ``mask`` (the policy
    picks among the allowed actions) or ``replace`` (the shield replaces a vetoed action)."""

    applies_overrides: bool
    """Whether a resume can change settings outside `marl_ribppo.config.RESUMABLE`
    (``--override``); False where the model file keeps its own (Stable-Baselines3's zip).
    A learner without the attribute is taken to apply them."""


def no_scene_mixtures(
    algo: str, extra_overrides: dict[str, Any] | None, env_fns: Sequence[Any] | None
) -> None:
    if extra_overrides or env_fns is not None:
        from marl_ribppo.config import ConfigError

        raise ConfigError(
            f"{algo}: this learner trains on its scenario only (no scenario overrides or "
            "mixtures of scenes)"
        )


class TorchPPO:
    """The project's PPO: `marl_ribppo.ppo.trainer`, checkpoints in ``checkpoint.pt``."""

    shield_mode = "mask"
    applies_overrides = True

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
    applies_overrides = False  # SB3's zip holds the hyperparameters it resumes with

    def train(
        self,
        config: TrainConfig,
        run_dir: Path,
        resume: bool = False,
        extra_overrides: dict[str, Any] | None = None,
        env_fns: Sequence[Callable[[], Any]] | None = None,
    ) -> TrainResult:
        from marl_ribppo.ppo.baselines import train_sb3

        no_scene_mixtures(f"{config.algo} (Stable-Baselines3)", extra_overrides, env_fns)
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


LEARNERS: Registry[Learner[Any, Any]] = Registry("learner", "learners")
"""Every learner by name (what a `Variant`'s ``learner`` gives, and ``adversary``)."""


def register_learner(name: str, learner: Learner[Any, Any]) -> Learner[Any, Any]:
    """Add ``learner`` under ``name``; returns it."""
    return LEARNERS.register(name, learner)


register_learner("torch_ppo", TorchPPO())
register_learner("sb3", StableBaselines3())


def learner_for(config: TrainConfig) -> EgoLearner:
    """The ego learner that trains and loads ``config.algo``."""
    from marl_ribppo.config import ConfigError

    name = config.variant.learner
    learner = LEARNERS.lookup(name)
    if not isinstance(getattr(learner, "shield_mode", None), str):
        raise ConfigError(
            f"{config.algo}: learner {name!r} does not train an ego (it has no shield_mode)"
        )
    return cast("EgoLearner", learner)


__all__ = [
    "LEARNERS",
    "EgoLearner",
    "Learner",
    "StableBaselines3",
    "TorchPPO",
    "TrainResult",
    "TrainingInterrupted",
    "learner_for",
    "no_scene_mixtures",
    "register_learner",
]
