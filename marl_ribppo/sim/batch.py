"""`BatchSim`: highway-env's straight-road vehicle models for B scenes at once, in numpy.

Every quantity is an array of shape ``(B, N)``: B independent scenes of N vehicles each
(row 0 the ego, rows in spawn order). A frame is computed as highway-env's ``Road.act``
followed by ``Road.step`` on the road `marl_ribppo.env.highway.HighwayBackend` builds (lane
``i``'s centre line at ``y = i * lane_width`` from ``x = 0`` to ``length``, heading 0), with
the same equations evaluated in the same order and in the same floating-point operations,
so that a scene reproduces the backend's trajectories to the last bit wherever numpy's
elementwise kernels agree with its scalar ones.

One frame of ``dt = 1 / simulation_frequency`` seconds:

1. **act** (every vehicle decides before any moves; `BatchSim._act`). By mode:

   - ``idm``: MOBIL may move the target lane (`BatchSim._lane_change_policy`), then the
     lane controller steers to it (`steering_control`) and IDM gives the acceleration
     (`idm_acceleration`) behind the leader in the current lane, the minimum with the
     leader in the target lane while changing lanes, clipped to ``[-acc_max, acc_max]``;
   - ``track``: the lane controller towards the target lane and the speed P-controller
     ``a = (v* - v) / TAU_ACC`` towards the target speed;
   - ``accel``: the held acceleration, steering by the lane controller;
   - ``control``: the held acceleration and steering.

   Then the speed floor: ``a >= -v / dt``, so that the vehicle stops rather than reverses.
   A crashed vehicle does none of this (see the wreck rule in step 2).

2. **step** (every vehicle, `BatchSim._step`): the action is clipped (a wreck's becomes
   ``delta = 0, a = -min(max(v, 0) / dt, WRECK_DECELERATION)``; otherwise above
   ``MAX_SPEED`` the acceleration is at most ``MAX_SPEED - v``), and the kinematic bicycle
   model is integrated with one explicit Euler step (`bicycle_step`). A pending collision
   impulse is added to the position and marks the vehicle crashed. The lane index is then
   the closest lane (`closest_lane`).

3. **collisions** (every pair ``i < j`` in row order, `BatchSim._collide`): the separating
   axis test of the two rectangles, with the relative displacement over the next frame
   (`sat_collisions`). Intersecting rectangles crash both vehicles; rectangles that will
   intersect get opposite impulses of half the minimum translation each, applied in the
   next step (a later pair overwrites an earlier pair's impulse, as in highway-env).

The only orders that matter within a frame are kept: a vehicle's MOBIL sees the target
speeds and target lanes of the vehicles before it as already updated this frame and those
after it as they were (highway-env acts one vehicle after the other), and impulses are
assigned in pair order. Everything else is vectorised over scenes and vehicles.

highway-env's ``follow_road`` (switching to the next road at the end of a lane) never fires
on this road, which has no next road, and its random number generator is never drawn from,
so the per-scene seeds are kept only for the `marl_ribppo.env.backend.Backend` interface.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.actions import Action
from marl_ribppo.hdv import Accelerate, Command, Control, FollowIDM, IDMParams, Meta, Track
from marl_ribppo.sim.kernels import load as load_kernels
from marl_ribppo.state import TrafficBatch, TrafficState
from marl_ribppo.vehicle import DEFAULT_LENGTH, DEFAULT_WIDTH, MAX_SPEED

if TYPE_CHECKING:
    from marl_ribppo.env.backend import Spawn

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# --------------------------------------------------------------------------- constants
# highway-env 1.12's class constants (ControlledVehicle, IDMVehicle, Vehicle, AbstractLane,
# utils.not_zero), computed from the same expressions so that they are the same floats.
TAU_ACC = 0.6
"""Time constant of the speed controller [s]."""
TAU_HEADING = 0.2
"""Time constant of the heading controller [s]."""
TAU_LATERAL = 0.6
"""Time constant of the lateral position controller [s]."""
TAU_PURSUIT = 0.5 * TAU_HEADING
"""Look-ahead time of the lane controller [s] (irrelevant on straight lanes)."""
KP_A = 1 / TAU_ACC
KP_HEADING = 1 / TAU_HEADING
KP_LATERAL = 1 / TAU_LATERAL
MAX_STEERING_ANGLE = np.pi / 3
"""Largest front-wheel steering angle [rad]."""
DELTA_SPEED = 5
"""Change of target speed of a FASTER / SLOWER meta-action [m/s]."""
MIN_SPEED = -40.0
"""highway-env's lowest speed [m/s] (never reached: the speed floor stops vehicles at 0)."""
LANE_CHANGE_DELAY = 1.0
"""Seconds between two MOBIL decisions of a vehicle."""
MOBIL_MIN_SPEED = 1.0
"""A vehicle slower than this [m/s] does not change lanes."""
NOT_ZERO_EPS = 1e-2
"""``utils.not_zero``'s threshold."""
LANE_VEHICLE_LENGTH = 5.0
"""``AbstractLane.VEHICLE_LENGTH``: lanes count as ``[-5, length + 5)`` m long."""
NEIGHBOUR_MARGIN = 1
"""Lateral margin [m] beyond half a lane within which a vehicle is on that lane."""
WRECK_DECELERATION = 10.0
"""How hard a crashed vehicle comes to a stop [m/s^2] (as in `marl_ribppo.env.highway`)."""

IDM, TRACK, ACCEL, CONTROL = 0, 1, 2, 3
"""Mode codes (`SimVehicle.mode` of `marl_ribppo.env.highway`)."""
MODES = ("idm", "track", "accel", "control")
"""Mode names by code."""

_CORNERS_X = np.array([-1.0, -1.0, 1.0, 1.0])
_CORNERS_Y = np.array([-1.0, 1.0, 1.0, -1.0])
_NEXT_CORNER = np.array([1, 2, 3, 0])


# --------------------------------------------------------------------------- equations


def _clip(x: Any, low: Any, high: Any) -> Any:
    """``np.clip`` without its Python overhead (the same floats: max, then min)."""
    return np.minimum(np.maximum(x, low), high)


def not_zero(x: FloatArray) -> FloatArray:
    """highway-env's ``utils.not_zero``: ``x`` if ``|x| > 0.01``, else ``±0.01`` (sign of x)."""
    out: FloatArray = np.where(
        np.abs(x) > NOT_ZERO_EPS, x, np.where(x >= 0, NOT_ZERO_EPS, -NOT_ZERO_EPS)
    )
    return out


def wrap_to_pi(x: FloatArray) -> FloatArray:
    """``((x + pi) mod 2 pi) - pi`` (highway-env's ``utils.wrap_to_pi``)."""
    out: FloatArray = np.remainder(x + np.pi, 2 * np.pi) - np.pi
    return out


