"""The ego's image observations: risk-attention or scene-only frames, with a frame stack."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from marl_ribppo.observations.raster import FrameStack, RasterConfig, image_shape, rasterize
from marl_ribppo.risk import RiskParams
from marl_ribppo.state import TrafficState


class ImageObservation:
    """The ego's top-down image (risk-attention or scene-only), with an optional frame stack.

    Frames come from `marl_ribppo.observations.raster.rasterize` (float32 in [0, 1], shape (C, H, W));
    with ``frame_stack = k`` the observation is the last k frames, oldest first, shape
    (k * C, H, W), filled with copies of the first frame after a reset.
    """

    def __init__(
        self, raster: RasterConfig, risk: RiskParams, lane_count: int, lane_width: float
    ) -> None:
        self.raster = raster
        self.risk = risk
        self.shape = image_shape(raster, lane_count, lane_width)
        self._stack = FrameStack(raster.frame_stack)

    def space(self) -> spaces.Box:
        return spaces.Box(low=0.0, high=1.0, shape=self.shape, dtype=np.float32)

    def frame(self, state: TrafficState, kept: NDArray[np.int64] | None = None) -> np.ndarray:
        """One frame of ``state`` (``kept``: the selection's HDVs, when the caller has them)."""
        return rasterize(state, self.raster, self.risk, kept=kept)

    def reset(self, state: TrafficState, kept: NDArray[np.int64] | None = None) -> np.ndarray:
        return self._stack.reset(self.frame(state, kept))

    def push(self, state: TrafficState, kept: NDArray[np.int64] | None = None) -> np.ndarray:
        return self._stack.push(self.frame(state, kept))
