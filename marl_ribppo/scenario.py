"""Scenarios: TOML files loaded into frozen dataclasses and validated on load.

A scenario file has top-level keys for the road and the clock, an ``[ego]`` table, optional
``[observation]``, ``[reward]`` and ``[mpc]`` tables, and one ``[[hdv]]`` table per HDV::

    name = "normal"
    lane_count = 3
    duration = 40.0            # [s]

    [ego]
    lane = 1
    speed = [22.0, 24.0]       # [m/s], drawn uniformly per episode

    [[hdv]]
    lane = 1
    x = [25.0, 35.0]           # [m] ahead of the ego's start, drawn per episode
    speed = [20.0, 22.0]
    policy = "idm"             # or "external", "cut_in", "brake_check", ...
    params = {}                # the policy's own parameters
    idm = { time_wanted = 1.5 } # the driver model used whenever the HDV follows IDM/MOBIL

A value written ``[low, high]`` is a range drawn uniformly at every reset; a single number is
fixed. Every error is one `ScenarioError` line naming the file, the key and the problem, and
surfaces when the scenario is loaded (so when the env is built, never at reset).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    deep_merge,
    from_mapping,
    nearest_key,
    param,
    to_mapping,
)
from marl_ribppo.hdv import IDMParams, policy_names, validate_policy_params
from marl_ribppo.mpc.params import MPCParams
from marl_ribppo.observations import CHANNELS, ObservationConfig, RasterConfig
from marl_ribppo.reward import RewardWeights
from marl_ribppo.risk import RiskParams
from marl_ribppo.shield import ShieldParams
from marl_ribppo.vehicle import DEFAULT_LENGTH, MAX_SPEED

Range = tuple[float, float]


class ScenarioError(ConfigError):
    """A scenario file or override is invalid; the message is one line naming the problem."""


MAX_HDVS = 64
"""Most HDVs a scenario may hold (the collision checks are pairwise)."""
MAX_IMAGE_PIXELS = 16_384
"""Most pixels of one image frame (H x W): with the 16-frame stack and 4 channels an
observation stays within 4 MB of float32 (the default image is 32 x 90)."""


@dataclass(frozen=True)
class EgoConfig:
    """The ego vehicle (row 0) and its longitudinal MPC."""

    lane: int = param(1, lo=0)
    """Starting lane index."""
    x: float = param(100.0, lo=0.0, unit="m")
    """Starting longitudinal position [m] (HDV positions are offsets from it)."""
    speed: Range = param((22.0, 24.0), lo=0.0, hi=MAX_SPEED, unit="m/s")
    """Initial speed [m/s], drawn per episode."""
    desired_speed: Range = param((23.0, 25.0), lo=0.0, hi=MAX_SPEED, unit="m/s")
    """Desired speed the MPC tracks [m/s], drawn per episode (paper Section VII: 23-25)."""
    max_speed: float = param(MAX_SPEED, lo=1.0, hi=60.0, unit="m/s")
    """Largest target speed FASTER can reach [m/s]."""
    speed_step: float = param(2.0, lo=0.1, hi=10.0, unit="m/s")
    """Change of the MPC's target speed per FASTER / SLOWER [m/s]."""
    speed_step_from: str = param("target", choices=("target", "speed"))
    """What FASTER / SLOWER step from: the current target speed ("target": repeated FASTER
    winds the target up ahead of the speed, and as many SLOWER unwind it) or the ego's speed
    ("speed": the new target is the speed plus or minus ``speed_step``, as highway-env's
    MDPVehicle steps from the index of its current speed)."""
    action: str = param("discrete", choices=("discrete", "continuous"))
    """Ego actions: the five meta-actions, or normalised (acceleration, steering) in [-1, 1]^2."""
    observation: str = param("kinematics", choices=("kinematics", "risk_image", "scene_image"))
    """Observation of the ego: the kinematics vector, the top-down image with the hybrid-risk
    channel (road, ego, hdv, risk), or the scene-only image (road, ego, hdv); see [image]."""
    front_gap_constraint: bool = True
    """Whether the MPC keeps a safe front gap (part of the ego's safety stack)."""


