"""What a policy tells a vehicle to do for one policy step, and the replay-file entries.

- `FollowIDM`: highway-env's IDM (longitudinal) and MOBIL (lane changes), per frame.
- `Meta`: one of the five meta-actions, with highway-env's ``ControlledVehicle`` meaning
  (FASTER/SLOWER move the target speed by 5 m/s, lane changes move the target lane).
- `Track`: a target speed and lane, tracked per frame by highway-env's speed and lane
  controllers.
- `Accelerate`: a fixed longitudinal acceleration; steering by the lane controller.
- `Control`: a fixed (acceleration, steering) pair, the replay format's continuous entry.

The vehicle holds a command over the policy step's simulation frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError
from marl_ribppo.vehicle import ACCEL_LIMIT, MAX_STEERING


@dataclass(frozen=True)
class FollowIDM:
    """Drive with IDM and MOBIL."""


@dataclass(frozen=True)
class Meta:
    """A meta-action with highway-env's ControlledVehicle semantics."""

    action: Action


@dataclass(frozen=True)
class Track:
    """Track a target speed [m/s] and lane with the vehicle's own controllers."""

    speed: float
    lane: int


@dataclass(frozen=True)
class Accelerate:
    """Hold an acceleration [m/s^2]; steer to ``lane`` (None: the current target lane)."""

    acceleration: float
    lane: int | None = None


@dataclass(frozen=True)
class Control:
    """Hold an acceleration [m/s^2] and a front-wheel steering angle [rad]."""

    acceleration: float
    steering: float


Command = FollowIDM | Meta | Track | Accelerate | Control


def parse_replay_entry(entry: Any, where: str = "entry") -> Meta | Control:
    """One replay entry: a meta-action (int or name) or an [acceleration, steering] pair.

    Raises `ConfigError` naming ``where`` when the entry is neither, or out of bounds.
    """
    if isinstance(entry, list | tuple | np.ndarray) and len(entry) == 2:
        try:
            acc, steer = float(entry[0]), float(entry[1])
        except (TypeError, ValueError):
            raise ConfigError(
                f"{where}: [acceleration, steering] must be numbers, got {entry!r}"
            ) from None
        if not (math.isfinite(acc) and abs(acc) <= ACCEL_LIMIT):
            raise ConfigError(
                f"{where}: acceleration must be in [-{ACCEL_LIMIT:g}, {ACCEL_LIMIT:g}] m/s^2, got {acc}"
            )
        if not (math.isfinite(steer) and abs(steer) <= MAX_STEERING):
            raise ConfigError(
                f"{where}: steering must be in [-{MAX_STEERING:.4f}, {MAX_STEERING:.4f}] rad, got {steer}"
            )
        return Control(acc, steer)
    if isinstance(entry, bool):
        raise ConfigError(
            f"{where}: expected a meta-action or an [acceleration, steering] pair, got {entry!r}"
        )
    try:
        return Meta(Action.parse(entry))
    except ValueError:
        raise ConfigError(
            f"{where}: expected a meta-action (0-4 or LANE_LEFT, IDLE, LANE_RIGHT, FASTER, "
            f"SLOWER) or an [acceleration, steering] pair, got {entry!r}"
        ) from None


def command_to_entry(command: Meta | Control) -> int | list[float]:
    """The replay-file form of a command (inverse of `parse_replay_entry`)."""
    if isinstance(command, Meta):
        return int(command.action)
    return [float(command.acceleration), float(command.steering)]
