"""Top-down frames of the road with highway-env's pygame graphics, headless by default.

``rgb_array`` draws on an offscreen surface (no display needed; do not set
``SDL_VIDEODRIVER=dummy``, which blanks highway-env's frames). ``human`` opens a window when
a display exists and otherwise falls back to drawing offscreen, with one warning.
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

from marl_ribppo.env.highway import HighwayBackend  # noqa: E402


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

    def draw(self, backend: HighwayBackend) -> np.ndarray:
        ego = backend.vehicles[0]
        centre = np.array([ego.position[0], 0.5 * (backend.lane_count - 1) * backend.lane_width])
        self.surface.move_display_window_to(centre)
        RoadGraphics.display(backend.road, self.surface)
        RoadGraphics.display_traffic(backend.road, self.surface, offscreen=True)
        if self.window is not None:
            self.window.blit(self.surface, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
        return np.ascontiguousarray(np.moveaxis(pygame.surfarray.array3d(self.surface), 0, 1))

    def close(self) -> None:
        if self.window is not None:
            pygame.display.quit()
            self.window = None