@dataclass(frozen=True)
class HDVConfig:
    """One human-driven vehicle. Its row in `TrafficState` is its index in the file plus 1."""

    lane: int = param(0, lo=0)
    """Starting lane index."""
    x: Range = param((30.0, 30.0), lo=-1000.0, hi=1000.0, unit="m")
    """Starting position relative to the ego's start [m] (positive: ahead)."""
    speed: Range = param((22.0, 22.0), lo=0.0, hi=MAX_SPEED, unit="m/s")
    """Initial speed [m/s]; the IDM desired speed too unless ``idm.target_speed`` is set."""
    policy: str = "idm"
    """Driver: "idm", "external" (an agent), or a scripted manoeuvre (see `policy_names`)."""
    params: dict[str, Any] = param(default_factory=dict)
    """Parameters of the policy (validated against its parameter class)."""
    idm: IDMParams = param(default_factory=IDMParams)
    """Driver model whenever this HDV follows IDM/MOBIL."""

    def __post_init__(self) -> None:
        check_bounds(self, "hdv")
        names = policy_names()
        if self.policy not in names:
            raise ScenarioError(
                f"policy: unknown HDV policy {self.policy!r}"
                f"{nearest_key(self.policy, names).replace('keys', 'policies')}"
            )
        object.__setattr__(self, "params", validate_policy_params(self.policy, self.params))


SHIELD_MODES = ("off", "replace", "mask")
SIMULATORS = ("highway", "numpy")
"""The simulators behind the env: highway-env's objects (`marl_ribppo.env.highway`, the
reference) or the pure-numpy re-implementation of its models (`marl_ribppo.sim`)."""
STARTS = ("any", "plausible")
"""How a scenario's HDVs may start (`ScenarioConfig.start`)."""


