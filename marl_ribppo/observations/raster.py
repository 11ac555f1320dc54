"""Ego-centred top-down raster of the road: the risk-attention image of Section IV.A.

The paper's decision network takes a picture of the traffic scene together with a picture
of the hybrid risk field (its "risk-attention states"). `rasterize` draws both in pure numpy
from a `TrafficState`, one float32 channel per name in `RasterConfig.channels`:

``road``
    0 off the road (shoulders), 0.5 on drivable road, 1.0 on the pixel rows that hold a
    lane marking or a road edge (markings are drawn solid; the road is straight, so every
    column is the same).
``ego``
    1 inside the ego's rotated rectangle (heading, length, width), else 0.
``hdv``
    1 inside any HDV's rotated rectangle (every HDV in view, kept by the selection rule or
    not, crashed or not), else 0.
``risk``
    The hybrid field of `marl_ribppo.risk.risk_map` at each pixel centre (the HDVs that
    the selection rule keeps, an AV at that pixel with the ego's speed), divided by
    `RasterConfig.risk_scale` and clipped to [0, 1].

Geometry. Rows are lateral: row 0 is the top, on the lane-0 (leftmost) side, and the image
covers the whole road plus `RasterConfig.lateral_margin` of shoulder on each side, so its
height depends only on the road. Columns are longitudinal, ``x`` growing to the right; the
image follows the ego: column ``ego_column = behind / res_x`` is centred on the ego's ``x``,
so pixel centres are ``x_ego + (i - ego_column) * res_x`` and
``-lane_width / 2 - lateral_margin + (j + 0.5) * res_y``. A pixel is "inside" a vehicle when
its centre is (boundary included), so the drawing is deterministic and exact for
axis-aligned vehicles.

With the defaults (60 m ahead, 30 m behind, 1 m x 0.5 m pixels, three 4 m lanes, 2 m
shoulders) the image is 4 x 32 x 90.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, check_bounds, param
from marl_ribppo.risk.fields import DEFAULT_RISK, RiskParams, risk_map
from marl_ribppo.selection import DEFAULT_SELECTION, SelectionParams
from marl_ribppo.state import TrafficState

Float32Array = NDArray[np.float32]
FloatArray = NDArray[np.float64]

CHANNELS = ("road", "ego", "hdv", "risk")
"""The channel names `RasterConfig.channels` may use, in the default order."""
ROAD_VALUE = 0.5
"""Road channel value on drivable road."""
MARKING_VALUE = 1.0
"""Road channel value on lane markings and road edges."""

MAX_FRAME_STACK = 16
"""Most frames an image observation may stack."""
_WHOLE = 1e-9  # tolerance when checking that a length is a whole number of pixels


def _whole_pixels(name: str, length: float, res: float, res_name: str) -> int:
    count = length / res
    if abs(count - round(count)) > _WHOLE * max(1.0, count):
        raise ConfigError(
            f"RasterConfig.{name}: ({length} m) must be a whole number of pixels of "
            f"{res_name} = {res} m; got {count:g} pixels"
        )
    return round(count)


@dataclass(frozen=True)
class RasterConfig:
    """Size, resolution and content of the top-down observation."""

    ahead: float = param(60.0, lo=0.0, lo_open=True, hi=1000.0, unit="m")
    """Road shown ahead of the ego's centre [m] (> 0, a whole number of res_x)."""
    behind: float = param(30.0, lo=0.0, hi=1000.0, unit="m")
    """Road shown behind the ego's centre [m] (>= 0, a whole number of res_x)."""
    lateral_margin: float = param(2.0, lo=0.0, hi=100.0, unit="m")
    """Shoulder shown beyond each outer road edge [m] (>= 0)."""
    res_x: float = param(1.0, lo=0.0, lo_open=True, hi=100.0, unit="m")
    """Longitudinal pixel size [m per column] (> 0)."""
    res_y: float = param(0.5, lo=0.0, lo_open=True, hi=100.0, unit="m")
    """Lateral pixel size [m per row] (> 0); 0.5 m gives 8 rows per 4 m lane."""
    channels: tuple[str, ...] = CHANNELS
    """Channels to draw, in order: a non-empty subset of "road", "ego", "hdv", "risk"."""
    frame_stack: int = param(1, lo=1, hi=MAX_FRAME_STACK)
    """Number of consecutive frames an observation stacks (>= 1), see `FrameStack`."""
    risk_scale: float = param(2.0, lo=0.0, lo_open=True, unit="risk")
    """Hybrid risk value drawn as 1.0 (> 0); the risk channel is clip(risk / risk_scale, 0, 1).

    The default is ``RiskParams().peak`` (w_s eps_obs + w_d eps_hdv with default
    parameters), the upper bound of one HDV's hybrid field: one vehicle never saturates
    the channel, only overlapping fields of several can. Change it with the risk weights.
    """

    def __post_init__(self) -> None:
        channels = (self.channels,) if isinstance(self.channels, str) else self.channels
        object.__setattr__(self, "channels", channels)
        check_bounds(self, "RasterConfig")
        _whole_pixels("ahead", self.ahead, self.res_x, "res_x")
        _whole_pixels("behind", self.behind, self.res_x, "res_x")
        unknown = [c for c in self.channels if c not in CHANNELS]
        if not self.channels or unknown:
            raise ConfigError(
                f"RasterConfig.channels: must be a non-empty subset of {CHANNELS}, "
                f"got {self.channels!r}"
            )
        if len(set(self.channels)) != len(self.channels):
            raise ConfigError(f"RasterConfig.channels: a name is repeated: {self.channels!r}")

    @property
    def ego_column(self) -> int:
        """Column whose centre is the ego's x: ``behind / res_x``."""
        return _whole_pixels("behind", self.behind, self.res_x, "res_x")

    @property
    def width_px(self) -> int:
        """Image width W in columns: ``(ahead + behind) / res_x``."""
        return self.ego_column + _whole_pixels("ahead", self.ahead, self.res_x, "res_x")

    def height_px(self, lane_count: int, lane_width: float) -> int:
        """Image height H in rows: road width plus both shoulders, rounded up to a row."""
        span = lane_count * lane_width + 2.0 * self.lateral_margin
        return max(1, math.ceil(span / self.res_y - _WHOLE))


