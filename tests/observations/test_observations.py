"""Kinematics observations against hand-computed values."""

import numpy as np
import pytest

from marl_ribppo import TrafficState
from marl_ribppo.observations import KinematicsObservation
from marl_ribppo.scenario import ObservationConfig


def test_rows_are_other_minus_self_normalised_and_sorted_by_distance():
    obs = KinematicsObservation(ObservationConfig(vehicles_count=3), lane_count=3, lane_width=4.0)
    s = TrafficState(
        x=[100.0, 150.0, 90.0, 500.0],
        y=[4.0, 4.0, 0.0, 4.0],
        vx=[20.0, 24.0, 16.0, 20.0],
    )
    o = obs.observe(s, 0).reshape(4, 6)
    # self: presence, y / 12, vx / 40, vy / 40, heading / pi, lane / 2
    np.testing.assert_allclose(o[0], [1, 4 / 12, 0.5, 0, 0, 0.5], rtol=1e-6)
    # nearest first: row 2 (distance ~10.8 m), then row 1 (50 m); row 3 beyond 150 m range
    np.testing.assert_allclose(o[1], [1, -10 / 100, -4 / 12, -4 / 40, 0, -1 / 2], rtol=1e-6)
    np.testing.assert_allclose(o[2], [1, 50 / 100, 0, 4 / 40, 0, 0], rtol=1e-6)
    np.testing.assert_array_equal(o[3], np.zeros(6))
    assert obs.space().shape == (24,) and obs.space().contains(obs.observe(s, 0))


def test_observer_row_sees_the_ego_and_values_are_clipped():
    obs = KinematicsObservation(ObservationConfig(vehicles_count=1, x_scale=10.0), 3, 4.0)
    s = TrafficState(x=[0.0, 30.0], y=[4.0, 4.0], vx=[20.0, 20.0])
    o = obs.observe(s, 1).reshape(2, 6)
    assert o[1, 1] == pytest.approx(-1.0)  # -30 / 10 clipped to -1
    assert o.dtype == np.float32
