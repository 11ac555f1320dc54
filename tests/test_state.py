"""TrafficState: defaults, derived lanes, validation, immutability."""

import numpy as np
import pytest

from marl_ribppo import TrafficState


def test_defaults_from_required_fields():
    s = TrafficState(x=[0.0, 10.0], y=[4.0, 0.2], vx=[25.0, 20.0])
    assert s.n_vehicles == 2 and s.n_hdvs == 1
    np.testing.assert_array_equal(s.vy, [0.0, 0.0])
    np.testing.assert_array_equal(s.heading, [0.0, 0.0])
    np.testing.assert_array_equal(s.length, [5.0, 5.0])
    np.testing.assert_array_equal(s.width, [2.0, 2.0])
    np.testing.assert_array_equal(s.ax, [0.0, 0.0])
    np.testing.assert_array_equal(s.crashed, [False, False])
    np.testing.assert_array_equal(s.lane, [1, 0])
    assert (s.lane_count, s.lane_width, s.time) == (3, 4.0, 0.0)


def test_lane_is_nearest_centre_and_clipped_to_road():
    s = TrafficState(x=[0, 0, 0, 0], y=[1.9, 2.1, -3.0, 20.0], vx=[1, 1, 1, 1], lane_width=4.0)
    np.testing.assert_array_equal(s.lane, [0, 1, 0, 2])
    np.testing.assert_array_equal(s.lane_center([0, 2]), [0.0, 8.0])


def test_scalars_broadcast_and_explicit_lane_kept():
    s = TrafficState(x=[0, 5, 9], y=[0, 4, 8], vx=20.0, length=4.5, lane=[2, 2, 2])
    np.testing.assert_array_equal(s.vx, [20.0, 20.0, 20.0])
    np.testing.assert_array_equal(s.length, [4.5, 4.5, 4.5])
    np.testing.assert_array_equal(s.lane, [2, 2, 2])


def test_arrays_are_copied_and_read_only():
    x = np.array([0.0, 1.0])
    s = TrafficState(x=x, y=[0, 0], vx=[1, 1])
    x[0] = 99.0
    assert s.x[0] == 0.0
    with pytest.raises(ValueError):
        s.x[0] = 5.0
    with pytest.raises(AttributeError):
        s.time = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"x": [0, 1], "y": [0, 0, 0], "vx": [1, 1]}, "TrafficState.y has 3 entries"),
        ({"x": [0, np.nan], "y": [0, 0], "vx": [1, 1]}, "NaN"),
        ({"x": [], "y": [], "vx": []}, "at least one vehicle"),
        ({"x": [0], "y": [0], "vx": [1], "lane_count": 0}, "lane_count"),
        ({"x": [0], "y": [0], "vx": [1], "length": -1.0}, "length"),
    ],
)
def test_invalid_states_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrafficState(**kwargs)


def test_replace_rederives_lane_and_as_array_layout():
    s = TrafficState(x=[0, 10], y=[4, 4], vx=[20, 20], crashed=[False, True], time=1.5)
    moved = s.replace(y=np.array([0.0, 8.0]))
    np.testing.assert_array_equal(moved.lane, [0, 2])
    assert moved.time == 1.5
    arr = s.as_array()
    assert arr.shape == (2, 10)
    np.testing.assert_array_equal(arr[:, 0], [0, 10])
    np.testing.assert_array_equal(arr[:, 8], [1, 1])
    np.testing.assert_array_equal(arr[:, 9], [0, 1])


def test_states_are_not_comparable_by_value():
    """eq=False: identity comparison (numpy arrays make value equality ambiguous)."""
    a = TrafficState(x=[0], y=[0], vx=[1])
    b = TrafficState(x=[0], y=[0], vx=[1])
    assert a != b and a == a
    assert isinstance(hash(a), int)


def test_a_trusted_state_is_the_state_the_constructor_builds() -> None:
    rng = np.random.default_rng(0)
    fields = {
        "x": rng.uniform(0, 200, 6),
        "y": rng.uniform(-1, 9, 6),
        "vx": rng.uniform(0, 30, 6),
        "vy": rng.uniform(-1, 1, 6),
        "heading": rng.uniform(-0.2, 0.2, 6),
        "length": np.full(6, 5.0),
        "width": np.full(6, 2.0),
        "ax": rng.uniform(-3, 3, 6),
        "crashed": rng.random(6) < 0.3,
    }
    checked = TrafficState(**fields, lane_count=3, lane_width=4.0, time=1.5)
    trusted = TrafficState.trusted(**fields, lane_count=3, lane_width=4.0, time=1.5)
    for name in (*fields, "lane"):
        a, b = getattr(checked, name), getattr(trusted, name)
        assert a.dtype == b.dtype and np.array_equal(a, b) and not b.flags.writeable, name
    assert (trusted.lane_count, trusted.lane_width, trusted.time) == (3, 4.0, 1.5)
    fields["x"][0] = -1.0  # copies: the state does not follow its inputs
    assert trusted.x[0] == checked.x[0] != -1.0