DEFAULT_RASTER = RasterConfig()


def image_shape(
    config: RasterConfig, lane_count: int, lane_width: float, *, stacked: bool = True
) -> tuple[int, int, int]:
    """Shape of the observation: ``(frame_stack * C, H, W)``, or ``(C, H, W)`` of one
    `rasterize` frame when ``stacked`` is False."""
    channels = len(config.channels) * (config.frame_stack if stacked else 1)
    return channels, config.height_px(lane_count, lane_width), config.width_px


def _top_edge(config: RasterConfig, lane_width: float) -> float:
    """Lateral position [m] of the image's top edge."""
    return -0.5 * lane_width - config.lateral_margin


def pixel_centers(state: TrafficState, config: RasterConfig) -> tuple[FloatArray, FloatArray]:
    """Absolute road coordinates [m] of the pixel centres: ``(xs, ys)``, shapes (W,), (H,)."""
    cols = np.arange(config.width_px)
    rows = np.arange(config.height_px(state.lane_count, state.lane_width))
    xs = state.x[0] + (cols - config.ego_column) * config.res_x
    ys = _top_edge(config, state.lane_width) + (rows + 0.5) * config.res_y
    return xs.astype(np.float64), ys.astype(np.float64)


@functools.lru_cache(maxsize=64)
def _road_profile(config: RasterConfig, lane_count: int, lane_width: float) -> Float32Array:
    """Road channel of one column (the road is straight), shape (H,), read-only."""
    height = config.height_px(lane_count, lane_width)
    top = _top_edge(config, lane_width)
    centres = top + (np.arange(height) + 0.5) * config.res_y
    low, high = -0.5 * lane_width, (lane_count - 0.5) * lane_width
    profile = np.where((centres >= low) & (centres <= high), ROAD_VALUE, 0.0).astype(np.float32)
    # A marking at y_b goes in the row whose span [top_j, top_j + res_y) contains it.
    lines = (np.arange(lane_count + 1) - 0.5) * lane_width
    line_rows = np.floor((lines - top) / config.res_y + _WHOLE).astype(np.int64)
    profile[np.clip(line_rows, 0, height - 1)] = MARKING_VALUE
    profile.setflags(write=False)
    return profile