@dataclass(frozen=True)
class ShieldConfig:
    """The safety shield in the ego's stack (see docs/shield.md).

    ``mode``: ``off``; ``replace`` (every ego meta-action passes through the shield, a vetoed
    one is replaced by its fallback); ``mask`` (as ``replace``, and the mask of allowed
    actions is published in ``infos["ego_0"]["action_mask"]`` as int8 so a learner samples
    only allowed actions). ``params`` are `ShieldParams` fields; the risk field is the
    scenario's ``[risk]`` table, its one home.
    """

    mode: str = param("off", choices=SHIELD_MODES)
    params: dict[str, Any] = param(default_factory=dict)


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario: road, clock, ego, HDVs, observation, reward and MPC."""

    name: str = "custom"
    description: str = ""
    simulator: str = param("highway", choices=SIMULATORS)
    """What steps the road: "highway" (highway-env's vehicles, the reference) or "numpy"
    (`marl_ribppo.sim.NumpyBackend`, the same trajectories without highway-env objects)."""
    lane_count: int = param(3, lo=1, hi=8)
    lane_width: float = param(4.0, lo=2.5, hi=6.0, unit="m")
    road_length: float = param(5000.0, lo=100.0, hi=100000.0, unit="m")
    speed_limit: float = param(30.0, lo=1.0, hi=60.0, unit="m/s")
    simulation_frequency: int = param(10, lo=1, hi=100, unit="Hz")
    policy_frequency: int = param(2, lo=1, hi=100, unit="Hz")
    duration: float = param(40.0, lo=0.0, lo_open=True, hi=3600.0, unit="s")
    """Episode length [s]; all agents are truncated when it runs out."""
    goal_distance: float = param(0.0, lo=0.0, unit="m")
    """Distance the ego must travel to succeed [m]; 0 for no goal."""
    start: str = param("any", choices=STARTS)
    """``any``: every HDV spawns as drawn; ``plausible``: an HDV drawn ahead in the ego's
    lane closer than the ego's fail-safe distance (`marl_ribppo.safety.SafetyModel.
    start_is_plausible`: braking at once it could not stop behind a vehicle that brakes
    hard) is drawn again, so that no episode begins with a contact that no driving can
    avoid (the learned adversaries' ``free`` scene)."""
    hdv_action: str = param("discrete", choices=("discrete", "continuous"))
    """Actions of HDV agents: meta-actions, or normalised (acceleration, steering)."""
    ego: EgoConfig = param(default_factory=EgoConfig)
    hdv: tuple[HDVConfig, ...] = ()
    """The HDVs (at most `MAX_HDVS`); HDV ``i`` is row ``i + 1`` of the TrafficState."""
    observation: ObservationConfig = param(default_factory=ObservationConfig)
    reward: RewardWeights = param(default_factory=RewardWeights)
    """Weights of the ego's step reward components (see marl_ribppo.reward)."""
    mpc: MPCParams = param(default_factory=MPCParams)
    """The ego's MPC; its ``dt`` is always set to the policy period."""
    risk: RiskParams = param(default_factory=RiskParams)
    """The hybrid risk field (the one home of its weights)."""
    image: RasterConfig = param(default_factory=RasterConfig)
    """Extent, resolution, frame stack and risk scaling of the ego's image observations.
    Its channels follow ``ego.observation`` and cannot be set here."""
    shield: ShieldConfig = param(default_factory=ShieldConfig)
    """The ego's safety shield (off by default)."""
    risk_threshold: float = param(0.5, lo=0.0)
    """Ego risk above which a step counts as time in a risky area (see docs/risk_field.md)."""

    def __post_init__(self) -> None:
        check_bounds(self, "scenario")
        if self.simulation_frequency % self.policy_frequency:
            raise ScenarioError(
                f"policy_frequency ({self.policy_frequency} Hz) must divide "
                f"simulation_frequency ({self.simulation_frequency} Hz)"
            )
        if len(self.hdv) > MAX_HDVS:
            raise ScenarioError(f"hdv: at most {MAX_HDVS} HDVs, got {len(self.hdv)}")
        if self.ego.x >= self.road_length:
            raise ScenarioError(
                f"ego.x: the ego starts at {self.ego.x:g} m, beyond the {self.road_length:g} m "
                "road (road_length)"
            )
        height = self.image.height_px(self.lane_count, self.lane_width)
        if height * self.image.width_px > MAX_IMAGE_PIXELS:
            raise ScenarioError(
                f"image: a frame of {height} x {self.image.width_px} pixels exceeds "
                f"{MAX_IMAGE_PIXELS} (make ahead / behind shorter or res_x / res_y coarser)"
            )
        if self.ego.lane >= self.lane_count:
            raise ScenarioError(
                f"ego.lane: must be in [0, {self.lane_count - 1}] for {self.lane_count} lanes, "
                f"got {self.ego.lane}"
            )
        for i, hdv in enumerate(self.hdv):
            if hdv.lane >= self.lane_count:
                raise ScenarioError(
                    f"hdv[{i}].lane: must be in [0, {self.lane_count - 1}] for "
                    f"{self.lane_count} lanes, got {hdv.lane}"
                )
            if self.ego.x + hdv.x[0] < 0 or self.ego.x + hdv.x[1] > self.road_length:
                raise ScenarioError(
                    f"hdv[{i}].x: offsets {list(hdv.x)} m put the vehicle off the "
                    f"{self.road_length:g} m road (ego starts at {self.ego.x:g} m)"
                )
        if self.start == "plausible":
            self._check_plausible_start()
        if self.image.channels != CHANNELS:
            raise ScenarioError(
                "image.channels: the channels follow ego.observation (risk_image: road, ego, "
                "hdv, risk; scene_image: road, ego, hdv) and cannot be set in [image]"
            )
        if "risk" in self.shield.params:
            raise ScenarioError(
                "shield.params.risk: the shield uses the scenario's [risk] table; set it there"
            )
        try:
            shield = self.shield_params  # validates the parameters now, not at reset
            if self.shield.mode != "off" and shield.lane_keeping == "invariant":
                idm_accel = max((h.idm.comfort_acc_max for h in self.hdv), default=0.0)
                shield.model.check_vehicle_limits(self.mpc.a_min, idm_accel)
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
        if self.shield.mode != "off" and self.ego.action == "continuous":
            raise ScenarioError(
                "shield.mode: the shield checks meta-actions; it needs ego.action = 'discrete'"
            )
        dt = 1.0 / self.policy_frequency
        if self.mpc.dt != dt:
            object.__setattr__(self, "mpc", dataclasses.replace(self.mpc, dt=dt))
        self._check_spawn_overlap()

    def _check_spawn_overlap(self) -> None:
        """Reject scenarios where two vehicles of one lane can spawn overlapping.

        Positions are drawn from ranges, so the check is on the worst case: the closest the
        two ranges allow must leave at least one vehicle length between the centres.
        """
        length = 5.0  # [m] highway-env's vehicle length, the one every vehicle here has
        spans = [("ego", self.ego.lane, (0.0, 0.0))]
        spans += [(f"hdv[{i}]", h.lane, h.x) for i, h in enumerate(self.hdv)]
        for a in range(len(spans)):
            for b in range(a + 1, len(spans)):
                name_a, lane_a, (lo_a, hi_a) = spans[a]
                name_b, lane_b, (lo_b, hi_b) = spans[b]
                if lane_a != lane_b:
                    continue
                closest = max(lo_b - hi_a, lo_a - hi_b, 0.0)
                if closest < length:
                    raise ScenarioError(
                        f"{name_a} and {name_b} can overlap at spawn in lane {lane_a}: their x "
                        f"offsets [{lo_a:g}, {hi_a:g}] and [{lo_b:g}, {hi_b:g}] m come within "
                        f"{closest:g} m, less than the {length:g} m vehicle length"
                    )

    @property
    def frames_per_step(self) -> int:
        """Simulation frames per policy step."""
        return self.simulation_frequency // self.policy_frequency

    @property
    def external_hdvs(self) -> tuple[int, ...]:
        """Indices (in ``hdv``) of the HDVs that are agents."""
        return tuple(i for i, h in enumerate(self.hdv) if h.policy == "external")

    def _check_plausible_start(self) -> None:
        """Refuse a ``start = "plausible"`` scenario with an HDV that can never be drawn
        at a plausible start (its farthest, fastest draw against the slowest ego)."""
        model = self.shield_params.model
        for i, hdv in enumerate(self.hdv):
            if hdv.lane != self.ego.lane or hdv.x[1] <= 0.0:
                continue
            if hdv.x[1] < least_plausible_offset(model, self.ego.speed[0], hdv.speed[1]):
                raise ScenarioError(
                    f"hdv[{i}]: start = 'plausible', but no draw of x {list(hdv.x)} m and "
                    f"speed {list(hdv.speed)} m/s leaves the ego (from {self.ego.speed[0]:g} "
                    f"m/s) its fail-safe distance of "
                    f"{float(model.fail_safe_gap(self.ego.speed[0], hdv.speed[1])):.1f} m"
                )

    @property
    def shield_params(self) -> ShieldParams:
        """The shield's parameters, holding this scenario's RiskParams."""
        # The invariant rule looks one policy step ahead: the step is the scenario's.
        step = {"step": 1.0 / self.policy_frequency}
        return from_mapping(
            ShieldParams, {**step, **self.shield.params, "risk": self.risk}, "shield.params"
        )

    @property
    def ego_raster(self) -> RasterConfig:
        """The image configuration of the ego's observation (channels by observation type)."""
        if self.ego.observation == "scene_image":
            return dataclasses.replace(self.image, channels=("road", "ego", "hdv"))
        return self.image

    def to_dict(self) -> dict[str, Any]:
        """A TOML-compatible dict that `scenario_from_dict` turns back into this config."""
        mapping: dict[str, Any] = to_mapping(self)
        mapping["image"].pop("channels", None)
        return mapping

    def with_hdv_policy(self, policy: str) -> ScenarioConfig:
        """A copy with every HDV's policy replaced (see `with_hdv_policy_for`)."""
        return self.with_hdv_policy_for(tuple(range(len(self.hdv))), policy)

    def with_hdv_policy_for(self, indices: tuple[int, ...], policy: str) -> ScenarioConfig:
        """A copy where the HDVs at ``indices`` get ``policy``.

        An HDV that already has that policy keeps its parameters; the others get the
        policy's defaults.
        """
        hdvs = tuple(
            dataclasses.replace(h, policy=policy, params={})
            if i in indices and h.policy != policy
            else h
            for i, h in enumerate(self.hdv)
        )
        return dataclasses.replace(self, hdv=hdvs)


def safety_overrides(shield: str, front_gap: bool) -> dict[str, Any]:
    """Scenario overrides of the ego's safety stack, its two layers set separately.

    ``shield`` is the shield's mode (one of `SHIELD_MODES`); ``front_gap`` switches the
    MPC's front-gap constraint. Every command that switches the safety stack (simulate,
    train, evaluate, falsify) builds its overrides here.
    """
    if shield not in SHIELD_MODES:
        raise ScenarioError(
            f"shield: must be one of {', '.join(repr(m) for m in SHIELD_MODES)}, got {shield!r}"
        )
    return {"shield": {"mode": shield}, "ego": {"front_gap_constraint": bool(front_gap)}}


def simulator_overrides(simulator: str | None) -> dict[str, Any]:
    """The scenario override of a ``--simulator`` flag: none for None (as the scenario
    says), else ``{"simulator": simulator}`` (one of `SIMULATORS`)."""
    if simulator is None:
        return {}
    if simulator not in SIMULATORS:
        raise ScenarioError(
            f"simulator: must be one of {', '.join(repr(s) for s in SIMULATORS)}, got {simulator!r}"
        )
    return {"simulator": simulator}


def _scenario_dirs() -> list[Path]:
    """Where shipped scenarios live: inside the wheel, or the checkout's ``scenarios/``."""
    dirs = []
    try:
        packaged = resources.files("marl_ribppo").joinpath("scenarios")
        if packaged.is_dir():
            dirs.append(Path(str(packaged)))
    except (ModuleNotFoundError, NotADirectoryError):  # pragma: no cover - odd installs
        pass
    checkout = Path(__file__).resolve().parent.parent / "scenarios"
    if checkout.is_dir():
        dirs.append(checkout)
    return dirs


def list_scenarios() -> dict[str, Path]:
    """Shipped scenario names and their files."""
    found: dict[str, Path] = {}
    for d in _scenario_dirs():
        for path in sorted(d.glob("*.toml")):
            found.setdefault(path.stem, path)
    return dict(sorted(found.items()))


def scenario_from_dict(data: Mapping[str, Any], source: str = "scenario") -> ScenarioConfig:
    """Validate a parsed scenario; every problem is one `ScenarioError` naming ``source``."""
    data = dict(data)
    if "hdv" in data:
        hdvs = data["hdv"]
        if isinstance(hdvs, Mapping):
            hdvs = [hdvs]
        if not isinstance(hdvs, list | tuple):
            raise ScenarioError(f"{source}: hdv: must be an array of tables ([[hdv]])")
        data["hdv"] = list(hdvs)
    try:
        hdv_items = data.pop("hdv", [])
        hdv_configs = []
        for i, item in enumerate(hdv_items):
            try:
                hdv_configs.append(from_mapping(HDVConfig, item, f"hdv[{i}]"))
            except ConfigError as exc:
                msg = str(exc)
                if not msg.startswith(f"hdv[{i}]"):
                    msg = f"hdv[{i}].{msg}"
                raise ScenarioError(msg) from None
        data["hdv"] = tuple(hdv_configs)
        config = from_mapping(ScenarioConfig, data)
    except ConfigError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return config


def load_scenario(
    scenario: str | os.PathLike[str] | ScenarioConfig | Mapping[str, Any] = "normal",
    **overrides: Any,
) -> ScenarioConfig:
    """Resolve a scenario given by shipped name, path, dict or config, then apply overrides.

    A string is a path when it ends in ``.toml`` or contains a path separator; otherwise it
    is the name of a shipped scenario. Overrides are scenario keys (nested tables as dicts,
    merged into the file's), validated exactly like the file.
    """
    if not isinstance(scenario, str | os.PathLike | ScenarioConfig | Mapping):
        raise ScenarioError(
            f"scenario: must be a shipped scenario name, a TOML path, a mapping or a "
            f"ScenarioConfig, got {type(scenario).__name__} {scenario!r}"
        )
    if isinstance(scenario, ScenarioConfig):
        if not overrides:
            return scenario
        return scenario_from_dict(deep_merge(scenario.to_dict(), overrides), scenario.name)
    if isinstance(scenario, Mapping):
        return scenario_from_dict(deep_merge(dict(scenario), overrides), "scenario")
    text = os.fspath(scenario)
    if text.endswith(".toml") or os.sep in text or "/" in text:
        path = Path(text)
        source = str(path)
        if path.is_dir():
            raise ScenarioError(f"{source}: is a directory, not a scenario file")
        if not path.is_file():
            raise ScenarioError(f"{source}: scenario file not found")
    else:
        shipped = list_scenarios()
        if text not in shipped:
            hint = nearest_key(text, list(shipped)).replace("valid keys", "shipped scenarios")
            raise ScenarioError(f"unknown scenario {text!r}{hint}")
        path = shipped[text]
        source = f"{path.name}"
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: malformed TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot read scenario file: {exc}") from None
    raw.setdefault("name", path.stem)
    return scenario_from_dict(deep_merge(raw, overrides), source)


def least_plausible_offset(model: Any, ego_speed: float, hdv_speed: float) -> float:
    """The smallest centre offset [m] ahead of the ego at which an HDV in its lane starts
    plausibly (``model``, a `marl_ribppo.safety.SafetyModel`): one vehicle length (every
    vehicle is `DEFAULT_LENGTH` long) plus the ego's fail-safe distance, the bumper gap
    `SafetyModel.start_is_plausible` asks for."""
    return DEFAULT_LENGTH + float(model.fail_safe_gap(ego_speed, hdv_speed))


def scenario_digest(scenario: Mapping[str, Any]) -> str:
    """sha256 of a resolved scenario dict (keys sorted, as JSON): what campaigns and studies
    keep, so that one whose scenario changed is not resumed as if it were the same."""
    text = json.dumps(dict(scenario), sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
