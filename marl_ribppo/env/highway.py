"""The highway-env simulator behind the `marl_ribppo.env.backend.Backend` interface.

This is the only module of the env that holds highway-env objects (the renderer draws
them). It uses highway-env's road, lane and vehicle models (kinematic bicycle, IDM, MOBIL,
lane and speed controllers, polygon collision checks for every pair of vehicles) but not
its ``AbstractEnv``: observations, rewards and terminations are computed by the env in
numpy, which is what makes a multi-agent step cheap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from marl_ribppo.actions import Action
from marl_ribppo.env.backend import ROLE_COLORS, Spawn
from marl_ribppo.hdv import Accelerate, Command, Control, FollowIDM, IDMParams, Meta, Track
from marl_ribppo.state import TrafficState
from marl_ribppo.vehicle import MAX_SPEED

NODES = ("0", "1")
WRECK_DECELERATION = 10.0  # [m/s^2] how hard a crashed vehicle comes to a stop


def lane_index(lane: int) -> tuple[str, str, int]:
    return (NODES[0], NODES[1], int(lane))


def road_network(
    lane_count: int, lane_width: float, length: float, speed_limit: float
) -> RoadNetwork:
    """The straight road: lane ``i``'s centre line at ``y = i * lane_width`` from ``x = 0``
    to ``length``, solid outer lines, striped lines between lanes."""
    network = RoadNetwork()
    for i in range(lane_count):
        line_types = (
            LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
            LineType.CONTINUOUS_LINE if i == lane_count - 1 else LineType.NONE,
        )
        network.add_lane(
            NODES[0],
            NODES[1],
            StraightLane(
                [0.0, i * lane_width],
                [length, i * lane_width],
                width=lane_width,
                line_types=line_types,
                speed_limit=speed_limit,
            ),
        )
    return network


class SimVehicle(IDMVehicle):
    """A highway-env vehicle that switches between IDM/MOBIL and commanded control.

    ``mode`` is one of ``idm`` (IDMVehicle's own act: IDM plus MOBIL), ``track`` (highway-env's
    speed and lane controllers towards ``target_speed`` and ``target_lane_index``),
    ``accel`` (a held acceleration, steering by the lane controller) and ``control`` (held
    acceleration and steering). Whatever the mode, the speed never goes below zero: the
    vehicle stops rather than reverses.
    """

    def __init__(
        self,
        road: Road,
        position: Sequence[float],
        speed: float,
        idm: IDMParams,
        frame_dt: float,
    ) -> None:
        super().__init__(road, np.array(position, dtype=float), heading=0.0, speed=speed)
        self.frame_dt = frame_dt
        self.mode = "idm"
        self.held_acceleration = 0.0
        self.held_steering = 0.0
        self.configure_idm(idm, speed)

    def configure_idm(self, idm: IDMParams, speed: float) -> None:
        """Per-vehicle IDM/MOBIL constants (instance attributes shadow the class ones)."""
        self.idm_speed = float(idm.target_speed if idm.target_speed is not None else speed)
        self.target_speed = self.idm_speed
        self.ACC_MAX = idm.acc_max
        self.COMFORT_ACC_MAX = idm.comfort_acc_max
        self.COMFORT_ACC_MIN = idm.comfort_acc_min
        self.DISTANCE_WANTED = idm.distance_wanted
        self.TIME_WANTED = idm.time_wanted
        self.DELTA = idm.delta
        self.POLITENESS = idm.politeness
        self.LANE_CHANGE_MIN_ACC_GAIN = idm.lane_change_min_acc_gain
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = idm.lane_change_max_braking_imposed
        self.enable_lane_change = idm.enable_lane_change

    @property
    def target_lane(self) -> int:
        return int(self.target_lane_index[2])

    def set_target_lane(self, lane: int) -> bool:
        """Move the target lane (clipped to the road); True when it changed."""
        lanes = len(self.road.network.graph[NODES[0]][NODES[1]])
        lane = int(np.clip(lane, 0, lanes - 1))
        changed = lane != self.target_lane
        self.target_lane_index = lane_index(lane)
        return changed

    def apply(self, command: Command) -> None:
        """Hold ``command`` until the next one (called once per policy step)."""
        if isinstance(command, FollowIDM):
            if self.mode != "idm":
                self.target_lane_index = self.lane_index
            self.mode = "idm"
        elif isinstance(command, Meta):
            if self.mode == "idm":
                self.target_speed = self.speed
            action = command.action
            if action is Action.FASTER:
                self.target_speed = min(self.target_speed + self.DELTA_SPEED, MAX_SPEED)
            elif action is Action.SLOWER:
                self.target_speed = max(self.target_speed - self.DELTA_SPEED, 0.0)
            elif action.is_lane_change:
                self.set_target_lane(self.target_lane + action.lane_delta)
            self.mode = "track"
        elif isinstance(command, Track):
            self.target_speed = float(command.speed)
            self.set_target_lane(command.lane)
            self.mode = "track"
        elif isinstance(command, Accelerate):
            self.held_acceleration = float(command.acceleration)
            if command.lane is not None:
                self.set_target_lane(command.lane)
            self.mode = "accel"
        elif isinstance(command, Control):
            self.held_acceleration = float(command.acceleration)
            self.held_steering = float(command.steering)
            self.mode = "control"
        else:  # pragma: no cover - the Command union is closed
            raise TypeError(f"unknown command {command!r}")

    def clip_actions(self) -> None:
        if not self.crashed:
            super().clip_actions()
            return
        # A wreck brakes at WRECK_DECELERATION to a standstill and stays there (highway-env's
        # own rule, acceleration = -speed, only decays exponentially).
        self.action = {
            "steering": 0.0,
            "acceleration": -min(max(self.speed, 0.0) / self.frame_dt, WRECK_DECELERATION),
        }

    def act(self, action: dict | str | None = None) -> None:
        if self.crashed:
            Vehicle.act(self, {"steering": 0.0, "acceleration": 0.0})
            return
        if self.mode == "idm":
            self.target_speed = self.idm_speed
            IDMVehicle.act(self)
        elif self.mode == "track":
            ControlledVehicle.act(self)
        else:
            if self.mode == "accel":
                steering = float(
                    np.clip(
                        self.steering_control(self.target_lane_index),
                        -self.MAX_STEERING_ANGLE,
                        self.MAX_STEERING_ANGLE,
                    )
                )
            else:
                steering = self.held_steering
            Vehicle.act(self, {"steering": steering, "acceleration": self.held_acceleration})
        acc = float(self.action["acceleration"])
        floor = -self.speed / self.frame_dt
        if acc < floor:
            self.action["acceleration"] = floor


class HighwayBackend:
    """A straight multi-lane highway on highway-env's models (a `Backend`).

    Row 0 of `traffic_state` is the first spawned vehicle (the ego); rows keep the spawn
    order for the whole episode.
    """

    def __init__(
        self,
        lane_count: int,
        lane_width: float,
        length: float,
        speed_limit: float,
        simulation_frequency: int,
    ) -> None:
        self.lane_count = lane_count
        self.lane_width = lane_width
        self.frame_dt = 1.0 / simulation_frequency
        self.network = road_network(lane_count, lane_width, length, speed_limit)
        self.road = Road(network=self.network, np_random=np.random.RandomState(0))
        self.vehicles: list[SimVehicle] = []
        self.frames = 0

    def reset(self, spawns: Sequence[Spawn], seed: int) -> TrafficState:
        """Replace every vehicle with the given spawns; the first is the ego."""
        self.road = Road(network=self.network, np_random=np.random.RandomState(seed))
        self.vehicles = []
        for spawn in spawns:
            v = SimVehicle(
                self.road,
                [spawn.x, spawn.lane * self.lane_width],
                spawn.speed,
                spawn.idm,
                self.frame_dt,
            )
            v.check_collisions = True
            v.color = ROLE_COLORS[spawn.role]
            self.vehicles.append(v)
        self.road.vehicles = list(self.vehicles)
        self.frames = 0
        return self.traffic_state()

    def apply(self, commands: Sequence[Command | None]) -> None:
        """Give each vehicle (by row) its command for the coming policy step (None: keep)."""
        for vehicle, command in zip(self.vehicles, commands, strict=True):
            if command is not None:
                vehicle.apply(command)

    def step_frames(self, frames: int) -> None:
        """Advance the simulation by ``frames`` frames of ``frame_dt`` seconds."""
        for _ in range(frames):
            self.road.act()
            self.road.step(self.frame_dt)
            self.frames += 1

    def speed(self, row: int) -> float:
        """Speed [m/s] of the vehicle in ``row`` along its heading (the MPC's input)."""
        return float(self.vehicles[row].speed)

    def target_lane(self, row: int) -> int:
        """The lane the vehicle's lane controller is heading for."""
        return self.vehicles[row].target_lane

    @property
    def time(self) -> float:
        """Simulated time since reset [s] (frames times the frame period, no drift)."""
        return self.frames * self.frame_dt

    def traffic_state(self) -> TrafficState:
        vs = self.vehicles
        pos = np.array([v.position for v in vs], dtype=np.float64)
        speed = np.array([v.speed for v in vs], dtype=np.float64)
        heading = np.array([v.heading for v in vs], dtype=np.float64)
        return TrafficState(
            x=pos[:, 0],
            y=pos[:, 1],
            vx=speed * np.cos(heading),
            vy=speed * np.sin(heading),
            heading=heading,
            length=np.array([v.LENGTH for v in vs]),
            width=np.array([v.WIDTH for v in vs]),
            ax=np.array([float(v.action.get("acceleration", 0.0)) for v in vs]),
            crashed=np.array([v.crashed for v in vs], dtype=bool),
            lane_count=self.lane_count,
            lane_width=self.lane_width,
            time=self.time,
        )
