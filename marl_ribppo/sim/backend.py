"""`NumpyBackend`: one scene of `marl_ribppo.sim.batch.BatchSim` behind the `Backend` interface.

A drop-in for `marl_ribppo.env.highway.HighwayBackend` (same constructor, same methods, the
same trajectories; see `marl_ribppo.sim`) that holds no highway-env objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from marl_ribppo.hdv import Command
from marl_ribppo.sim.batch import BatchSim
from marl_ribppo.state import TrafficState

if TYPE_CHECKING:
    from marl_ribppo.env.backend import Spawn


class NumpyBackend:
    """A straight multi-lane highway simulated in numpy (a `Backend`, B = 1 `BatchSim`).

    Row 0 of `traffic_state` is the first spawned vehicle (the ego); rows keep the spawn
    order for the whole episode.
    """

    def __init__(
        self,
        lane_count: int,
        lane_width: float,
        length: float,
        speed_limit: float,
        simulation_frequency: int,
    ) -> None:
        self.lane_count = lane_count
        self.lane_width = lane_width
        self.frame_dt = 1.0 / simulation_frequency
        self.sim = BatchSim(lane_count, lane_width, length, speed_limit, simulation_frequency)
        self.roles: tuple[str, ...] = ()
        """Each row's `Spawn.role` (the renderer colours vehicles by it)."""

    def reset(self, spawns: Sequence[Spawn], seed: int) -> TrafficState:
        """Replace every vehicle with the given spawns; the first is the ego."""
        self.sim.reset([spawns], [seed])
        self.roles = tuple(spawn.role for spawn in spawns)
        return self.traffic_state()

    def apply(self, commands: Sequence[Command | None]) -> None:
        """Give each vehicle (by row) its command for the coming policy step (None: keep)."""
        self.sim.apply([commands])

    def step_frames(self, frames: int) -> None:
        """Advance the simulation by ``frames`` frames of ``frame_dt`` seconds."""
        self.sim.step_frames(frames)

    def speed(self, row: int) -> float:
        """Speed [m/s] of the vehicle in ``row`` along its heading (the MPC's input)."""
        return self.sim.speed(0, row)

    def target_lane(self, row: int) -> int:
        """The lane the vehicle's lane controller is heading for."""
        return self.sim.target_lane(0, row)

    @property
    def frames(self) -> int:
        """Frames simulated since reset."""
        return self.sim.frames

    @property
    def time(self) -> float:
        """Simulated time since reset [s] (frames times the frame period, no drift)."""
        return self.sim.time

    def traffic_state(self) -> TrafficState:
        """The current state of every vehicle."""
        return self.sim.traffic_state(0)


class SceneBackend:
    """Scene ``b`` of a `BatchSim` shared by several envs, behind the `Backend` interface.

    Reset, commands and reading go to the scene alone; the frames are stepped for every
    scene at once by whoever owns the batch (`marl_ribppo.env.vector.BatchedVectorEnv`),
    between each env's `HighwayParallelEnv.step_begin` and ``step_end``. Asking one scene
    to step alone is an error, since the others would be left behind.
    """

    def __init__(self, sim: BatchSim, b: int) -> None:
        self.sim = sim
        self.b = b
        self.lane_count = sim.lane_count
        self.lane_width = sim.lane_width
        self.frame_dt = sim.frame_dt
        self.roles: tuple[str, ...] = ()

    def reset(self, spawns: Sequence[Spawn], seed: int) -> TrafficState:
        """Replace the scene's vehicles with the given spawns; the first is the ego."""
        self.sim.reset_scene(self.b, spawns, seed)
        self.roles = tuple(spawn.role for spawn in spawns)
        return self.traffic_state()

    def apply(self, commands: Sequence[Command | None]) -> None:
        """Give each vehicle (by row) its command for the coming policy step (None: keep)."""
        self.sim.apply_scene(self.b, commands)

    def step_frames(self, frames: int) -> None:
        raise RuntimeError(
            "this env's scene is one of a batch: step it through its BatchedVectorEnv"
        )

    def speed(self, row: int) -> float:
        """Speed [m/s] of the vehicle in ``row`` along its heading."""
        return self.sim.speed(self.b, row)

    def target_lane(self, row: int) -> int:
        """The lane the vehicle's lane controller is heading for."""
        return self.sim.target_lane(self.b, row)

    @property
    def frames(self) -> int:
        """Frames simulated in this scene since its reset."""
        return int(self.sim.scene_frames[self.b])

    @property
    def time(self) -> float:
        """Simulated time since the scene's reset [s]."""
        return self.frames * self.frame_dt

    def traffic_state(self) -> TrafficState:
        """The current state of the scene's vehicles."""
        return self.sim.traffic_state(self.b)
