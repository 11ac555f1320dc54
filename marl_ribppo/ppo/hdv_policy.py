"""``policy = "learned"``: an HDV driven by a trained ego run, from its own seat.

Registered through the ``marl_ribppo.hdv_policies`` entry point (``pyproject.toml``), so
that the environment's policy registry never imports the learner. Importing this module
is light; torch loads when the policy is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError
from marl_ribppo.hdv import Command, HDVPolicy, Meta, PolicyContext
from marl_ribppo.state import TrafficState

RUN_FILES = ("checkpoint.pt", "sb3_model.zip")
"""A trained run holds one of these beside its ``config.toml``."""


def check_run_dir(run: str, where: str = "params.run") -> Path:
    """The run directory ``run``, or one `ConfigError` saying what is missing."""
    if not run:
        raise ConfigError(f"{where}: give the run directory of a trained ego (train --out DIR)")
    path = Path(run)
    if not path.is_dir():
        raise ConfigError(f"{where}: run directory {run!r} not found")
    if not (path / "config.toml").is_file():
        raise ConfigError(f"{where}: {run!r} is not a run directory (no config.toml)")
    if not any((path / name).is_file() for name in RUN_FILES):
        raise ConfigError(f"{where}: {run!r} holds no trained model ({' or '.join(RUN_FILES)})")
    return path


@dataclass(frozen=True)
class CheckpointParams:
    run: str = ""
    """Run directory written by ``marl-ribppo train`` (its config.toml and checkpoint)."""

    def __post_init__(self) -> None:
        check_run_dir(self.run)


class CheckpointPolicy(HDVPolicy):
    """An HDV driven by a trained ego policy, seeing the road from its own seat.

    The run's policy gets the observation it was trained on, built with this HDV as row 0
    (`TrafficState.viewed_from`): the image observations with their own frame stack per
    HDV, or the kinematics vector. It acts greedily and without a shield. The checkpoint is
    loaded when the policy is built, so a missing or corrupt run fails at env construction.
    """

    name = "learned"
    Params = CheckpointParams

    def __init__(self, params: Any = None) -> None:
        super().__init__(params)
        from marl_ribppo.ppo.policy import ViewpointDriver  # torch loads only for this policy

        self.driver = ViewpointDriver(self.params.run)

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self.driver.reset(row)

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        return Meta(Action.parse(self.driver.act(state, row)))
