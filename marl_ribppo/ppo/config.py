"""The typed training configuration: CLI flags, an optional TOML file, and the variants.

`TrainConfig` is the one source of hyperparameters. ``marl-ribppo train`` builds its flags
from the fields (each field's ``doc`` is its ``--help`` line); ``--config F.toml`` supplies
values under them (flags given on the command line win), and the resolved config is saved
as ``config.toml`` in the run directory, from which ``--resume`` restarts.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.config import (
    ConfigError,
    add_config_flags,
    check_bounds,
    config_from_flags,
    from_mapping,
    param,
    read_toml,
)
from marl_ribppo.formats import FORMAT_KEY, RecordFormat, register_format
from marl_ribppo.registry import Registry

SIMULATOR_SETTINGS = ("scenario", "highway", "numpy")
"""A run's ``simulator``: as its scenario says, or one of `marl_ribppo.scenario.SIMULATORS`."""


@dataclass(frozen=True)
class Variant:
    """What distinguishes the five PPO variants (paper Section VII ablations) and baselines."""

    observation: str
    """Ego observation: scene_image, risk_image or kinematics."""
    network: str
    """The policy's network: attention or cnn (our PPO), mlp (Stable-Baselines3's)."""
    balanced: bool
    """Train on the balanced reward."""
    shield: bool
    """Safety shield (action masking). The MPC's front-gap constraint is a setting of its own
    (`TrainConfig.front_gap`), the same for every variant."""
    continuous: bool = False
    """Continuous ego action (DDPG)."""
    learner: str = "torch_ppo"
    """The `marl_ribppo.ppo.learners.Learner` that trains and loads it (``torch_ppo``, the
    project's PPO; ``sb3``, Stable-Baselines3)."""


VARIANTS: Registry[Variant] = Registry(
    "algorithm",
    "algorithms",
    {
        "ppo": Variant("scene_image", "cnn", balanced=False, shield=False),
        "bppo": Variant("scene_image", "cnn", balanced=True, shield=False),
        "rppo": Variant("risk_image", "attention", balanced=False, shield=False),
        "ppo-s": Variant("scene_image", "cnn", balanced=False, shield=True),
        "ribppo-s": Variant("risk_image", "attention", balanced=True, shield=True),
        "dqn": Variant("kinematics", "mlp", balanced=False, shield=False, learner="sb3"),
        "a2c": Variant("kinematics", "mlp", balanced=False, shield=False, learner="sb3"),
        "ddpg": Variant(
            "kinematics", "mlp", balanced=False, shield=False, continuous=True, learner="sb3"
        ),
        "sb3-ppo": Variant("kinematics", "mlp", balanced=False, shield=False, learner="sb3"),
    },
)
"""Every algorithm ``train --algo`` takes, by name (`VARIANTS.register` adds one; its
``learner`` must be registered in `marl_ribppo.ppo.learners.LEARNERS`)."""
PPO_ALGOS = tuple(name for name, v in VARIANTS.items() if v.learner == "torch_ppo")
"""The paper's five PPO variants (the project's learner)."""
SB3_ALGOS = tuple(name for name, v in VARIANTS.items() if v.learner == "sb3")
"""The Stable-Baselines3 baselines."""
ALGOS = tuple(VARIANTS)


