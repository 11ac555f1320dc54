"""Observations in numpy, built from a `TrafficState` (no simulator import).

- `kinematics`: `ObservationConfig` (the scenario's ``[observation]`` table) and
  `KinematicsObservation`, the flat vector of any agent;
- `raster`: `RasterConfig` (the ``[image]`` table) and `rasterize`, the ego-centred
  top-down risk-attention image of Section IV.A;
- `image`: `ImageObservation`, frames with their frame stack.
"""

from __future__ import annotations

from marl_ribppo.observations.image import ImageObservation
from marl_ribppo.observations.kinematics import FEATURES, KinematicsObservation, ObservationConfig
from marl_ribppo.observations.raster import (
    CHANNELS,
    MAX_FRAME_STACK,
    FrameStack,
    RasterConfig,
    image_shape,
    rasterize,
)

__all__ = [
    "CHANNELS",
    "FEATURES",
    "MAX_FRAME_STACK",
    "FrameStack",
    "ImageObservation",
    "KinematicsObservation",
    "ObservationConfig",
    "RasterConfig",
    "image_shape",
    "rasterize",
]
