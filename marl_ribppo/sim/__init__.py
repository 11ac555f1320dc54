"""A pure-numpy simulator of the env's road (highway-env's models, without highway-env).

- `batch` `BatchSim`: B scenes of N vehicles stepped together, vectorised over scenes, with
  highway-env's kinematic bicycle model, lane and speed controllers, IDM, MOBIL and
  polygon collisions, evaluated in highway-env's order and floating-point operations
- `backend` `NumpyBackend`: one scene behind the `marl_ribppo.env.backend.Backend`
  interface, a drop-in for `marl_ribppo.env.highway.HighwayBackend`; `SceneBackend`: one
  scene of a batch shared by several envs (`marl_ribppo.env.vector`)

This package imports neither highway-env nor torch.
"""

from __future__ import annotations

from marl_ribppo.sim.backend import NumpyBackend, SceneBackend
from marl_ribppo.sim.batch import MODES, WRECK_DECELERATION, BatchSim, DriverArrays

__all__ = [
    "MODES",
    "WRECK_DECELERATION",
    "BatchSim",
    "DriverArrays",
    "NumpyBackend",
    "SceneBackend",
]