PPO_PARAMS: dict[str, dict[str, Any]] = {
    "num_steps": {"lo": 1, "doc": "steps per environment per rollout"},
    "learning_rate": {"lo": 0.0, "lo_open": True, "doc": "Adam learning rate"},
    "anneal_lr": {"doc": "anneal the learning rate linearly to 0"},
    "anneal_start": {
        "lo": 0,
        "doc": "step the linear schedule starts from: 0 anneals over the whole budget (a "
        "resumed run continues the schedule); a continued run's own first step anneals "
        "over its own steps",
    },
    "gamma": {"lo": 0.0, "hi": 1.0, "doc": "discount factor"},
    "gae_lambda": {"lo": 0.0, "hi": 1.0, "doc": "GAE lambda"},
    "num_minibatches": {"lo": 1, "doc": "minibatches per epoch"},
    "update_epochs": {"lo": 1, "doc": "epochs per update"},
    "norm_adv": {"doc": "normalise advantages per minibatch"},
    "clip_coef": {"lo": 0.0, "lo_open": True, "doc": "surrogate clipping coefficient"},
    "clip_vloss": {"doc": "clip the value loss"},
    "ent_coef": {"lo": 0.0, "doc": "entropy bonus coefficient"},
    "vf_coef": {"lo": 0.0, "doc": "value loss coefficient"},
    "max_grad_norm": {"lo": 0.0, "lo_open": True, "doc": "gradient clipping norm"},
    "target_kl": {
        "lo": 0.0,
        "doc": "stop an update's epochs when approx KL exceeds it (0: never)",
    },
    "checkpoint_every": {"lo": 1, "doc": "write a checkpoint every this many updates"},
}
"""PPO's settings, declared once: the bounds and help line of each field that every PPO
learner's config (`TrainConfig`, `marl_ribppo.adversary.config.AdversaryConfig`) has, which
`ppo_param` gives to their fields (each config keeps its own default)."""


