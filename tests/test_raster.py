"""Tests of the top-down rasteriser (`marl_ribppo.observations.raster`)."""

from __future__ import annotations

import numpy as np
import pytest

from marl_ribppo.observations.raster import (
    CHANNELS,
    MARKING_VALUE,
    ROAD_VALUE,
    FrameStack,
    RasterConfig,
    image_shape,
    pixel_centers,
    rasterize,
)
from marl_ribppo.risk import RiskParams, risk_map
from marl_ribppo.state import TrafficState

ROAD, EGO, HDV, RISK = range(4)


def _pair(**hdv: float) -> TrafficState:
    """Ego at x = 100 in lane 1 (y = 4) and one HDV (default: 20 m ahead in lane 0)."""
    h = {"x": 120.0, "y": 0.0, "heading": 0.0, "length": 5.0, "width": 2.0} | hdv
    return TrafficState(
        x=[100.0, h["x"]],
        y=[4.0, h["y"]],
        vx=[25.0, 23.0],
        heading=[0.0, h["heading"]],
        length=[5.0, h["length"]],
        width=[2.0, h["width"]],
    )


def _six_hdvs() -> TrafficState:
    return TrafficState(
        x=[100.0, 115.0, 88.0, 108.0, 92.0, 130.0, 97.0],
        y=[4.0, 4.0, 4.0, 0.0, 0.0, 8.3, 8.0],
        vx=[25.0, 24.0, 26.0, 27.0, 23.0, 22.0, 25.0],
        heading=[0.0, 0.0, 0.02, 0.0, -0.05, 0.1, 0.0],
    )


def test_default_shape() -> None:
    cfg = RasterConfig()
    # 90 m / 1 m columns; (3 * 4 m + 2 * 2 m) / 0.5 m rows.
    assert image_shape(cfg, 3, 4.0) == (4, 32, 90)
    assert cfg.ego_column == 30
    stacked = RasterConfig(frame_stack=3, channels=("ego", "risk"))
    assert image_shape(stacked, 3, 4.0) == (6, 32, 90)
    assert image_shape(stacked, 3, 4.0, stacked=False) == (2, 32, 90)
    assert rasterize(_pair(), stacked).shape == (2, 32, 90)


def test_pixel_centres() -> None:
    xs, ys = pixel_centers(_pair(), RasterConfig())
    assert xs[30] == 100.0 and xs[0] == 70.0 and xs[-1] == 159.0
    assert ys[0] == -3.75 and ys[-1] == 11.75  # top edge at -2 m (lane 0's edge) - 2 m


def test_hdv_block_by_hand() -> None:
    """HDV at x = 120 (column 30 + 20 = 50), y = 0: 5 m long -> centres x in [117.5, 122.5],
    columns 48..52; 2 m wide -> centres y = -3.75 + 0.5 j in [-1, 1], rows 6..9."""
    img = rasterize(_pair())
    expected = np.zeros((32, 90), dtype=np.float32)
    expected[6:10, 48:53] = 1.0
    assert np.array_equal(img[HDV], expected)
    assert not img[EGO][6:10, 48:53].any()


def test_ego_is_centred_on_its_column() -> None:
    """Ego at y = 4: rows with -3.75 + 0.5 j in [3, 5] are 14..17; columns 28..32."""
    img = rasterize(_pair())
    expected = np.zeros((32, 90), dtype=np.float32)
    expected[14:18, 28:33] = 1.0
    assert np.array_equal(img[EGO], expected)
    cols = np.flatnonzero(img[EGO].any(axis=0))
    assert cols.mean() == RasterConfig().ego_column
    assert not img[HDV][14:18, 28:33].any()


def test_road_channel() -> None:
    """Markings at y = -2, 2, 6, 10 m fall in rows floor((y + 4) / 0.5) = 4, 12, 20, 28;
    road pixels (centres in [-2, 10]) are rows 4..27; rows 0..3 and 29..31 are shoulder."""
    road = rasterize(_pair())[ROAD]
    assert np.all(road == road[:, :1])  # straight road: every column alike
    column = road[:, 0]
    expected = np.zeros(32, dtype=np.float32)
    expected[4:28] = ROAD_VALUE
    expected[[4, 12, 20, 28]] = MARKING_VALUE
    assert np.array_equal(column, expected)


def test_risk_channel_is_scaled_risk_map() -> None:
    state = _six_hdvs()
    params = RiskParams(w_d=2.0)
    cfg = RasterConfig(risk_scale=1.5)
    xs, ys = pixel_centers(state, cfg)
    expected = np.clip(risk_map(state, xs, ys, params) / 1.5, 0.0, 1.0).astype(np.float32)
    got = rasterize(state, cfg, params)[RISK]
    assert np.array_equal(got, expected)
    assert got.max() > 0.0


