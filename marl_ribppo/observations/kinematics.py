"""The kinematics observation: a flat float32 vector per agent, in numpy.

For the observing vehicle (row r) and its K nearest other vehicles within the perception
range (Euclidean distance between centres; ties broken by row), one row of six features
each, flattened to a vector of length ``(K + 1) * 6``::

    self row:  [1, y / road_width, vx / v_scale, vy / v_scale, heading / pi, lane / (lanes - 1)]
    other row: [presence, dx / x_scale, dy / road_width, dvx / v_scale, dvy / v_scale, dlane / (lanes - 1)]

Offsets are *other minus self* (highway-env's Kinematics convention; note that the risk
field uses the opposite, self minus other). Every feature is clipped to [-1, 1]; missing
vehicles are all-zero rows (presence 0). Crashed vehicles stay observable obstacles.
The flat layout keeps RLlib and other consumers that reject 2-D Box spaces working.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from marl_ribppo.config import check_bounds, param
from marl_ribppo.state import TrafficBatch, TrafficState
from marl_ribppo.vehicle import MAX_SPEED

FEATURES = ("presence", "x", "y", "vx", "vy", "lane")


@dataclass(frozen=True)
class ObservationConfig:
    """Kinematics observation (a flat float32 vector per agent)."""

    vehicles_count: int = param(5, lo=1, hi=50)
    """K: how many nearest other vehicles each agent observes."""
    perception_range: float = param(150.0, lo=1.0, unit="m")
    """Vehicles farther than this (Euclidean) are not observed [m]."""
    x_scale: float = param(100.0, lo=1.0, lo_open=True, unit="m")
    """Normalisation of longitudinal offsets [m]."""
    v_scale: float = param(MAX_SPEED, lo=1.0, unit="m/s")
    """Normalisation of speeds [m/s]."""
    hdv: str = param("kinematics", choices=("kinematics",))
    """Observation of HDV agents."""

    def __post_init__(self) -> None:
        check_bounds(self, "observation")


class KinematicsObservation:
    """Builds the kinematics vector of any row of a `TrafficState`."""

    def __init__(self, config: ObservationConfig, lane_count: int, lane_width: float) -> None:
        self.config = config
        self.k = config.vehicles_count
        self.road_width = lane_count * lane_width
        self.lane_norm = float(max(lane_count - 1, 1))
        self.shape = ((self.k + 1) * len(FEATURES),)

    def space(self) -> spaces.Box:
        return spaces.Box(low=-1.0, high=1.0, shape=self.shape, dtype=np.float32)

    def observe(self, state: TrafficState, row: int) -> np.ndarray:
        c = self.config
        out = np.zeros((self.k + 1, len(FEATURES)), dtype=np.float64)
        out[0] = (
            1.0,
            state.y[row] / self.road_width,
            state.vx[row] / c.v_scale,
            state.vy[row] / c.v_scale,
            state.heading[row] / np.pi,
            state.lane[row] / self.lane_norm,
        )
        dx = state.x - state.x[row]
        dy = state.y - state.y[row]
        dist = np.hypot(dx, dy)
        dist[row] = np.inf
        visible = np.flatnonzero(dist <= c.perception_range)
        if visible.size:
            order = visible[np.argsort(dist[visible], kind="stable")][: self.k]
            m = order.size
            out[1 : m + 1, 0] = 1.0
            out[1 : m + 1, 1] = dx[order] / c.x_scale
            out[1 : m + 1, 2] = dy[order] / self.road_width
            out[1 : m + 1, 3] = (state.vx[order] - state.vx[row]) / c.v_scale
            out[1 : m + 1, 4] = (state.vy[order] - state.vy[row]) / c.v_scale
            out[1 : m + 1, 5] = (state.lane[order] - state.lane[row]) / self.lane_norm
        np.clip(out, -1.0, 1.0, out=out)
        return out.reshape(-1).astype(np.float32)

    def observe_batch(self, batch: TrafficBatch, row: int = 0) -> np.ndarray:
        """`observe` of vehicle ``row`` in every scene of ``batch`` at once, shape (B, D).

        The same features by the same elementwise operations, and the same order (a
        stable sort of the visible vehicles by distance), so row ``b`` is the vector
        `observe` gives for scene ``b`` alone (tests/test_batch_components.py checks it bit for bit).
        """
        c = self.config
        n_scenes, n = batch.x.shape
        out = np.zeros((n_scenes, self.k + 1, len(FEATURES)), dtype=np.float64)
        out[:, 0, 0] = 1.0
        out[:, 0, 1] = batch.y[:, row] / self.road_width
        out[:, 0, 2] = batch.vx[:, row] / c.v_scale
        out[:, 0, 3] = batch.vy[:, row] / c.v_scale
        out[:, 0, 4] = batch.heading[:, row] / np.pi
        out[:, 0, 5] = batch.lane[:, row] / self.lane_norm
        dx = batch.x - batch.x[:, row : row + 1]
        dy = batch.y - batch.y[:, row : row + 1]
        dist = np.hypot(dx, dy)
        dist[:, row] = np.inf
        visible = dist <= c.perception_range
        m = min(self.k, n)
        order = np.argsort(np.where(visible, dist, np.inf), axis=1, kind="stable")[:, :m]
        shown = np.arange(m) < np.minimum(visible.sum(axis=1), self.k)[:, None]

        def rows_of(values: np.ndarray) -> np.ndarray:
            return np.take_along_axis(values, order, axis=1)

        features = (
            np.ones((n_scenes, m)),
            rows_of(dx) / c.x_scale,
            rows_of(dy) / self.road_width,
            (rows_of(batch.vx) - batch.vx[:, row : row + 1]) / c.v_scale,
            (rows_of(batch.vy) - batch.vy[:, row : row + 1]) / c.v_scale,
            (rows_of(batch.lane) - batch.lane[:, row : row + 1]) / self.lane_norm,
        )
        for index, value in enumerate(features):
            out[:, 1 : m + 1, index] = np.where(shown, value, 0.0)
        np.clip(out, -1.0, 1.0, out=out)
        return out.reshape(n_scenes, -1).astype(np.float32)
