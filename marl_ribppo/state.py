"""`TrafficState`: the numpy snapshot of the road that every pure component reads.

Row 0 is the ego; rows 1..n are the HDVs, in an order fixed for the whole episode (HDV ``i``
of the scenario is row ``i + 1`` and, when it is an agent, is called ``hdv_<i>``).

Coordinates follow highway-env: ``x`` is longitudinal (m, increasing in the direction of
travel), ``y`` lateral (m), lane ``i``'s centre at ``y = i * lane_width``, lane 0 leftmost.
The lateral position ``y`` is the truth; ``lane`` is derived from it (nearest lane centre)
unless given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from marl_ribppo.vehicle import DEFAULT_LENGTH, DEFAULT_WIDTH

FloatArray = NDArray[np.float64]


def _as_array(name: str, value: ArrayLike, dtype: type) -> NDArray[Any]:
    """``value`` as a fresh 1-D array of ``dtype`` (a scalar is one entry)."""
    try:
        arr: NDArray[Any] = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(
            f"TrafficState.{name} must be numbers, got {type(value).__name__} {value!r}"
        ) from None
    if arr.ndim > 1:
        raise ValueError(
            f"TrafficState.{name} must be 1-D (one entry per vehicle), got shape {arr.shape}"
        )
    return arr.reshape(-1)


def _as_float(name: str, value: ArrayLike, n: int | None) -> FloatArray:
    arr = _as_array(name, value, np.float64)
    if n is not None and arr.shape[0] != n:
        if arr.shape[0] == 1:
            arr = np.full(n, arr[0])
        else:
            raise ValueError(f"TrafficState.{name} has {arr.shape[0]} entries, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"TrafficState.{name} contains NaN or infinite values: {arr}")
    arr.setflags(write=False)
    return arr


def nearest_lanes(y: ArrayLike, lane_width: float, lane_count: int) -> NDArray[np.int64]:
    """Index of the lane whose centre is nearest to each lateral position ``y`` [m]."""
    idx = np.rint(np.asarray(y, dtype=np.float64) / float(lane_width)).astype(np.int64)
    return np.clip(idx, 0, int(lane_count) - 1)


def _read_only(arr: NDArray[Any]) -> NDArray[Any]:
    arr.setflags(write=False)
    return arr


_VEHICLE_FIELDS = (
    ("x", np.float64),
    ("y", np.float64),
    ("vx", np.float64),
    ("vy", np.float64),
    ("heading", np.float64),
    ("length", np.float64),
    ("width", np.float64),
    ("ax", np.float64),
    ("crashed", np.bool_),
)
"""The per-vehicle fields a simulator hands over, with their dtypes (``lane`` is derived)."""


def _read_only_copies(**values: ArrayLike) -> dict[str, NDArray[Any]]:
    """Read-only copies of a simulator's per-vehicle arrays (`_VEHICLE_FIELDS`), unchecked."""
    return {
        name: _read_only(np.array(values[name], dtype=dtype, copy=True))
        for name, dtype in _VEHICLE_FIELDS
    }


