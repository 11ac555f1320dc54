"""``policy = "adversary"``: an HDV driven by a trained adversary run, from its own seat.

Registered through the ``marl_ribppo.hdv_policies`` entry point; the run is loaded when the
policy is built (a missing, corrupt or non-finite checkpoint fails at env construction), and
the env checks at construction that the scenario's kinematics observation has the size the
adversary was trained on. It acts greedily with the five meta-actions.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError
from marl_ribppo.hdv import Command, HDVPolicy, Meta, PolicyContext
from marl_ribppo.state import TrafficState


def check_adversary_dir(run: str, where: str = "params.run") -> Path:
    """The adversary run directory ``run``, or one `ConfigError` saying what is missing."""
    if not run:
        raise ConfigError(f"{where}: give an adversary run directory (adversary train --out DIR)")
    path = Path(run)
    if not path.is_dir():
        raise ConfigError(f"{where}: adversary run {run!r} not found")
    for name in ("config.toml", "checkpoint.pt"):
        if not (path / name).is_file():
            raise ConfigError(f"{where}: {run!r} is not an adversary run (no {name})")
    return path


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def restore_net(path: Path, data: dict[str, Any]) -> Any:
    """The adversary network a loaded checkpoint (`load_checkpoint`) describes, with its
    weights; a `CheckpointError` naming ``path`` when they do not fit."""
    from marl_ribppo.nets.mlp import MLPActorCritic, MLPConfig
    from marl_ribppo.ppo.checkpoint import LOAD_ERRORS, misfit

    try:
        net = MLPActorCritic(
            int(data["obs_shape"][0]), int(data["n_actions"]), MLPConfig(**data["net"])
        )
        net.load_state_dict(data["model"])
    except LOAD_ERRORS as exc:
        raise misfit(path, "weights do not match", exc) from None
    return net


@dataclass(frozen=True)
class AdversaryParams:
    run: str = ""
    """Run directory written by ``marl-ribppo adversary train``."""

    def __post_init__(self) -> None:
        check_adversary_dir(self.run)


class AdversaryNetwork:
    """A trained adversary's network, loaded from its run directory: its most likely
    action (``greedy``, what the ``adversary`` HDV policy drives by) or one drawn from its
    distribution (``sample``, from torch's global generator)."""

    def __init__(self, run: str | Path, mode: str = "greedy") -> None:
        import torch

        from marl_ribppo.adversary.config import ADVERSARY_ALGO
        from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint

        if mode not in ("greedy", "sample"):
            raise ConfigError(f"mode: 'greedy' or 'sample', got {mode!r}")
        self.run = Path(run)
        self.mode = mode
        data = load_checkpoint(self.run / CHECKPOINT, ADVERSARY_ALGO)
        self.obs_dim = int(data["obs_shape"][0])
        self.net = restore_net(self.run / CHECKPOINT, data)
        self.net.eval()
        self.sha256 = file_sha256(self.run / CHECKPOINT)
        self._torch = torch

    def check_observation(self, size: int, where: str) -> None:
        """Refuse a scene whose observation vector is not the one the network was trained on."""
        if size != self.obs_dim:
            raise ConfigError(
                f"{where}: the adversary {self.run} reads observations of size {self.obs_dim}, "
                f"this scene gives {size} (its [observation] table differs from the training "
                "scene's)"
            )

    def act(self, obs: np.ndarray) -> int:
        x = self._torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(1, -1))
        with self._torch.no_grad():
            if self.mode == "sample":
                return int(self.net.get_action_and_value(x)[0].item())
            return int(self.net.greedy(x).item())


class AdversaryPolicy(HDVPolicy):
    """A trained adversary (see the module docstring)."""

    name = "adversary"
    Params = AdversaryParams

    def __init__(self, params: Any = None) -> None:
        super().__init__(params)
        self.network = AdversaryNetwork(self.params.run)

    def check_observation(self, shape: tuple[int, ...]) -> None:
        size = int(np.prod(shape))
        if size != self.network.obs_dim:
            raise ConfigError(
                f"params.run: the adversary {self.params.run!r} reads observations of "
                f"{self.network.obs_dim} values, this scenario's [observation] gives {size}; "
                "use the scenario it was trained on (its scenario.toml)"
            )

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        if ctx.observe is None:
            raise RuntimeError("the adversary policy needs the env's observation function")
        return Meta(Action(self.network.act(ctx.observe(row))))