def test_values_dtype_and_determinism() -> None:
    state = _six_hdvs()
    a = rasterize(state)
    b = rasterize(state)
    assert a.dtype == np.float32
    assert a.min() >= 0.0 and a.max() <= 1.0
    assert a.tobytes() == b.tobytes()
    tiny_scale = rasterize(state, RasterConfig(risk_scale=1e-3))
    assert tiny_scale[RISK].max() == 1.0  # clipped, never above 1


def test_channel_subset_and_order() -> None:
    state = _six_hdvs()
    full = rasterize(state)
    sub = rasterize(state, RasterConfig(channels=("risk", "ego")))
    assert np.array_equal(sub[0], full[RISK]) and np.array_equal(sub[1], full[EGO])


def test_rotated_vehicle_covers_a_different_set_of_similar_size() -> None:
    """A 10 m x 4 m HDV placed so no pixel centre lies on its edge covers 10 x 8 = 80 pixels
    (1 m x 0.5 m each) unrotated; rotated it covers about area / pixel area = 80 as well."""
    base = dict(x=120.3, y=4.1, length=10.0, width=4.0)
    flat = rasterize(_pair(**base))[HDV]
    assert flat.sum() == 80.0
    for heading in (0.4, -0.9, np.pi / 2):
        turned = rasterize(_pair(**base, heading=heading))[HDV]
        assert not np.array_equal(turned, flat)
        assert abs(turned.sum() - 80.0) <= 0.15 * 80.0
    # A quarter turn swaps the extents: 4 columns by 20 rows (x in [118.3, 122.3] holds
    # centres 119..122, columns 49..52; y in [-0.9, 9.1] holds centres -3.75 + 0.5 j for
    # rows 6..25).
    quarter = rasterize(_pair(**base, heading=np.pi / 2))[HDV]
    rows = np.flatnonzero(quarter.any(axis=1))
    cols = np.flatnonzero(quarter.any(axis=0))
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (6, 25, 49, 52)
    assert quarter.sum() == 80.0


def test_vehicle_partly_out_of_view_is_clipped() -> None:
    img = rasterize(_pair(x=160.5))  # centre 60.5 m ahead: columns 88..89 remain
    assert np.flatnonzero(img[HDV].any(axis=0)).tolist() == [88, 89]
    assert not rasterize(_pair(x=400.0))[HDV].any()


def test_frame_stack_reset_and_push() -> None:
    f0 = rasterize(_pair())
    f1 = rasterize(_pair(x=121.0))
    f2 = rasterize(_pair(x=122.0))
    stack = FrameStack(3)
    obs = stack.reset(f0)
    c = f0.shape[0]
    assert obs.shape == (3 * c, 32, 90) and obs.dtype == np.float32
    for k in range(3):
        assert np.array_equal(obs[k * c : (k + 1) * c], f0)
    obs = stack.push(f1)
    assert np.array_equal(obs[: 2 * c], np.concatenate([f0, f0]))
    assert np.array_equal(obs[2 * c :], f1)
    obs = stack.push(f2)
    assert np.array_equal(obs, np.concatenate([f0, f1, f2]))
    obs[:] = 0.0  # a copy: the stack is unchanged
    assert np.array_equal(stack.observation(), np.concatenate([f0, f1, f2]))
    assert np.array_equal(FrameStack(1).reset(f0), f0)


def test_frame_stack_errors() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        FrameStack(2).push(np.zeros((1, 2, 2)))
    stack = FrameStack(2)
    stack.reset(np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="shape"):
        stack.push(np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="size"):
        FrameStack(0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"ahead": 0.0}, r"RasterConfig\.ahead: must be in \(0.0, 1000.0\] m, got 0.0"),
        ({"behind": -1.0}, r"RasterConfig\.behind: must be in \[0.0, 1000.0\] m, got -1.0"),
        ({"lateral_margin": float("nan")}, r"RasterConfig\.lateral_margin"),
        ({"res_x": 0.0}, r"RasterConfig\.res_x: must be in \(0.0, 100.0\] m, got 0.0"),
        ({"res_y": -0.5}, r"RasterConfig\.res_y"),
        ({"risk_scale": 0.0}, r"RasterConfig\.risk_scale"),
        ({"res_x": 0.7}, r"RasterConfig\.ahead: .* whole number of pixels"),
        ({"channels": ()}, r"RasterConfig\.channels: must be a non-empty subset"),
        ({"channels": ("road", "lidar")}, r"RasterConfig\.channels"),
        ({"channels": ("ego", "ego")}, r"repeated"),
        ({"frame_stack": 0}, r"RasterConfig\.frame_stack: must be in \[1, 16\], got 0"),
        ({"frame_stack": 2.0}, r"RasterConfig\.frame_stack"),
    ],
)
def test_config_validation(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RasterConfig(**changes)  # type: ignore[arg-type]


def test_config_defaults() -> None:
    cfg = RasterConfig()
    assert cfg.channels == CHANNELS
    assert cfg.risk_scale == RiskParams().peak
    assert RasterConfig(channels=["hdv"]).channels == ("hdv",)  # type: ignore[arg-type]
