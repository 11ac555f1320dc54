"""Top-down frames of the road with highway-env's pygame graphics, headless by default.

``rgb_array`` draws on an offscreen surface (no display needed; do not set
``SDL_VIDEODRIVER=dummy``, which blanks highway-env's frames). ``human`` opens a window when
a display exists and otherwise falls back to drawing offscreen, with one warning.

A `HighwayBackend` is drawn from its own road and vehicles. Any other backend (the numpy
simulator, `marl_ribppo.sim.NumpyBackend`) is drawn from its `TrafficState`: the road is
rebuilt from its geometry and each row becomes a stand-in vehicle (position, heading, size
and the colour of its role) that highway-env's graphics draw exactly as they draw the
simulated ones, so both simulators give the same frames for the same states.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np


def _runtime_dir() -> None:
    """Give SDL a private runtime directory where the machine has none.

    On a headless machine without ``XDG_RUNTIME_DIR`` SDL prints "XDG_RUNTIME_DIR is
    invalid or not set" on every drawing session; a user-owned 0700 directory under the
    temporary folder is what the variable is for.
    """
    current = os.environ.get("XDG_RUNTIME_DIR")
    if current and os.path.isdir(current) and os.access(current, os.W_OK):
        return
    path = Path(tempfile.gettempdir()) / f"marl-ribppo-runtime-{os.getuid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    os.environ["XDG_RUNTIME_DIR"] = str(path)


os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
_runtime_dir()

import pygame  # noqa: E402 (after the runtime directory is set)
from highway_env.road.graphics import RoadGraphics, WorldSurface  # noqa: E402
from highway_env.road.road import Road  # noqa: E402
from highway_env.vehicle.graphics import VehicleGraphics  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from marl_ribppo.env.backend import ROLE_COLORS, WRECK_COLOR  # noqa: E402
from marl_ribppo.env.highway import HighwayBackend, road_network  # noqa: E402
from marl_ribppo.sim import NumpyBackend  # noqa: E402
from marl_ribppo.state import TrafficState  # noqa: E402


class StandIn(Vehicle):
    """A vehicle drawn from one row of a `TrafficState`; it is never simulated.

    A subclass, so that highway-env draws it as it draws the env's own vehicles (no tyres:
    those are drawn for plain ``Vehicle`` objects only)."""

    def __init__(self, state: TrafficState, row: int, color: tuple[int, int, int]) -> None:
        super().__init__(None, [float(state.x[row]), float(state.y[row])])
        self.heading = float(state.heading[row])
        self.speed = float(np.hypot(state.vx[row], state.vy[row]))
        self.LENGTH = float(state.length[row])
        self.WIDTH = float(state.width[row])
        self.crashed = bool(state.crashed[row])
        self.color = color


class Renderer:
    """Draws the backend's road centred on the ego."""

    def __init__(
        self, mode: str, width: int = 600, height: int = 150, scaling: float = 5.5
    ) -> None:
        self.mode = mode
        self.size = (width, height)
        pygame.init()
        self.window: pygame.Surface | None = None
        if mode == "human":
            try:
                self.window = pygame.display.set_mode(self.size)
                pygame.display.set_caption("marl-ribppo")
            except pygame.error as exc:
                warnings.warn(
                    f"render_mode='human' has no display ({exc}); drawing offscreen instead",
                    RuntimeWarning,
                    stacklevel=3,
                )
        self.surface = WorldSurface(self.size, 0, pygame.Surface(self.size))
        self.surface.scaling = scaling
        self.surface.centering_position = [0.3, 0.5]
        self._road: tuple[tuple[float, ...], Road] | None = None

    def draw(self, backend: HighwayBackend | NumpyBackend) -> np.ndarray:
        if isinstance(backend, HighwayBackend):
            road = backend.road
            ego_x = float(backend.vehicles[0].position[0])
            vehicles: list[Vehicle] = list(road.vehicles)
        else:
            state = backend.traffic_state()
            road = self._road_of(backend)
            ego_x = float(state.x[0])
            vehicles = [
                StandIn(state, row, ROLE_COLORS[role]) for row, role in enumerate(backend.roles)
            ]
        centre = np.array([ego_x, 0.5 * (backend.lane_count - 1) * backend.lane_width])
        self.surface.move_display_window_to(centre)
        RoadGraphics.display(road, self.surface)
        for vehicle in vehicles:  # RoadGraphics.display_traffic without the history
            if vehicle.crashed:
                # highway-env reads a vehicle's own colour before its crashed flag, so the
                # role colour would hide a wreck; a crash lasts, so its colour can stay.
                vehicle.color = WRECK_COLOR
            VehicleGraphics.display(vehicle, self.surface, offscreen=True)
        if self.window is not None:
            self.window.blit(self.surface, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
        return np.ascontiguousarray(np.moveaxis(pygame.surfarray.array3d(self.surface), 0, 1))

    def _road_of(self, backend: NumpyBackend) -> Road:
        """A highway-env road of the backend's geometry (built once per geometry)."""
        sim = backend.sim
        key = (sim.lane_count, sim.lane_width, sim.road_length, sim.speed_limit)
        if self._road is None or self._road[0] != key:
            network = road_network(sim.lane_count, sim.lane_width, sim.road_length, sim.speed_limit)
            self._road = (key, Road(network=network, np_random=np.random.RandomState(0)))
        return self._road[1]

    def close(self) -> None:
        if self.window is not None:
            pygame.display.quit()
            self.window = None