def ppo_param(name: str, default: Any) -> Any:
    """The field ``name`` of `PPO_PARAMS` with this config's ``default``."""
    return param(default, **PPO_PARAMS[name])


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of a training run (CleanRL's names where they exist)."""

    algo: str = param("ribppo-s", doc="algorithm: " + ", ".join(ALGOS) + " (VARIANTS)")
    scenario: str = param("normal", doc="scenario name or TOML path to train on")
    total_steps: int = param(50_000, lo=1, doc="total environment steps (all envs together)")
    seed: int = param(0, lo=0, doc="seed of torch, numpy and the environments")
    num_envs: int = param(
        2, lo=1, hi=64, doc="environments: worker processes on highway-env, one batch on numpy"
    )
    num_steps: int = ppo_param("num_steps", 128)
    learning_rate: float = ppo_param("learning_rate", 2.5e-4)
    anneal_lr: bool = ppo_param("anneal_lr", True)
    anneal_start: int = ppo_param("anneal_start", 0)
    gamma: float = ppo_param("gamma", 0.99)
    gae_lambda: float = ppo_param("gae_lambda", 0.95)
    num_minibatches: int = ppo_param("num_minibatches", 4)
    update_epochs: int = ppo_param("update_epochs", 4)
    norm_adv: bool = ppo_param("norm_adv", True)
    clip_coef: float = ppo_param("clip_coef", 0.2)
    clip_vloss: bool = ppo_param("clip_vloss", True)
    ent_coef: float = ppo_param("ent_coef", 0.01)
    vf_coef: float = ppo_param("vf_coef", 0.5)
    max_grad_norm: float = ppo_param("max_grad_norm", 0.5)
    target_kl: float = ppo_param("target_kl", 0.0)
    frame_stack: int = param(
        4, lo=1, hi=16, doc="frames per image observation (the GRU's time axis)"
    )
    max_cycles: int = param(
        0, lo=0, doc="truncate training episodes after this many steps (0: the scenario's duration)"
    )
    checkpoint_every: int = ppo_param("checkpoint_every", 5)
    torch_threads: int = param(
        1, lo=1, hi=64, doc="torch intra-op threads in training and evaluation"
    )
    front_gap: str = param(
        "on",
        choices=("on", "off"),
        doc="the MPC's front-gap constraint, independent of the algorithm",
    )
    norm_reward: bool = param(
        True, doc="divide training rewards by a running std of the discounted return"
    )
    simulator: str = param(
        "scenario",
        choices=SIMULATOR_SETTINGS,
        doc="what steps the road: highway (highway-env), numpy (marl_ribppo.sim), or "
        "scenario (as the scenario says)",
    )

    def __post_init__(self) -> None:
        check_bounds(self, "train")
        try:
            VARIANTS.lookup(self.algo)
        except ConfigError as exc:
            raise ConfigError(f"train.algo: {exc}") from None
        if self.anneal_start >= self.total_steps:
            raise ConfigError(
                f"train.anneal_start: {self.anneal_start} must be below total_steps "
                f"({self.total_steps})"
            )

    @property
    def variant(self) -> Variant:
        return VARIANTS[self.algo]

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    def env_overrides(self) -> dict[str, Any]:
        """Scenario overrides that realise this run's variant."""
        from marl_ribppo.scenario import safety_overrides

        v = self.variant
        overrides = safety_overrides("mask" if v.shield else "off", self.front_gap == "on")
        overrides["ego"]["observation"] = v.observation
        if v.continuous:
            overrides["ego"]["action"] = "continuous"
        if v.observation != "kinematics":
            overrides["image"] = {"frame_stack": self.frame_stack}
        if self.simulator != "scenario":
            overrides["simulator"] = self.simulator
        return overrides

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def dump_toml(data: dict[str, Any]) -> str:
    """A config (nested tables allowed) as TOML text."""
    import tomli_w

    return tomli_w.dumps(data)


def load_train_toml(path: str | Path, legacy: bool = False) -> dict[str, Any]:
    """Read a training TOML file (errors name the file). ``legacy``: a run's saved config,
    brought to the current format by `RUN_FORMAT` (a version-1 one completed by
    `legacy_defaults`); otherwise a ``--config`` file, whose ``format_version`` (a run's
    config.toml copied as a template) is checked and dropped, nothing else migrated."""
    path = Path(path)
    data = read_toml(path, "" if legacy else "--config")
    if legacy:
        data = RUN_FORMAT.read(data, str(path))
    else:
        RUN_FORMAT.version_of(data, str(path))
        data.pop(FORMAT_KEY, None)
    try:
        from_mapping(TrainConfig, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return data


def load_run_config(run_dir: Path) -> TrainConfig:
    """The resolved config saved in a run directory (errors name the problem)."""
    from marl_ribppo.rundir import EGO_RUN, wrong_run_kind

    path = run_dir / "config.toml"
    if not path.is_file():
        raise ConfigError(f"{run_dir}: not a run directory (no config.toml)")
    wrong = wrong_run_kind(run_dir, EGO_RUN)
    if wrong:
        raise ConfigError(wrong)
    data = load_train_toml(path, legacy=True)
    return from_mapping(TrainConfig, data, "train")


def legacy_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """A run's config.toml of format version 1 (no ``format_version``) as version 2 writes
    it: a config from before ``front_gap`` and ``norm_reward`` existed, as it ran (the gap
    constraint came with the shield, and rewards were not scaled)."""
    out = dict(data)
    algo = out.get("algo", "ribppo-s")
    if "front_gap" not in out and algo in VARIANTS:
        out["front_gap"] = "on" if VARIANTS[algo].shield else "off"
    out.setdefault("norm_reward", False)
    return out


RUN_FORMAT = register_format(
    RecordFormat(
        "ego run",
        2,
        {1: legacy_defaults},
        doc="2: config.toml stamped; from 1: `legacy_defaults` (front_gap, norm_reward)",
    )
)
"""A run directory's ``config.toml`` format (`marl_ribppo.formats`)."""


def add_arguments(
    parser: argparse.ArgumentParser, cls: type = TrainConfig, skip: tuple[str, ...] = ()
) -> None:
    """`marl_ribppo.config.add_config_flags` for a training config (``cls``)."""
    add_config_flags(parser, cls, skip)


def resolve(
    args: argparse.Namespace,
    base: dict[str, Any] | None = None,
    cls: type = TrainConfig,
    where: str = "train",
) -> Any:
    """`marl_ribppo.config.config_from_flags` for a training config (flags win over
    ``base``)."""
    return config_from_flags(args, cls, where, base)