@dataclass(frozen=True, eq=False)
class TrafficState:
    """Positions, speeds and sizes of every vehicle at one instant.

    Only ``x``, ``y`` and ``vx`` are required; the other per-vehicle fields default from
    them (``vy`` and ``heading`` 0, ``lane`` from ``y``, ``length`` 5 m, ``width`` 2 m,
    ``ax`` 0, ``crashed`` False). Scalars broadcast to every vehicle. Arrays are copied
    and made read-only, so a state never changes after it is built.
    """

    x: FloatArray
    """Longitudinal centre position [m]."""
    y: FloatArray
    """Lateral centre position [m]; lane i's centre is at i * lane_width."""
    vx: FloatArray
    """Longitudinal speed [m/s]."""
    vy: FloatArray = None  # type: ignore[assignment]
    """Lateral speed [m/s] (positive towards higher lane indices, i.e. rightwards)."""
    heading: FloatArray = None  # type: ignore[assignment]
    """Heading [rad], 0 along the road."""
    length: FloatArray = None  # type: ignore[assignment]
    """Vehicle length [m]."""
    width: FloatArray = None  # type: ignore[assignment]
    """Vehicle width [m]."""
    ax: FloatArray = None  # type: ignore[assignment]
    """Longitudinal acceleration last applied [m/s^2]."""
    lane: NDArray[np.int64] = None  # type: ignore[assignment]
    """Index of the lane whose centre is nearest (derived from y when not given)."""
    crashed: NDArray[np.bool_] = None  # type: ignore[assignment]
    """Whether each vehicle has been in a collision."""
    lane_count: int = 3
    """Number of lanes of the road."""
    lane_width: float = 4.0
    """Lane width [m]."""
    time: float = 0.0
    """Simulation time [s] since the episode started."""

    if TYPE_CHECKING:
        # What callers may pass (the stored fields are the normalised numpy arrays above).
        def __init__(
            self,
            x: ArrayLike,
            y: ArrayLike,
            vx: ArrayLike,
            vy: ArrayLike | None = None,
            heading: ArrayLike | None = None,
            length: ArrayLike | None = None,
            width: ArrayLike | None = None,
            ax: ArrayLike | None = None,
            lane: ArrayLike | None = None,
            crashed: ArrayLike | None = None,
            lane_count: int = 3,
            lane_width: float = 4.0,
            time: float = 0.0,
        ) -> None: ...

    def __post_init__(self) -> None:
        x = _as_float("x", self.x, None)
        n = x.shape[0]
        if n < 1:
            raise ValueError("TrafficState needs at least one vehicle (row 0 is the ego)")
        set_ = object.__setattr__
        set_(self, "lane_count", _whole("lane_count", self.lane_count, 1))
        set_(self, "lane_width", _positive("lane_width", self.lane_width))
        set_(self, "time", _finite("time", self.time))
        set_(self, "x", x)
        set_(self, "y", _as_float("y", self.y, n))
        set_(self, "vx", _as_float("vx", self.vx, n))
        defaults: dict[str, Any] = {
            "vy": 0.0,
            "heading": 0.0,
            "length": DEFAULT_LENGTH,
            "width": DEFAULT_WIDTH,
            "ax": 0.0,
        }
        for name, default in defaults.items():
            value = getattr(self, name)
            set_(self, name, _as_float(name, default if value is None else value, n))
        if np.any(self.length <= 0) or np.any(self.width <= 0):
            raise ValueError("TrafficState.length and width must be > 0")
        if self.lane is None:
            lane = self.lane_of(self.y)
        else:
            lane = self._checked_lanes(n)
        lane.setflags(write=False)
        set_(self, "lane", lane)
        crashed = np.zeros(n, dtype=bool) if self.crashed is None else self.crashed
        crashed = _as_array("crashed", crashed, bool)
        if crashed.shape[0] == 1 and n > 1:
            crashed = np.full(n, bool(crashed[0]))
        if crashed.shape[0] != n:
            raise ValueError(f"TrafficState.crashed has {crashed.shape[0]} entries, expected {n}")
        crashed.setflags(write=False)
        set_(self, "crashed", crashed)

    @classmethod
    def trusted(
        cls,
        x: FloatArray,
        y: FloatArray,
        vx: FloatArray,
        vy: FloatArray,
        heading: FloatArray,
        length: FloatArray,
        width: FloatArray,
        ax: FloatArray,
        crashed: NDArray[np.bool_],
        lane_count: int,
        lane_width: float,
        time: float,
    ) -> TrafficState:
        """A state from a simulator's own arrays, built without the checks of the
        constructor: every per-vehicle array already 1-D, of one length, finite, of the
        field's dtype, with lengths and widths > 0 (`marl_ribppo.sim.BatchSim` holds its
        state so). The result is the state the constructor gives for the same arrays:
        copies made read-only, ``lane`` from ``y``."""
        state = object.__new__(cls)
        set_ = object.__setattr__
        set_(state, "lane_count", int(lane_count))
        set_(state, "lane_width", float(lane_width))
        set_(state, "time", float(time))
        arrays = _read_only_copies(
            x=x, y=y, vx=vx, vy=vy, heading=heading, length=length, width=width, ax=ax,
            crashed=crashed,
        )  # fmt: skip
        arrays["lane"] = _read_only(nearest_lanes(arrays["y"], lane_width, lane_count))
        for name, arr in arrays.items():
            set_(state, name, arr)
        return state

    def _checked_lanes(self, n: int) -> NDArray[np.int64]:
        """Given lane labels: whole numbers in [0, lane_count), one per vehicle."""
        raw = _as_float("lane", self.lane, n)
        if not np.array_equal(raw, np.round(raw)):
            raise ValueError(f"TrafficState.lane must be whole lane indices, got {raw.tolist()}")
        if raw.min() < 0 or raw.max() >= self.lane_count:
            raise ValueError(
                f"TrafficState.lane must be in [0, {self.lane_count - 1}] for "
                f"{self.lane_count} lanes, got {raw.astype(np.int64).tolist()}"
            )
        return raw.astype(np.int64)

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles, the ego included."""
        return int(self.x.shape[0])

    @property
    def n_hdvs(self) -> int:
        """Number of HDVs (rows 1..n)."""
        return self.n_vehicles - 1

    def lane_of(self, y: ArrayLike) -> NDArray[np.int64]:
        """Index of the lane whose centre is nearest to each lateral position ``y``."""
        return nearest_lanes(y, self.lane_width, self.lane_count)

    def off_road(self, row: int) -> bool:
        """Whether the centre of the vehicle in ``row`` is beyond the road's outer edges
        (half a lane width outside the centres of lanes 0 and ``lane_count - 1``)."""
        y = float(self.y[row])
        half = 0.5 * self.lane_width
        return y < -half or y > (self.lane_count - 1) * self.lane_width + half

    def lane_center(self, lane: ArrayLike) -> FloatArray:
        """Lateral position [m] of the centre of each lane index."""
        return np.asarray(lane, dtype=np.float64) * self.lane_width

    def replace(self, **changes: Any) -> TrafficState:
        """A copy with some fields replaced (``lane`` is re-derived unless given)."""
        fields: dict[str, Any] = {
            "x": self.x,
            "y": self.y,
            "vx": self.vx,
            "vy": self.vy,
            "heading": self.heading,
            "length": self.length,
            "width": self.width,
            "ax": self.ax,
            "crashed": self.crashed,
            "lane_count": self.lane_count,
            "lane_width": self.lane_width,
            "time": self.time,
        }
        if "lane" in changes or ("y" not in changes and "lane_width" not in changes):
            fields["lane"] = changes.pop("lane", self.lane)
        fields.update(changes)
        return TrafficState(**fields)

    def viewed_from(self, row: int) -> TrafficState:
        """The same scene with vehicle ``row`` as row 0 (the others keep their order).

        Pure components read row 0 as "the ego"; this lets an HDV's policy see the road
        from its own seat (for example a trained ego policy driving an HDV).
        """
        if not 0 <= row < self.n_vehicles:
            raise IndexError(f"row {row} out of range for {self.n_vehicles} vehicles")
        order = np.array([row] + [i for i in range(self.n_vehicles) if i != row])
        return TrafficState(
            x=self.x[order],
            y=self.y[order],
            vx=self.vx[order],
            vy=self.vy[order],
            heading=self.heading[order],
            length=self.length[order],
            width=self.width[order],
            ax=self.ax[order],
            lane=self.lane[order],
            crashed=self.crashed[order],
            lane_count=self.lane_count,
            lane_width=self.lane_width,
            time=self.time,
        )

    def as_array(self) -> FloatArray:
        """All per-vehicle fields stacked, shape (n_vehicles, 10), for hashing and logging.

        Columns: x, y, vx, vy, heading, length, width, ax, lane, crashed.
        """
        return np.column_stack(
            [
                self.x,
                self.y,
                self.vx,
                self.vy,
                self.heading,
                self.length,
                self.width,
                self.ax,
                self.lane.astype(np.float64),
                self.crashed.astype(np.float64),
            ]
        )

    def __repr__(self) -> str:
        return (
            f"TrafficState(n_vehicles={self.n_vehicles}, time={self.time:.2f}, "
            f"x={np.round(self.x, 2).tolist()}, y={np.round(self.y, 2).tolist()}, "
            f"vx={np.round(self.vx, 2).tolist()})"
        )


def _whole(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer | float | np.floating):
        raise ValueError(f"TrafficState.{name} must be an integer, got {value!r}")
    if not float(value).is_integer() or value < low:
        raise ValueError(f"TrafficState.{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | np.integer | float | np.floating):
        raise ValueError(f"TrafficState.{name} must be a number, got {value!r}")
    number = float(value)
    if not np.isfinite(number):
        raise ValueError(f"TrafficState.{name} must be finite, got {value!r}")
    return number


def _positive(name: str, value: Any) -> float:
    number = _finite(name, value)
    if number <= 0:
        raise ValueError(f"TrafficState.{name} must be > 0, got {value!r}")
    return number


@dataclass(frozen=True, eq=False)
class TrafficBatch:
    """The `TrafficState` of B scenes of one road at once, as (B, N) arrays.

    Row ``b`` of every array is scene ``b``; column 0 is each scene's ego. The fields are
    those of `TrafficState` with a leading scene axis (``time`` has one entry per scene),
    read-only, and `scene` gives scene ``b`` as a `TrafficState` of views into them, the
    state `TrafficState.trusted` builds from the same rows. The batched forms of the pure
    components (`marl_ribppo.selection.keep_surrounding`,
    `marl_ribppo.risk.fields.vehicle_risks_batch`,
    `marl_ribppo.observations.kinematics.KinematicsObservation.observe_batch`) read it and
    give, scene for scene, the floats their one-scene forms give each scene alone (every
    operation is elementwise or a reduction along one scene's vehicle axis;
    tests/test_batch_components.py compares them).
    """

    x: FloatArray
    y: FloatArray
    vx: FloatArray
    vy: FloatArray
    heading: FloatArray
    length: FloatArray
    width: FloatArray
    ax: FloatArray
    lane: NDArray[np.int64]
    crashed: NDArray[np.bool_]
    time: FloatArray
    lane_count: int
    lane_width: float

    @classmethod
    def trusted(
        cls,
        x: FloatArray,
        y: FloatArray,
        vx: FloatArray,
        vy: FloatArray,
        heading: FloatArray,
        length: FloatArray,
        width: FloatArray,
        ax: FloatArray,
        crashed: NDArray[np.bool_],
        time: FloatArray,
        lane_count: int,
        lane_width: float,
    ) -> TrafficBatch:
        """A batch from a simulator's own (B, N) arrays (and ``time`` of shape (B,)), with
        no checks (as `TrafficState.trusted`): copies made read-only, ``lane`` from ``y``."""
        arrays = _read_only_copies(
            x=x, y=y, vx=vx, vy=vy, heading=heading, length=length, width=width, ax=ax,
            crashed=crashed,
        )  # fmt: skip
        return cls(
            **arrays,
            lane=_read_only(nearest_lanes(arrays["y"], lane_width, lane_count)),
            time=_read_only(np.array(time, dtype=np.float64, copy=True)),
            lane_count=int(lane_count),
            lane_width=float(lane_width),
        )

    @property
    def n_scenes(self) -> int:
        """B, the number of scenes."""
        return int(self.x.shape[0])

    @property
    def n_vehicles(self) -> int:
        """N, the vehicles of each scene, the ego included."""
        return int(self.x.shape[1])

    def scene(self, b: int) -> TrafficState:
        """Scene ``b`` as a `TrafficState` whose arrays are read-only views of this batch's."""
        state = object.__new__(TrafficState)
        set_ = object.__setattr__
        set_(state, "lane_count", self.lane_count)
        set_(state, "lane_width", self.lane_width)
        set_(state, "time", float(self.time[b]))
        for name in (*(field for field, _ in _VEHICLE_FIELDS), "lane"):
            set_(state, name, getattr(self, name)[b])
        return state