def idm_acceleration(
    speed: FloatArray,
    target_speed: FloatArray,
    gap: FloatArray,
    dv: FloatArray,
    *,
    speed_limit: float,
    comfort_acc_max: FloatArray,
    comfort_acc_min: FloatArray,
    distance_wanted: FloatArray,
    time_wanted: FloatArray,
    delta: FloatArray,
    has_front: BoolArray | bool = True,
) -> FloatArray:
    """The Intelligent Driver Model (``IDMVehicle.acceleration`` and ``desired_gap``).

    With ``v`` the speed, ``v0 = clip(target_speed, 0, speed_limit)``, ``d`` the distance
    along the lane to the leader (``gap``; the interaction term is dropped where
    ``has_front`` is False) and ``dv`` the closing speed projected on the vehicle's
    heading, ``(velocity - velocity_leader) . direction``::

        a = a_max (1 - (max(v, 0) / |not_zero(v0)|) ** delta) - a_max (d* / not_zero(d)) ** 2
        d* = d0 + v T + v dv / (2 sqrt(-a_max b))

    where ``a_max`` is ``comfort_acc_max``, ``b`` is ``comfort_acc_min`` (negative), ``d0``
    ``distance_wanted`` and ``T`` ``time_wanted``. The constants are those of the vehicle
    doing the reasoning, which in MOBIL is not always the vehicle whose acceleration it is.
    """
    v0 = _clip(target_speed, 0.0, speed_limit)
    acc = comfort_acc_max * (1 - np.power(np.maximum(speed, 0.0) / np.abs(not_zero(v0)), delta))
    ab = -comfort_acc_max * comfort_acc_min
    d_star = distance_wanted + speed * time_wanted + speed * dv / (2 * np.sqrt(ab))
    out: FloatArray = np.where(
        has_front, acc - comfort_acc_max * np.power(d_star / not_zero(gap), 2), acc
    )
    return out