def _box_pixels(
    shape: tuple[int, int],
    rows_of: tuple[float, float],
    cols_of: tuple[float, float, int],
    state: TrafficState,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The pixels of a (H, W) image whose centre lies in a vehicle's rotated rectangle:
    ``(vehicle rows, pixel rows, pixel columns)``, every vehicle of ``state``.

    Vectorised over the vehicles: each gets a window of rows and columns around its
    centre, large enough for the largest half-diagonal, and the point-in-oriented-box test
    runs on the (n, rows, columns) block of windows at once. A pixel's test does not depend
    on the window, so the pixels of each vehicle are those a window of its own would give.
    """
    top, res_y = rows_of
    x_origin, res_x, ego_col = cols_of
    height, width = shape
    cx, cy = state.x, state.y
    half_len, half_wid = 0.5 * state.length, 0.5 * state.width
    reach = float(np.hypot(half_len, half_wid).max())
    # Rounding the centre to a pixel index moves it by at most half a pixel.
    m_col = math.ceil(reach / res_x + 0.5)
    m_row = math.ceil(reach / res_y + 0.5)
    col0 = np.rint((cx - x_origin) / res_x).astype(np.int64) + ego_col
    row0 = np.rint((cy - top) / res_y - 0.5).astype(np.int64)
    cols = col0[:, None] + np.arange(-m_col, m_col + 1)  # (n, wc)
    rows = row0[:, None] + np.arange(-m_row, m_row + 1)  # (n, wr)
    ex = x_origin + (cols - ego_col) * res_x - cx[:, None]  # same formula as pixel_centers
    ey = top + (rows + 0.5) * res_y - cy[:, None]
    cos = np.cos(state.heading)[:, None, None]
    sin = np.sin(state.heading)[:, None, None]
    ex3, ey3 = ex[:, None, :], ey[:, :, None]
    along = ex3 * cos + ey3 * sin  # coordinate along the heading
    across = ey3 * cos - ex3 * sin  # coordinate across it
    inside = (np.abs(along) <= half_len[:, None, None]) & (
        np.abs(across) <= half_wid[:, None, None]
    )
    inside &= ((cols >= 0) & (cols < width))[:, None, :]
    inside &= ((rows >= 0) & (rows < height))[:, :, None]
    k, a, b = np.nonzero(inside)
    return k, rows[k, a], cols[k, b]


def rasterize(
    state: TrafficState,
    config: RasterConfig = DEFAULT_RASTER,
    risk_params: RiskParams | None = None,
    selection: SelectionParams = DEFAULT_SELECTION,
    kept: NDArray[np.int64] | None = None,
) -> Float32Array:
    """One frame of the top-down observation, float32 in [0, 1], shape (C, H, W).

    Channels follow ``config.channels``; see the module docstring for what each holds.
    ``risk_params`` defaults to `RiskParams()`; ``selection`` picks the HDVs of the risk
    channel, unless ``kept`` gives them (`marl_ribppo.selection.select_surrounding`'s
    result, when the caller has it). Deterministic: the same state and config give the same bytes.
    """
    shape = image_shape(config, state.lane_count, state.lane_width, stacked=False)
    out = np.zeros(shape, dtype=np.float32)
    top = _top_edge(config, state.lane_width)
    cols_of = (float(state.x[0]), config.res_x, config.ego_column)
    boxes = None
    for index, name in enumerate(config.channels):
        if name == "road":
            out[index] = _road_profile(config, state.lane_count, state.lane_width)[:, None]
        elif name in ("ego", "hdv"):
            if boxes is None:  # one test of every vehicle serves both channels
                boxes = _box_pixels(shape[1:], (top, config.res_y), cols_of, state)
            vehicle, rows, cols = boxes
            mine = vehicle == 0 if name == "ego" else vehicle > 0
            out[index, rows[mine], cols[mine]] = 1.0
        else:  # "risk"
            xs, ys = pixel_centers(state, config)
            params = DEFAULT_RISK if risk_params is None else risk_params
            field = risk_map(state, xs, ys, params, selection, kept)
            np.clip(field / config.risk_scale, 0.0, 1.0, out=field)
            out[index] = field
    return out


class FrameStack:
    """The last ``size`` frames of one agent, stacked on the channel axis: (size * C, H, W).

    Oldest frame first. `reset` fills every slot with the first frame of an episode, so the
    stack has its full shape from the first step; `push` drops the oldest frame. The
    returned arrays are copies.
    """

    def __init__(self, size: int) -> None:
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise ValueError(f"FrameStack size must be an integer >= 1, got {size!r}")
        self.size = int(size)
        self._frames: Float32Array | None = None

    def reset(self, frame: NDArray[np.floating]) -> Float32Array:
        """Start an episode: every slot holds ``frame`` (shape (C, H, W))."""
        frame = np.asarray(frame, dtype=np.float32)
        if frame.ndim != 3:
            raise ValueError(f"FrameStack expects (C, H, W) frames, got shape {frame.shape}")
        self._frames = np.repeat(frame[None], self.size, axis=0)
        return self.observation()

    def push(self, frame: NDArray[np.floating]) -> Float32Array:
        """Add the newest frame, drop the oldest, and return the stack."""
        if self._frames is None:
            raise RuntimeError("FrameStack.push before reset: call reset(first_frame) first")
        frame = np.asarray(frame, dtype=np.float32)
        if frame.shape != self._frames.shape[1:]:
            raise ValueError(
                f"FrameStack got a frame of shape {frame.shape}, expected {self._frames.shape[1:]}"
            )
        self._frames[:-1] = self._frames[1:]
        self._frames[-1] = frame
        return self.observation()

    def observation(self) -> Float32Array:
        """The current stack, shape (size * C, H, W)."""
        if self._frames is None:
            raise RuntimeError("FrameStack.observation before reset: call reset(first_frame)")
        k, c, h, w = self._frames.shape
        return self._frames.reshape(k * c, h, w).copy()
