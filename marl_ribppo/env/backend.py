"""The simulator interface the environment talks to, and what it spawns.

The env (`marl_ribppo.env.parallel`) reaches the simulator only through a `Backend`:
reset to a list of `Spawn`\\ s, give each vehicle its `marl_ribppo.hdv.Command` for the
next policy step, advance a number of simulation frames, and read the `TrafficState` and
the two per-vehicle quantities a state does not hold (the speed along the heading, which
the MPC tracks, and the lane the lane controller is heading for). `HighwayBackend`
(`marl_ribppo.env.highway`) implements it on highway-env's models; a test checks that no
other module of the env reaches into a simulator's vehicles or road.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from marl_ribppo.hdv import Command, IDMParams
from marl_ribppo.state import TrafficState

ROLES = ("ego", "hdv", "agent")
"""What a spawned vehicle is: the ego, a scripted HDV, or an HDV agent."""
ROLE_COLORS = {
    "ego": (255, 160, 40),  # orange, as in the paper's figures
    "hdv": (70, 120, 230),
    "agent": (150, 90, 220),
}
"""Colours the renderer draws each role in."""
WRECK_COLOR = (255, 100, 100)
"""Colour of a crashed vehicle, whatever its role (highway-env's own red)."""


@dataclass(frozen=True)
class Spawn:
    """Initial state of one vehicle."""

    x: float
    """Longitudinal position [m]."""
    lane: int
    """Lane index (the vehicle starts on its centre line, heading along the road)."""
    speed: float
    """Initial speed [m/s]."""
    idm: IDMParams
    """Driver model whenever the vehicle follows IDM/MOBIL."""
    role: str = "hdv"
    """One of `ROLES`."""

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"Spawn.role must be one of {ROLES}, got {self.role!r}")


class Backend(Protocol):
    """A simulator of a straight multi-lane road (see the module docstring)."""

    def reset(self, spawns: Sequence[Spawn], seed: int) -> TrafficState:
        """Replace every vehicle by the spawns (row k is spawn k; row 0 the ego)."""
        ...

    def apply(self, commands: Sequence[Command | None]) -> None:
        """Each row's command for the coming policy step (None: keep the last one)."""
        ...

    def step_frames(self, frames: int) -> None:
        """Advance the simulation by ``frames`` simulation frames."""
        ...

    def traffic_state(self) -> TrafficState:
        """The current state of every vehicle."""
        ...

    def speed(self, row: int) -> float:
        """Speed [m/s] of the vehicle in ``row`` along its heading."""
        ...

    def target_lane(self, row: int) -> int:
        """The lane the vehicle in ``row`` is heading for."""
        ...