def steering_control(
    lateral: FloatArray, heading: FloatArray, speed: FloatArray, length: FloatArray
) -> FloatArray:
    """highway-env's lane controller (``ControlledVehicle.steering_control``), straight lanes.

    A lateral position P-controller gives a lateral speed, turned into a heading reference;
    a heading P-controller gives a yaw rate, turned into a steering angle through the
    bicycle model's slip angle::

        v_lat = -lateral / TAU_LATERAL
        psi_ref = clip(arcsin(clip(v_lat / not_zero(v), -1, 1)), -pi/4, pi/4)
        r = wrap_to_pi(psi_ref - psi) / TAU_HEADING
        beta = arcsin(clip(L / 2 / not_zero(v) * r, -1, 1))
        delta = clip(arctan(2 tan(beta)), -pi/3, pi/3)

    with ``TAU_LATERAL = 0.6 s``, ``TAU_HEADING = 0.2 s`` and the lane heading 0.
    """
    lateral_speed_command = -KP_LATERAL * lateral
    nz = not_zero(speed)
    heading_command = np.arcsin(_clip(lateral_speed_command / nz, -1.0, 1.0))
    heading_ref = 0.0 + _clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = KP_HEADING * wrap_to_pi(heading_ref - heading)
    slip_angle = np.arcsin(_clip(length / 2 / nz * heading_rate_command, -1.0, 1.0))
    steering = np.arctan(2 * np.tan(slip_angle))
    out: FloatArray = _clip(steering, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
    return out


def bicycle_step(
    x: FloatArray,
    y: FloatArray,
    heading: FloatArray,
    speed: FloatArray,
    acceleration: FloatArray,
    steering: FloatArray,
    length: FloatArray,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """One Euler step of highway-env's kinematic bicycle model (``Vehicle.step``).

    With the slip angle ``beta = arctan(tan(delta) / 2)`` (centre of gravity half way
    between the axles)::

        x += v cos(psi + beta) dt
        y += v sin(psi + beta) dt
        psi += v sin(beta) / (L / 2) dt
        v += a dt

    Returns the new ``(x, y, heading, speed)``.
    """
    beta = np.arctan(1 / 2 * np.tan(steering))
    course = heading + beta
    x = x + speed * np.cos(course) * dt
    y = y + speed * np.sin(course) * dt
    heading = heading + speed * np.sin(beta) / (length / 2) * dt
    speed = speed + acceleration * dt
    return x, y, heading, speed


def closest_lane(
    x: FloatArray,
    y: FloatArray,
    heading: FloatArray,
    lane_y: FloatArray,
    road_length: float,
) -> IntArray:
    """``RoadNetwork.get_closest_lane_index`` on parallel straight lanes of heading 0.

    The lane minimising ``|y - y_i| + max(x - length, 0) + max(-x, 0) + |wrap_to_pi(psi)|``
    (the first such lane on a tie), computed term by term as highway-env adds them.
    """
    angle = np.abs(wrap_to_pi(heading - 0.0))
    dist = (
        np.abs(y[..., None] - lane_y)
        + np.maximum(x - road_length, 0.0)[..., None]
        + np.maximum(0.0 - x, 0.0)[..., None]
        + (1.0 * angle)[..., None]
    )
    out: IntArray = np.argmin(dist, axis=-1).astype(np.int64)
    return out


def rectangle_corners(
    x: FloatArray, y: FloatArray, heading: FloatArray, length: FloatArray, width: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Corners of each vehicle's rectangle, shape ``(..., 4)`` (``RoadObject.polygon``
    without its repeated first corner, in its order)::

        corner_k = R(psi) (s_k L / 2, t_k W / 2) + (x, y),   R(psi) = [[c, -s], [s, c]]

    with ``(s_k, t_k) = (-1, -1), (-1, +1), (+1, +1), (+1, -1)``.
    """
    c = np.cos(heading)[..., None]
    s = np.sin(heading)[..., None]
    px = _CORNERS_X * (length[..., None] / 2)
    py = _CORNERS_Y * (width[..., None] / 2)
    cx: FloatArray = c * px + -s * py + x[..., None]
    cy: FloatArray = s * px + c * py + y[..., None]
    return cx, cy


def sat_collisions(
    ax: FloatArray,
    ay: FloatArray,
    bx: FloatArray,
    by: FloatArray,
    disp_a: tuple[FloatArray, FloatArray],
    disp_b: tuple[FloatArray, FloatArray],
) -> tuple[BoolArray, BoolArray, FloatArray, FloatArray]:
    """Separating axis test of two convex quadrilaterals (``utils.are_polygons_intersecting``).

    ``ax, ay`` and ``bx, by`` are corners, shape ``(..., 4)``; ``disp_a`` and ``disp_b`` the
    displacements ``velocity * dt`` over the coming frame. The candidate axes are the unit
    normals ``n = (p1_y - p2_y, p2_x - p1_x) / |.|`` of the edges of A, then of B. On each
    axis, with ``[a_min, a_max]`` and ``[b_min, b_max]`` the projections of the corners::

        gap(a, b) = b_min - a_max if a_min < b_min else a_min - b_max

    The rectangles intersect if ``gap <= 0`` on every axis. Widening A's interval by the
    projected relative displacement ``n . (disp_a - disp_b)`` (on the side it points to)
    gives the swept gap; they *will* intersect if it is ``<= 0`` on every axis. The
    translation is then ``min |swept gap|`` along the first axis attaining it, pointing
    from B's centre to A's.

    Returns ``(intersecting, will_intersect, translation_x, translation_y)``; the
    translation is zero where they will not intersect.
    """
    pts: list[tuple[FloatArray, FloatArray]] = [(ax, ay), (bx, by)]
    nxs, nys = [], []
    for px, py in pts:
        p2x = px[..., _NEXT_CORNER]
        p2y = py[..., _NEXT_CORNER]
        nx = -p2y + py
        ny = p2x - px
        norm = np.sqrt(nx * nx + ny * ny)
        nxs.append(nx / norm)
        nys.append(ny / norm)
    nx = np.concatenate(nxs, axis=-1)[..., :, None]  # (..., 8 axes, 1)
    ny = np.concatenate(nys, axis=-1)[..., :, None]
    proj_a = ax[..., None, :] * nx + ay[..., None, :] * ny  # (..., 8, 4)
    proj_b = bx[..., None, :] * nx + by[..., None, :] * ny
    nx, ny = nx[..., 0], ny[..., 0]
    min_a, max_a = proj_a.min(axis=-1), proj_a.max(axis=-1)
    min_b, max_b = proj_b.min(axis=-1), proj_b.max(axis=-1)
    gap = np.where(min_a < min_b, min_b - max_a, min_a - max_b)
    intersecting: BoolArray = np.all(~(gap > 0), axis=-1)
    vp = nx * (disp_a[0] - disp_b[0])[..., None] + ny * (disp_a[1] - disp_b[1])[..., None]
    min_a = np.where(vp < 0, min_a + vp, min_a)
    max_a = np.where(vp < 0, max_a, max_a + vp)
    swept = np.where(min_a < min_b, min_b - max_a, min_a - max_b)
    will: BoolArray = np.all(~(swept > 0), axis=-1)
    best = np.argmin(np.abs(swept), axis=-1)[..., None]
    min_distance = np.take_along_axis(np.abs(swept), best, axis=-1)[..., 0]
    bnx = np.take_along_axis(nx, best, axis=-1)[..., 0]
    bny = np.take_along_axis(ny, best, axis=-1)[..., 0]
    dx = (ax[..., 0] + ax[..., 1] + ax[..., 2] + ax[..., 3]) / 4 - (
        bx[..., 0] + bx[..., 1] + bx[..., 2] + bx[..., 3]
    ) / 4
    dy = (ay[..., 0] + ay[..., 1] + ay[..., 2] + ay[..., 3]) / 4 - (
        by[..., 0] + by[..., 1] + by[..., 2] + by[..., 3]
    ) / 4
    toward_a = dx * bnx + dy * bny > 0
    tx = np.where(will, min_distance * np.where(toward_a, bnx, -bnx), 0.0)
    ty = np.where(will, min_distance * np.where(toward_a, bny, -bny), 0.0)
    return intersecting, will, tx, ty


# --------------------------------------------------------------------------- the simulator


@dataclass
class DriverArrays:
    """Per-vehicle IDM/MOBIL constants (`marl_ribppo.hdv.IDMParams`), each shape (B, N)."""

    acc_max: FloatArray
    comfort_acc_max: FloatArray
    comfort_acc_min: FloatArray
    distance_wanted: FloatArray
    time_wanted: FloatArray
    delta: FloatArray
    politeness: FloatArray
    lane_change_min_acc_gain: FloatArray
    lane_change_max_braking_imposed: FloatArray
    enable_lane_change: BoolArray

    @classmethod
    def from_params(cls, params: Sequence[Sequence[IDMParams]]) -> DriverArrays:
        values: dict[str, Any] = {}
        for f in fields(cls):
            dtype = bool if f.name == "enable_lane_change" else np.float64
            values[f.name] = np.array(
                [[getattr(p, f.name) for p in row] for row in params], dtype=dtype
            )
        return cls(**values)

    def expand(self) -> DriverArrays:
        """The same constants with a trailing axis of 1 (to broadcast over candidates)."""
        return DriverArrays(**{f.name: getattr(self, f.name)[..., None] for f in fields(self)})


class BatchSim:
    """B scenes of N vehicles each on the same straight multi-lane road (see the module doc).

    Args:
        lane_count: number of lanes (lane 0 leftmost, centre at ``y = 0``).
        lane_width: lane width [m].
        length: lane length [m] (lanes run from ``x = 0`` to ``x = length``).
        speed_limit: every lane's speed limit [m/s] (caps IDM's desired speed).
        simulation_frequency: frames per second.

    After `reset`, the state lives in public ``(B, N)`` arrays: ``x``, ``y``, ``heading``,
    ``speeds``, ``length``, ``width``, ``crashed``, ``mode`` (`MODES` codes),
    ``target_speed``, ``target_lanes``, ``lane`` (highway-env's ``lane_index``), ``timer``
    (MOBIL's), ``idm_speed``, ``held_acceleration``, ``held_steering``, ``acceleration`` and
    ``steering`` (the action last applied), the pending collision impulses ``impact_x``,
    ``impact_y``, ``has_impact``, and the driver constants ``driver`` (`DriverArrays`).
    """

    def __init__(
        self,
        lane_count: int,
        lane_width: float,
        length: float,
        speed_limit: float,
        simulation_frequency: int,
    ) -> None:
        if lane_count < 1:
            raise ValueError(f"BatchSim needs at least one lane, got {lane_count}")
        self.lane_count = int(lane_count)
        self.lane_width = float(lane_width)
        self.road_length = float(np.sqrt(float(length) ** 2))  # StraightLane: |end - start|
        self.speed_limit = float(speed_limit)
        self.frame_dt = 1.0 / simulation_frequency
        self.lane_y: FloatArray = np.array([i * self.lane_width for i in range(lane_count)])
        self._kernels = load_kernels()
        """The compiled kernels of a frame (`marl_ribppo.sim.kernels`), None for numpy's."""
        self.frames = 0
        self.seeds: list[int] = []
        self._allocate(0, 0)

    _SCENE_ARRAYS = (
        "x",
        "y",
        "heading",
        "speeds",
        "length",
        "width",
        "diagonal",
        "crashed",
        "mode",
        "idm_speed",
        "target_speed",
        "lane",
        "target_lanes",
        "timer",
        "held_acceleration",
        "held_steering",
        "acceleration",
        "steering",
        "impact_x",
        "impact_y",
        "has_impact",
        "_cos",
        "_sin",
    )
    """The (B, N) arrays that hold a scene's state (`reset_scene` writes one row of each)."""

    # ----------------------------------------------------------------- state

    def _allocate(self, b: int, n: int) -> None:
        def zeros() -> FloatArray:
            return np.zeros((b, n))

        self.x = zeros()
        self.y = zeros()
        self.heading = zeros()
        self.speeds = zeros()
        self.length = np.full((b, n), DEFAULT_LENGTH)
        self.width = np.full((b, n), DEFAULT_WIDTH)
        self.diagonal = np.sqrt(self.length**2 + self.width**2)
        self.crashed: BoolArray = np.zeros((b, n), dtype=bool)
        self.mode: IntArray = np.full((b, n), IDM, dtype=np.int64)
        self.idm_speed = zeros()
        self.target_speed = zeros()
        self.lane: IntArray = np.zeros((b, n), dtype=np.int64)
        self.target_lanes: IntArray = np.zeros((b, n), dtype=np.int64)
        self.timer = zeros()
        self.held_acceleration = zeros()
        self.held_steering = zeros()
        self.acceleration = zeros()
        self.steering = zeros()
        self.impact_x = zeros()
        self.impact_y = zeros()
        self.has_impact: BoolArray = np.zeros((b, n), dtype=bool)
        self.driver = DriverArrays.from_params([[IDMParams()] * n] * b)
        self._other = ~np.eye(n, dtype=bool)[None, :, :, None]  # [0, k, j, 0]: j != k
        self._before = np.tri(n, dtype=bool)[None]  # [0, k, j]: j <= k
        self._cos = np.ones((b, n))
        self._sin = zeros()
        # index helpers for flat gathers: scene b's row k is element b * n + k
        self._pairs = np.triu_indices(n, k=1)
        self._scene_base = (np.arange(b) * n).reshape(b, 1, 1)
        self._row_cells = (np.arange(b * n) * n).reshape(b, n, 1)
        self._lane_cells = (np.arange(b * n) * self.lane_count).reshape(b, n, 1)
        self._me = np.broadcast_to(np.arange(n)[None, :, None], (b, n, 1))
        self.scene_frames: IntArray = np.zeros(b, dtype=np.int64)
        """Frames simulated in each scene since its own last reset."""

    @property
    def batch_size(self) -> int:
        """Number of scenes B."""
        return int(self.x.shape[0])

    @property
    def n_vehicles(self) -> int:
        """Vehicles per scene N."""
        return int(self.x.shape[1])

    @property
    def time(self) -> float:
        """Simulated time since reset [s] (frames times the frame period)."""
        return self.frames * self.frame_dt

    def reset(
        self, spawns_per_scene: Sequence[Sequence[Spawn]], seeds: Sequence[int] | None = None
    ) -> None:
        """Replace every scene's vehicles by its spawns (every scene has the same count).

        A spawn starts on its lane's centre line with heading 0, in mode ``idm``, its target
        lane its lane, its target speed its IDM desired speed (its initial speed when that
        is None) and MOBIL's timer at ``(x + y) pi mod 1 s``, as an ``IDMVehicle`` does.
        """
        scenes = [list(s) for s in spawns_per_scene]
        if not scenes:
            raise ValueError("BatchSim.reset needs at least one scene")
        n = len(scenes[0])
        if n < 1 or any(len(s) != n for s in scenes):
            raise ValueError(
                f"every scene needs the same number (>= 1) of spawns, got {[len(s) for s in scenes]}"
            )
        if seeds is None:
            seeds = [0] * len(scenes)
        if len(seeds) != len(scenes):
            raise ValueError(f"{len(seeds)} seeds for {len(scenes)} scenes")
        self.seeds = [int(s) for s in seeds]
        self._allocate(len(scenes), n)
        arrays, self.driver = self._spawned(scenes)
        for name, value in arrays.items():
            setattr(self, name, value)
        self.frames = 0

    def _spawned(
        self, scenes: Sequence[Sequence[Spawn]]
    ) -> tuple[dict[str, NDArray[Any]], DriverArrays]:
        """Every `_SCENE_ARRAYS` array of ``scenes`` (S, n) as `reset` starts them, and
        their drivers."""
        shape = (len(scenes), len(scenes[0]))
        x = np.array([[float(sp.x) for sp in s] for s in scenes], dtype=np.float64)
        y = np.array([[sp.lane * self.lane_width for sp in s] for s in scenes], np.float64)
        heading = np.zeros(shape)
        idm_speed = np.array(
            [
                [sp.speed if sp.idm.target_speed is None else sp.idm.target_speed for sp in s]
                for s in scenes
            ],
            dtype=np.float64,
        )
        lane = closest_lane(x, y, heading, self.lane_y, self.road_length)
        length, width = np.full(shape, DEFAULT_LENGTH), np.full(shape, DEFAULT_WIDTH)
        arrays: dict[str, NDArray[Any]] = {
            "x": x,
            "y": y,
            "heading": heading,
            "speeds": np.array([[sp.speed for sp in s] for s in scenes], dtype=np.float64),
            "length": length,
            "width": width,
            "diagonal": np.sqrt(length**2 + width**2),
            "crashed": np.zeros(shape, dtype=bool),
            "mode": np.full(shape, IDM, dtype=np.int64),
            "idm_speed": idm_speed,
            "target_speed": idm_speed.copy(),
            "lane": lane,
            "target_lanes": lane.copy(),
            "timer": np.remainder((x + y) * np.pi, LANE_CHANGE_DELAY),
            "_cos": np.ones(shape),
            "has_impact": np.zeros(shape, dtype=bool),
        }
        for name in self._SCENE_ARRAYS:
            arrays.setdefault(name, np.zeros(shape))
        return arrays, DriverArrays.from_params([[sp.idm for sp in s] for s in scenes])

    def allocate(self, batch_size: int, n_vehicles: int) -> None:
        """Make room for ``batch_size`` scenes of ``n_vehicles`` each, to be filled one by one
        with `reset_scene` before the first `step_frames` (the vector env's set-up)."""
        if batch_size < 1 or n_vehicles < 1:
            raise ValueError(
                f"BatchSim.allocate needs at least one scene and one vehicle, got "
                f"{batch_size} x {n_vehicles}"
            )
        self._allocate(batch_size, n_vehicles)
        self.seeds = [0] * batch_size
        self.frames = 0

    def reset_scene(self, b: int, spawns: Sequence[Spawn], seed: int = 0) -> None:
        """Replace scene ``b``'s vehicles by ``spawns`` and restart its clock; the other scenes
        are untouched (a vector env's autoreset). The scene starts exactly as `reset` starts
        a batch of one."""
        if not 0 <= b < self.batch_size:
            raise IndexError(f"scene {b} out of range for a batch of {self.batch_size}")
        if len(spawns) != self.n_vehicles:
            raise ValueError(
                f"scene {b}: {len(spawns)} spawns, the batch holds {self.n_vehicles} vehicles "
                "per scene"
            )
        arrays, driver = self._spawned([spawns])
        for name in self._SCENE_ARRAYS:
            getattr(self, name)[b] = arrays[name][0]
        for f in fields(DriverArrays):
            getattr(self.driver, f.name)[b] = getattr(driver, f.name)[0]
        self.seeds[b] = int(seed)
        self.scene_frames[b] = 0

    # ----------------------------------------------------------------- commands

    def apply(self, commands_per_scene: Sequence[Sequence[Command | None]]) -> None:
        """Each scene's per-row commands for the coming policy step (None: keep the last).

        Same meaning as ``SimVehicle.apply``: `FollowIDM` (back to IDM/MOBIL, the target
        lane reset to the current lane), `Meta` (target speed ``±DELTA_SPEED`` from the
        current speed when coming from IDM, within ``[0, MAX_SPEED]``; target lane ``±1``
        within the road), `Track`, `Accelerate` and `Control`.
        """
        if len(commands_per_scene) != self.batch_size:
            raise ValueError(
                f"{len(commands_per_scene)} command lists for {self.batch_size} scenes"
            )
        for b, commands in enumerate(commands_per_scene):
            self.apply_scene(b, commands)

    def apply_scene(self, b: int, commands: Sequence[Command | None]) -> None:
        """Scene ``b``'s per-row commands for the coming policy step (as `apply`)."""
        if len(commands) != self.n_vehicles:
            raise ValueError(f"scene {b}: {len(commands)} commands for {self.n_vehicles} vehicles")
        for row, command in enumerate(commands):
            if command is not None:
                self._apply_one(b, row, command)

    def _set_target_lane(self, b: int, row: int, lane: int) -> None:
        self.target_lanes[b, row] = int(np.clip(lane, 0, self.lane_count - 1))

    def _apply_one(self, b: int, row: int, command: Command) -> None:
        mode = int(self.mode[b, row])
        if isinstance(command, FollowIDM):
            if mode != IDM:
                self.target_lanes[b, row] = self.lane[b, row]
            self.mode[b, row] = IDM
        elif isinstance(command, Meta):
            if mode == IDM:
                self.target_speed[b, row] = self.speeds[b, row]
            action = command.action
            if action is Action.FASTER:
                self.target_speed[b, row] = min(self.target_speed[b, row] + DELTA_SPEED, MAX_SPEED)
            elif action is Action.SLOWER:
                self.target_speed[b, row] = max(self.target_speed[b, row] - DELTA_SPEED, 0.0)
            elif action.is_lane_change:
                self._set_target_lane(b, row, int(self.target_lanes[b, row]) + action.lane_delta)
            self.mode[b, row] = TRACK
        elif isinstance(command, Track):
            self.target_speed[b, row] = float(command.speed)
            self._set_target_lane(b, row, command.lane)
            self.mode[b, row] = TRACK
        elif isinstance(command, Accelerate):
            self.held_acceleration[b, row] = float(command.acceleration)
            if command.lane is not None:
                self._set_target_lane(b, row, command.lane)
            self.mode[b, row] = ACCEL
        elif isinstance(command, Control):
            self.held_acceleration[b, row] = float(command.acceleration)
            self.held_steering[b, row] = float(command.steering)
            self.mode[b, row] = CONTROL
        else:  # pragma: no cover - the Command union is closed
            raise TypeError(f"unknown command {command!r}")

    # ----------------------------------------------------------------- frames

    def step_frames(self, frames: int) -> None:
        """Advance every scene by ``frames`` frames of ``frame_dt`` seconds."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for _ in range(frames):
                self._act()
                self._step()
                self._collide()
                self.frames += 1
                self.scene_frames += 1

    def _gather(self, values: NDArray[Any], index: IntArray) -> NDArray[Any]:
        """``values[b, index[b, k, s]]`` for ``values`` of shape (B, N); index -1 reads row 0."""
        out: NDArray[Any] = values.reshape(-1)[self._scene_base + np.maximum(index, 0)]
        return out

    def _neighbours(self) -> tuple[IntArray, IntArray]:
        """``Road.neighbour_vehicles`` of every vehicle on every lane: (front, rear) rows,
        shape (B, N, lanes), -1 for none.

        A vehicle is on lane ``l`` when ``|y - y_l| <= W_lane / 2 + 1`` and
        ``-5 <= x < length + 5``. The leader is the nearest other vehicle on the lane with
        ``x_other >= x`` (the last row on a tie), the follower the nearest with
        ``x_other < x`` (the first row on a tie).
        """
        n = self.n_vehicles
        x = self.x
        if self._kernels is not None:  # the same rows, compiled (`marl_ribppo.sim.kernels`)
            shape = (x.shape[0], n, self.lane_count)
            front_k, rear_k = np.empty(shape, np.int64), np.empty(shape, np.int64)
            self._kernels.neighbours(
                x,
                self.y,
                self.lane_y,
                self.lane_width / 2 + NEIGHBOUR_MARGIN,
                -LANE_VEHICLE_LENGTH,
                self.road_length + LANE_VEHICLE_LENGTH,
                front_k,
                rear_k,
            )
            return front_k, rear_k
        lateral = self.y[:, :, None] - self.lane_y  # (B, N_other, L)
        on_lane = (np.abs(lateral) <= self.lane_width / 2 + NEIGHBOUR_MARGIN) & (
            (-LANE_VEHICLE_LENGTH <= x) & (x < self.road_length + LANE_VEHICLE_LENGTH)
        )[:, :, None]
        candidate = on_lane[:, None, :, :] & self._other  # (B, N_self, N_other, L)
        xs = x[:, :, None, None]
        xo = x[:, None, :, None]
        ahead = candidate & (xs <= xo)
        key = np.where(ahead, xo, np.inf)
        nearest = ahead & (key == key.min(axis=2, keepdims=True))
        front = n - 1 - np.argmax(nearest[:, :, ::-1, :], axis=2)
        front = np.where(ahead.any(axis=2), front, -1)
        behind = candidate & (xo < xs)
        key = np.where(behind, xo, -np.inf)
        nearest = behind & (key == key.max(axis=2, keepdims=True))
        rear = np.where(behind.any(axis=2), np.argmax(nearest, axis=2), -1)
        return front, rear

    def _idm(
        self, ego: IntArray, front: IntArray, seen_speed: FloatArray, driver: DriverArrays
    ) -> FloatArray:
        """``self.acceleration(ego_vehicle=ego, front_vehicle=front)`` reasoned by each row.

        ``ego`` and ``front`` are rows of shape (B, N, S) (-1: no vehicle; no ego gives 0);
        ``seen_speed[b, k, j]`` is the target speed row k sees vehicle j drive to; ``driver``
        the constants of the reasoning rows, broadcastable to (B, N, S).
        """
        speed = self._gather(self.speeds, ego)
        cos_e = self._gather(self._cos, ego)
        sin_e = self._gather(self._sin, ego)
        target = seen_speed.reshape(-1)[self._row_cells + np.maximum(ego, 0)]
        speed_f = self._gather(self.speeds, front)
        # (velocity - velocity_front) . direction, as np.dot of the 2-vectors
        dv = (speed * cos_e - speed_f * self._gather(self._cos, front)) * cos_e + (
            speed * sin_e - speed_f * self._gather(self._sin, front)
        ) * sin_e
        gap = self._gather(self.x, front) - self._gather(self.x, ego)
        acc = idm_acceleration(
            speed,
            target,
            gap,
            dv,
            speed_limit=self.speed_limit,
            comfort_acc_max=driver.comfort_acc_max,
            comfort_acc_min=driver.comfort_acc_min,
            distance_wanted=driver.distance_wanted,
            time_wanted=driver.time_wanted,
            delta=driver.delta,
            has_front=front >= 0,
        )
        out: FloatArray = np.where(ego >= 0, acc, 0.0)
        return out

    def _mobil(
        self,
        turn: BoolArray,
        candidates: IntArray,
        acc: dict[str, FloatArray],
    ) -> IntArray:
        """The target lane after ``change_lane_policy`` for the rows whose turn it is.

        For each side lane (left, then right: a right lane that passes wins), reachable
        (``|y - y_l| <= 2 W_lane`` and ``0 <= x < length + 5``) and with ``|v| >= 1``, MOBIL
        (``IDMVehicle.mobil``): with ``a`` IDM accelerations reasoned with this vehicle's
        constants, ``~`` the situation after the change and ``n``/``o`` the new/old
        followers, the change is made when it is safe, ``a~_n >= -b_safe``, and worth it::

            a~_self - a_self + p (a~_n - a_n + a~_o - a_o) >= a_threshold

        (``b_safe = lane_change_max_braking_imposed``, ``p = politeness``,
        ``a_threshold = lane_change_min_acc_gain``). ``acc`` holds those accelerations
        (`_act` computes them in one go).
        """
        exists = (candidates >= 0) & (candidates < self.lane_count)
        lateral = self.y[:, :, None] - self.lane_y[np.clip(candidates, 0, self.lane_count - 1)]
        x = self.x[:, :, None]
        reachable = (np.abs(lateral) <= 2 * self.lane_width) & (
            (0 <= x) & (x < self.road_length + LANE_VEHICLE_LENGTH)
        )
        moving = ~(np.abs(self.speeds) < MOBIL_MIN_SPEED)
        allowed = turn[:, :, None] & exists & reachable & moving[:, :, None]
        d = self.driver
        new_a, new_pred = acc["new_following"], acc["new_following_pred"]
        safe = ~(new_pred < -d.lane_change_max_braking_imposed[:, :, None])
        old_a, old_pred = acc["old_following"], acc["old_following_pred"]
        politeness = d.politeness[:, :, None]
        jerk = acc["self_pred"] - acc["self"] + politeness * (new_pred - new_a + old_pred - old_a)
        worth = ~(jerk < d.lane_change_min_acc_gain[:, :, None])
        change = allowed & safe & worth
        out: IntArray = np.where(
            change[..., 1],
            candidates[..., 1],
            np.where(change[..., 0], candidates[..., 0], self.target_lanes),
        )
        return out

    def _lane_change_policy(
        self, idm: BoolArray, candidates: IntArray, acc: dict[str, FloatArray]
    ) -> IntArray:
        """``IDMVehicle.change_lane_policy`` of every IDM row, in row order; new target lanes.

        A vehicle already changing lanes (lane != target lane) aborts, its target becoming
        its lane, when some other vehicle not in that target lane is heading for it and
        is ahead within the desired gap, ``0 < x_other - x < d*``. A vehicle in its target
        lane consults MOBIL (`_mobil`) once its timer exceeds ``LANE_CHANGE_DELAY``, which
        resets the timer. The abort test reads the other vehicles' target lanes as they
        stand at this vehicle's turn, so it runs row by row.
        """
        lane, old = self.lane, self.target_lanes
        deciding = idm & self.driver.enable_lane_change
        changing = deciding & (lane != old)
        turn = deciding & (lane == old) & (self.timer > LANE_CHANGE_DELAY)
        self.timer = np.where(turn, 0.0, self.timer)
        decided = self._mobil(turn, candidates, acc) if turn.any() else old
        if not changing.any():
            return decided
        n = self.n_vehicles
        d = self.driver
        speed = self.speeds[:, :, None]
        cos_s, sin_s = self._cos[:, :, None], self._sin[:, :, None]
        speed_o = self.speeds[:, None, :]
        dv = (speed * cos_s - speed_o * self._cos[:, None, :]) * cos_s + (
            speed * sin_s - speed_o * self._sin[:, None, :]
        ) * sin_s
        ab = -d.comfort_acc_max * d.comfort_acc_min
        d_star = (
            d.distance_wanted[:, :, None]
            + speed * d.time_wanted[:, :, None]
            + speed * dv / (2 * np.sqrt(ab))[:, :, None]
        )
        dist = self.x[:, None, :] - self.x[:, :, None]
        close = (0 < dist) & (dist < d_star) & self._other[..., 0]
        current = old.copy()
        for k in range(n):
            if changing[:, k].any():
                target = old[:, k : k + 1]
                blocked = close[:, k, :] & (lane != target) & (current == target)
                abort = changing[:, k] & blocked.any(axis=1)
                current[:, k] = np.where(abort, lane[:, k], decided[:, k])
            else:
                current[:, k] = decided[:, k]
        return current

    def _act(self) -> None:
        """``Road.act``: every vehicle's action for the coming frame (see the module doc).

        The IDM accelerations that MOBIL and the longitudinal control need are computed in
        one vectorised call (they depend on positions and speeds, fixed during the act):
        the new follower behind the leader / behind this vehicle on each side lane, the old
        follower behind this vehicle / behind the old leader, and this vehicle behind its
        leader on every lane.
        """
        lanes = self.lane_count
        self._cos = np.cos(self.heading)
        self._sin = np.sin(self.heading)
        alive = ~self.crashed
        idm = alive & (self.mode == IDM)
        if self._kernels is not None:
            self._act_compiled(alive, idm)
            return
        # An IDM vehicle drives to its IDM speed; set at its own turn, so a vehicle sees the
        # rows before it (and itself) updated and the rows after it not yet.
        seen_speed = np.where(
            self._before & idm[:, None, :],
            self.idm_speed[:, None, :],
            self.target_speed[:, None, :],
        )
        self.target_speed = np.where(idm, self.idm_speed, self.target_speed)

        front, rear = self._neighbours()
        lane = self.lane
        candidates = np.stack([lane - 1, lane + 1], axis=-1)  # (B, N, 2)
        cell = self._lane_cells
        side = cell + _clip(candidates, 0, lanes - 1)
        own = cell + lane[:, :, None]
        new_front, new_rear = front.reshape(-1)[side], rear.reshape(-1)[side]
        old_front, old_rear = front.reshape(-1)[own], rear.reshape(-1)[own]
        me = self._me
        me2 = np.concatenate([me, me], axis=2)
        ego = np.concatenate([new_rear, new_rear, old_rear, old_rear, *[me] * lanes], axis=2)
        lead = np.concatenate([new_front, me2, me, old_front, front], axis=2)
        acc_all = self._idm(ego, lead, seen_speed, self.driver.expand())
        behind_leader = acc_all[..., 6:]  # (B, N, L): this vehicle behind its leader on lane l
        acc = {
            "new_following": acc_all[..., 0:2],
            "new_following_pred": acc_all[..., 2:4],
            "old_following": acc_all[..., 4:5],
            "old_following_pred": acc_all[..., 5:6],
            "self": behind_leader.reshape(-1)[own],
            "self_pred": behind_leader.reshape(-1)[side],
        }
        self.target_lanes = self._lane_change_policy(idm, candidates, acc)
        target = self.target_lanes

        acc_lane = behind_leader.reshape(-1)[own[..., 0]]
        acc_target = behind_leader.reshape(-1)[cell[..., 0] + target]
        acc_idm = np.where((lane != target) & (acc_target < acc_lane), acc_target, acc_lane)
        acc_idm = _clip(acc_idm, -self.driver.acc_max, self.driver.acc_max)
        acc_track = KP_A * (self.target_speed - self.speeds)

        mode = self.mode
        action = np.where(
            mode == IDM, acc_idm, np.where(mode == TRACK, acc_track, self.held_acceleration)
        )
        floor = -self.speeds / self.frame_dt
        action = np.where(action < floor, floor, action)
        self.acceleration = np.where(alive, action, 0.0)
        self.steering = self._steering(alive)

    def _steering(self, alive: BoolArray) -> FloatArray:
        """Every row's steering for the frame: the lane controller towards its target lane
        (`steering_control`), the held angle in ``control`` mode, 0 for a wreck."""
        k = self._kernels
        if k is not None:
            # steering_control's arithmetic compiled, its arcsin / arctan / tan in numpy
            nz, sine = np.empty_like(self.y), np.empty_like(self.y)
            k.lateral_command(
                self.y, self.lane_y[self.target_lanes], self.speeds, KP_LATERAL, NOT_ZERO_EPS,
                nz, sine,
            )  # fmt: skip
            slip_sine = np.empty_like(self.y)
            k.heading_command(np.arcsin(sine), self.heading, self.length, nz, KP_HEADING,
                              np.pi, slip_sine)  # fmt: skip
            raw = np.arctan(2 * np.tan(np.arcsin(slip_sine)))
            steering = np.empty_like(raw)
            k.steering_finish(raw, self.mode, self.held_steering, alive, MAX_STEERING_ANGLE,
                              CONTROL, steering)  # fmt: skip
            return steering
        steer = steering_control(
            self.y - self.lane_y[self.target_lanes], self.heading, self.speeds, self.length
        )
        steer = np.where(self.mode == CONTROL, self.held_steering, steer)
        out: FloatArray = np.where(alive, steer, 0.0)
        return out

    def _act_compiled(self, alive: BoolArray, idm: BoolArray) -> None:
        """`_act` with the compiled kernels (`marl_ribppo.sim.kernels`): the IDM terms'
        gathers and bases, then numpy's ``power`` of them (the same call on the same arrays
        as `idm_acceleration`'s), then IDM, MOBIL, the aborts and the accelerations
        compiled, and the lane controller's trigonometry in numpy (`steering_control`)."""
        k = self._kernels
        assert k is not None
        d = self.driver
        front, rear = self._neighbours()
        cols = (*self.x.shape, 6 + self.lane_count)
        base_speed, base_gap = np.empty(cols), np.empty(cols)
        ego_rows, lead_rows = np.empty(cols, np.int64), np.empty(cols, np.int64)
        k.idm_bases(
            self.x,
            self.speeds,
            self._cos,
            self._sin,
            idm,
            self.idm_speed,
            self.target_speed,
            front,
            rear,
            self.lane,
            d.comfort_acc_max,
            d.comfort_acc_min,
            d.distance_wanted,
            d.time_wanted,
            self.speed_limit,
            ego_rows,
            lead_rows,
            base_speed,
            base_gap,
        )
        self.target_speed = np.where(idm, self.idm_speed, self.target_speed)
        power_speed = np.power(base_speed, d.delta[..., None])
        power_gap = np.power(base_gap, 2)
        acc_all = np.empty(cols)
        k.idm_finish(power_speed, power_gap, ego_rows, lead_rows, d.comfort_acc_max, acc_all)
        timer = self.timer.copy()
        target = np.empty_like(self.target_lanes)
        acceleration = np.empty_like(self.speeds)
        k.decide(
            acc_all,
            self.x,
            self.y,
            self.speeds,
            self._cos,
            self._sin,
            self.lane,
            self.target_lanes,
            timer,
            idm,
            alive,
            self.mode,
            self.target_speed,
            self.held_acceleration,
            d.enable_lane_change,
            d.acc_max,
            d.comfort_acc_max,
            d.comfort_acc_min,
            d.distance_wanted,
            d.time_wanted,
            d.politeness,
            d.lane_change_min_acc_gain,
            d.lane_change_max_braking_imposed,
            self.lane_y,
            self.lane_width,
            self.road_length + LANE_VEHICLE_LENGTH,
            LANE_CHANGE_DELAY,
            MOBIL_MIN_SPEED,
            KP_A,
            self.frame_dt,
            target,
            acceleration,
        )
        self.timer = timer
        self.target_lanes = target
        self.acceleration = acceleration
        self.steering = self._steering(alive)

    def _step(self) -> None:
        """``Road.step``'s vehicle part: clip the actions, integrate, update the lane."""
        dt = self.frame_dt
        self.timer = self.timer + dt
        k = self._kernels
        if k is not None:
            self._step_compiled(k, dt)
            return
        speed = self.speeds
        acc, steer = self.acceleration, self.steering
        wreck = -np.minimum(np.maximum(speed, 0.0) / dt, WRECK_DECELERATION)
        over = speed > MAX_SPEED
        cap = 1.0 * (MAX_SPEED - speed)
        acc = np.where(over & (cap < acc), cap, acc)
        low = 1.0 * (MIN_SPEED - speed)
        acc = np.where(~over & (speed < MIN_SPEED) & (low > acc), low, acc)
        acc = np.where(self.crashed, wreck, acc)
        steer = np.where(self.crashed, 0.0, steer)
        self.acceleration, self.steering = acc, steer

        x, y, self.heading, self.speeds = bicycle_step(
            self.x, self.y, self.heading, speed, acc, steer, self.length, dt
        )
        # a pending impulse moves the vehicle after its own motion, and wrecks it
        hit = self.has_impact
        self.x = np.where(hit, x + self.impact_x, x)
        self.y = np.where(hit, y + self.impact_y, y)
        self.crashed = self.crashed | hit
        self.has_impact = np.zeros_like(hit)
        self.lane = closest_lane(self.x, self.y, self.heading, self.lane_y, self.road_length)

    def _step_compiled(self, k: Any, dt: float) -> None:
        """`_step` with the compiled kernels: the clipping, then the bicycle model's
        trigonometry in numpy (`bicycle_step`'s calls, on the same arrays), then the Euler
        step, the impulses and `closest_lane` compiled."""
        acc, steer = np.empty_like(self.speeds), np.empty_like(self.speeds)
        k.step_clip(
            self.speeds, self.acceleration, self.steering, self.crashed, dt, MAX_SPEED,
            MIN_SPEED, WRECK_DECELERATION, acc, steer,
        )  # fmt: skip
        self.acceleration, self.steering = acc, steer
        beta = np.arctan(1 / 2 * np.tan(steer))
        course = self.heading + beta
        x, y, heading = np.empty_like(self.x), np.empty_like(self.y), np.empty_like(self.x)
        speeds, crashed = np.empty_like(self.speeds), np.empty_like(self.crashed)
        lane = np.empty_like(self.lane)
        k.step_move(
            self.x, self.y, self.heading, self.speeds, acc, np.cos(course), np.sin(course),
            np.sin(beta), self.length, dt, self.has_impact, self.impact_x, self.impact_y,
            self.crashed, self.lane_y, self.road_length, np.pi, x, y, heading, speeds,
            crashed, lane,
        )  # fmt: skip
        self.x, self.y, self.heading, self.speeds, self.crashed = x, y, heading, speeds, crashed
        self.has_impact = np.zeros_like(self.has_impact)
        self.lane = lane

    def _collide(self) -> None:
        """``Road.step``'s collision part: every pair ``i < j``, in order (see the module doc).

        A pair is tested only when its centres are closer than the mean of the diagonals
        plus ``v_i dt`` (highway-env's spherical pre-check).
        """
        n = self.n_vehicles
        if n < 2:
            return
        dt = self.frame_dt
        i, j = self._pairs
        if self._kernels is not None:  # the same pairs, compiled (`marl_ribppo.sim.kernels`)
            crashed = self.crashed.copy()  # a new array, as below: states may view the old
            self._kernels.collide(
                self.x,
                self.y,
                np.cos(self.heading),
                np.sin(self.heading),
                self.speeds,
                self.length,
                self.width,
                self.diagonal,
                i,
                j,
                dt,
                crashed,
                self.impact_x,
                self.impact_y,
                self.has_impact,
            )
            self.crashed = crashed
            return
        dx = self.x[:, j] - self.x[:, i]
        dy = self.y[:, j] - self.y[:, i]
        reach = (self.diagonal[:, i] + self.diagonal[:, j]) / 2 + self.speeds[:, i] * dt
        near = ~(np.sqrt(dx * dx + dy * dy) > reach)
        tested = np.flatnonzero(near.any(axis=0))  # pairs near in some scene, in order
        if tested.size == 0:
            return
        i, j, near = i[tested], j[tested], near[:, tested]
        cx, cy = rectangle_corners(self.x, self.y, self.heading, self.length, self.width)
        c, s = np.cos(self.heading), np.sin(self.heading)
        vx = self.speeds * c * dt
        vy = self.speeds * s * dt
        inter, will, tx, ty = sat_collisions(
            cx[:, i], cy[:, i], cx[:, j], cy[:, j], (vx[:, i], vy[:, i]), (vx[:, j], vy[:, j])
        )
        inter &= near
        will &= near
        if inter.any():
            crashed = self.crashed.copy()
            for p in np.flatnonzero(inter.any(axis=0)):
                crashed[:, i[p]] |= inter[:, p]
                crashed[:, j[p]] |= inter[:, p]
            self.crashed = crashed
        if will.any():
            for p in np.flatnonzero(will.any(axis=0)):
                w = will[:, p]
                a, o = i[p], j[p]
                self.impact_x[:, a] = np.where(w, tx[:, p] / 2, self.impact_x[:, a])
                self.impact_y[:, a] = np.where(w, ty[:, p] / 2, self.impact_y[:, a])
                self.impact_x[:, o] = np.where(w, -tx[:, p] / 2, self.impact_x[:, o])
                self.impact_y[:, o] = np.where(w, -ty[:, p] / 2, self.impact_y[:, o])
                self.has_impact[:, a] |= w
                self.has_impact[:, o] |= w

    # ----------------------------------------------------------------- reading

    def traffic_state(self, b: int) -> TrafficState:
        """Scene ``b`` as a `TrafficState` (``HighwayBackend.traffic_state``'s layout; ``ax``
        is the acceleration last applied)."""
        heading = self.heading[b]
        speed = self.speeds[b]
        return TrafficState.trusted(
            x=self.x[b],
            y=self.y[b],
            vx=speed * np.cos(heading),
            vy=speed * np.sin(heading),
            heading=heading,
            length=self.length[b],
            width=self.width[b],
            ax=self.acceleration[b],
            crashed=self.crashed[b],
            lane_count=self.lane_count,
            lane_width=self.lane_width,
            time=int(self.scene_frames[b]) * self.frame_dt,
        )

    def snapshot(self) -> TrafficBatch:
        """Every scene as one `TrafficBatch`: row ``b`` is `traffic_state` ``(b)``'s state,
        computed by the same elementwise operations on the whole (B, N) arrays."""
        heading = self.heading
        speed = self.speeds
        return TrafficBatch.trusted(
            x=self.x,
            y=self.y,
            vx=speed * np.cos(heading),
            vy=speed * np.sin(heading),
            heading=heading,
            length=self.length,
            width=self.width,
            ax=self.acceleration,
            crashed=self.crashed,
            time=np.multiply(self.scene_frames, self.frame_dt, dtype=np.float64),
            lane_count=self.lane_count,
            lane_width=self.lane_width,
        )

    def speed(self, b: int, row: int) -> float:
        """Speed [m/s] of vehicle ``row`` of scene ``b`` along its heading."""
        return float(self.speeds[b, row])

    def target_lane(self, b: int, row: int) -> int:
        """The lane vehicle ``row`` of scene ``b`` is heading for."""
        return int(self.target_lanes[b, row])
