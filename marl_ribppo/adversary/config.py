"""`AdversaryConfig`: everything an adversary training run is (its ``config.toml``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.adversary.reward import AdversaryWeights
from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    from_mapping,
    param,
    read_toml,
    to_mapping,
)
from marl_ribppo.formats import RecordFormat, register_format
from marl_ribppo.ppo.config import SIMULATOR_SETTINGS, ppo_param

ADVERSARY_ALGO = "adversary"
"""The checkpoint's ``algo``."""


@dataclass(frozen=True)
class AdversaryConfig:
    """An adversary training run: the scene, the frozen ego, PPO's settings, the reward."""

    ego: str = param("greedy", doc="the frozen ego: 'greedy' or a trained run directory")
    scenario: str = param("adversary", doc="scenario name or TOML path (its HDVs to train)")
    hdvs: tuple[int, ...] = param((0,), lo=0, doc="HDV indices of the scenario to train")
    shield: str = param("on", choices=("on", "off"), doc="the ego's shield and gap constraint")
    total_steps: int = param(50_000, lo=1, doc="environment steps (all envs together)")
    seed: int = param(0, lo=0, doc="seed of torch, numpy and the environments")
    num_envs: int = param(
        2,
        lo=1,
        hi=64,
        doc="envs stepped together (numpy: one batch; highway-env: worker processes)",
    )
    num_steps: int = ppo_param("num_steps", 256)
    learning_rate: float = ppo_param("learning_rate", 3e-4)
    anneal_lr: bool = ppo_param("anneal_lr", True)
    anneal_start: int = ppo_param("anneal_start", 0)
    gamma: float = ppo_param("gamma", 0.99)
    gae_lambda: float = ppo_param("gae_lambda", 0.95)
    num_minibatches: int = ppo_param("num_minibatches", 4)
    update_epochs: int = ppo_param("update_epochs", 4)
    norm_adv: bool = ppo_param("norm_adv", True)
    clip_coef: float = ppo_param("clip_coef", 0.2)
    clip_vloss: bool = ppo_param("clip_vloss", True)
    ent_coef: float = ppo_param("ent_coef", 0.03)
    vf_coef: float = ppo_param("vf_coef", 0.5)
    max_grad_norm: float = ppo_param("max_grad_norm", 0.5)
    target_kl: float = ppo_param("target_kl", 0.0)
    norm_reward: bool = param(True, doc="divide rewards by a running std of the return")
    hidden: int = param(256, lo=1, hi=4096, doc="width of the MLP's hidden layers")
    max_cycles: int = param(0, lo=0, doc="truncate episodes after this many steps (0: never)")
    checkpoint_every: int = ppo_param("checkpoint_every", 5)
    torch_threads: int = param(1, lo=1, hi=64, doc="torch intra-op threads in the learner")
    simulator: str = param(
        "scenario",
        choices=SIMULATOR_SETTINGS,
        doc="what steps the road: highway, numpy, or scenario (as the scenario says)",
    )
    reward: AdversaryWeights = param(default_factory=AdversaryWeights)

    def __post_init__(self) -> None:
        check_bounds(self, "adversary")
        if len(set(self.hdvs)) != len(self.hdvs) or not self.hdvs:
            raise ConfigError(f"adversary.hdvs: distinct HDV indices, got {list(self.hdvs)}")
        if self.anneal_start >= self.total_steps:
            raise ConfigError(
                f"adversary.anneal_start: {self.anneal_start} must be below total_steps "
                f"({self.total_steps})"
            )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = to_mapping(self)
        return out

    def scenario_overrides(self) -> dict[str, Any]:
        """The overrides of the training scene (its ``simulator``, when set)."""
        return {} if self.simulator == "scenario" else {"simulator": self.simulator}


FLAG_FIELDS = tuple(f.name for f in dataclasses.fields(AdversaryConfig) if f.name != "reward")
"""The fields ``marl-ribppo adversary train`` has flags for (the reward: ``--config``)."""


ADVERSARY_FORMAT = register_format(
    RecordFormat("adversary run", 1, doc="1: config.toml stamped from the start")
)
"""An adversary run's ``config.toml`` format (`marl_ribppo.formats`)."""


def load_adversary_config(path: Path) -> AdversaryConfig:
    """The config of a run directory or a TOML file (errors name the file)."""
    from marl_ribppo.rundir import ADVERSARY_RUN, wrong_run_kind

    file = path / "config.toml" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(f"{path}: not an adversary run directory (no config.toml)")
    wrong = wrong_run_kind(path, ADVERSARY_RUN) if path.is_dir() else None
    if wrong:
        raise ConfigError(wrong)
    data = ADVERSARY_FORMAT.read(read_toml(file), str(file))
    try:
        return from_mapping(AdversaryConfig, data, "adversary")
    except ConfigError as exc:
        raise ConfigError(f"{file}: {exc}") from None
