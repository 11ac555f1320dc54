"""HDV policies: IDM/MOBIL, adversarial manoeuvre scripts, replay, learned callables.

Every HDV is driven by one policy from the registry. Once per policy step the env asks each
scripted policy for a `Command` given the current `TrafficState` and the HDV's row; the
vehicle then holds that command over the step's simulation frames. Commands:

- `FollowIDM`: highway-env's IDM (longitudinal) and MOBIL (lane changes), per frame.
- `Meta`: one of the five meta-actions, with highway-env's ``ControlledVehicle`` meaning
  (FASTER/SLOWER move the target speed by 5 m/s, lane changes move the target lane).
- `Track`: a target speed and lane, tracked per frame by highway-env's speed and lane
  controllers.
- `Accelerate`: a fixed longitudinal acceleration; steering by the lane controller.
- `Control`: a fixed (acceleration, steering) pair, the replay format's continuous entry.

Adding a policy is one class: subclass `HDVPolicy`, give it a ``name`` and a frozen
``Params`` dataclass (bounds in ``param(...)``), implement `HDVPolicy.command`, and decorate
it with `register_policy`. Scenario files then accept ``policy = "<name>"`` and
``params = {...}``, validated against ``Params``.

This module is pure: it never imports highway-env.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError, check_bounds, from_mapping, param
from marl_ribppo.state import TrafficState

MAX_SPEED = 40.0  # [m/s] highway-env's Vehicle.MAX_SPEED
MAX_STEERING = math.pi / 3  # [rad] highway-env's ControlledVehicle.MAX_STEERING_ANGLE
ACCEL_LIMIT = 10.0  # [m/s^2] bound on any commanded acceleration (replay, continuous)


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class FollowIDM:
    """Drive with IDM and MOBIL."""


@dataclass(frozen=True)
class Meta:
    """A meta-action with highway-env's ControlledVehicle semantics."""

    action: Action


@dataclass(frozen=True)
class Track:
    """Track a target speed [m/s] and lane with the vehicle's own controllers."""

    speed: float
    lane: int


@dataclass(frozen=True)
class Accelerate:
    """Hold an acceleration [m/s^2]; steer to ``lane`` (None: the current target lane)."""

    acceleration: float
    lane: int | None = None


@dataclass(frozen=True)
class Control:
    """Hold an acceleration [m/s^2] and a front-wheel steering angle [rad]."""

    acceleration: float
    steering: float


Command = FollowIDM | Meta | Track | Accelerate | Control


def parse_replay_entry(entry: Any, where: str = "entry") -> Meta | Control:
    """One replay entry: a meta-action (int or name) or an [acceleration, steering] pair.

    Raises `ConfigError` naming ``where`` when the entry is neither, or out of bounds.
    """
    if isinstance(entry, list | tuple | np.ndarray) and len(entry) == 2:
        try:
            acc, steer = float(entry[0]), float(entry[1])
        except (TypeError, ValueError):
            raise ConfigError(
                f"{where}: [acceleration, steering] must be numbers, got {entry!r}"
            ) from None
        if not (math.isfinite(acc) and abs(acc) <= ACCEL_LIMIT):
            raise ConfigError(
                f"{where}: acceleration must be in [-{ACCEL_LIMIT:g}, {ACCEL_LIMIT:g}] m/s^2, got {acc}"
            )
        if not (math.isfinite(steer) and abs(steer) <= MAX_STEERING):
            raise ConfigError(
                f"{where}: steering must be in [-{MAX_STEERING:.4f}, {MAX_STEERING:.4f}] rad, got {steer}"
            )
        return Control(acc, steer)
    if isinstance(entry, bool):
        raise ConfigError(
            f"{where}: expected a meta-action or an [acceleration, steering] pair, got {entry!r}"
        )
    try:
        return Meta(Action.parse(entry))
    except ValueError:
        raise ConfigError(
            f"{where}: expected a meta-action (0-4 or LANE_LEFT, IDLE, LANE_RIGHT, FASTER, "
            f"SLOWER) or an [acceleration, steering] pair, got {entry!r}"
        ) from None


def command_to_entry(command: Meta | Control) -> int | list[float]:
    """The replay-file form of a command (inverse of `parse_replay_entry`)."""
    if isinstance(command, Meta):
        return int(command.action)
    return [float(command.acceleration), float(command.steering)]


# --------------------------------------------------------------------------- driver model


@dataclass(frozen=True)
class IDMParams:
    """Per-vehicle IDM / MOBIL parameters (highway-env's ``IDMVehicle`` class constants)."""

    target_speed: float | None = param(None, lo=0.0, hi=MAX_SPEED, unit="m/s")
    """Desired speed [m/s]; None: the vehicle's initial speed."""
    acc_max: float = param(6.0, lo=0.0, lo_open=True, hi=15.0, unit="m/s^2")
    comfort_acc_max: float = param(3.0, lo=0.0, lo_open=True, hi=10.0, unit="m/s^2")
    comfort_acc_min: float = param(-5.0, lo=-15.0, hi=0.0, unit="m/s^2")
    distance_wanted: float = param(10.0, lo=0.0, hi=100.0, unit="m")
    """Jam distance (highway-env: 5 m plus a vehicle length) [m]."""
    time_wanted: float = param(1.5, lo=0.0, hi=10.0, unit="s")
    delta: float = param(4.0, lo=1.0, hi=10.0)
    politeness: float = param(0.0, lo=0.0, hi=1.0)
    lane_change_min_acc_gain: float = param(0.2, lo=0.0, hi=10.0, unit="m/s^2")
    lane_change_max_braking_imposed: float = param(2.0, lo=0.0, hi=15.0, unit="m/s^2")
    enable_lane_change: bool = True

    def __post_init__(self) -> None:
        check_bounds(self, "idm")


# --------------------------------------------------------------------------- registry


@dataclass
class PolicyContext:
    """What a policy may read besides the state: the clock and the env's helpers."""

    rng: np.random.Generator
    policy_period: float
    """Seconds per policy step."""
    observe: Callable[[int], np.ndarray] | None = None
    """Observation of a row (for learned policies)."""


@dataclass(frozen=True)
class NoParams:
    """A policy without parameters."""


class HDVPolicy(ABC):
    """Base class of scripted HDV policies (see the module docstring)."""

    name: ClassVar[str]
    Params: ClassVar[type] = NoParams
    benign: ClassVar[dict[str, float]] = {}
    """The parameter values at which the manoeuvre is mildest (for shrinking)."""

    def __init__(self, params: Any = None) -> None:
        self.params = params if params is not None else self.Params()

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:  # noqa: B027
        """Called at every episode start, after spawning; scripts reset their phase here."""

    @abstractmethod
    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        """The command to hold over the next policy step for the vehicle in ``row``."""


_REGISTRY: dict[str, type[HDVPolicy]] = {}
EXTERNAL = "external"
"""The policy name that makes an HDV an agent (driven by the caller's actions)."""


def register_policy(cls: type[HDVPolicy]) -> type[HDVPolicy]:
    """Class decorator adding a policy to the registry under ``cls.name``."""
    if not getattr(cls, "name", None):
        raise TypeError(f"{cls.__name__} needs a class attribute 'name'")
    _REGISTRY[cls.name] = cls
    return cls


def policy_names() -> list[str]:
    """Every policy a scenario may name, ``external`` included."""
    return sorted([*_REGISTRY, EXTERNAL])


def policy_class(name: str) -> type[HDVPolicy]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown HDV policy {name!r}; known: {', '.join(policy_names())}"
        ) from None


def validate_policy_params(name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Check ``params`` against the policy's ``Params``; returns them as a plain dict."""
    if name == EXTERNAL:
        if params:
            raise ConfigError(f"params: policy 'external' takes no parameters, got {dict(params)}")
        return {}
    cls = policy_class(name)
    try:
        from_mapping(cls.Params, params, "params")
    except ConfigError as exc:
        raise ConfigError(f"{exc} (policy {name!r})") from None
    return dict(params)


def make_policy(name: str, params: Mapping[str, Any] | None = None) -> HDVPolicy:
    """Instantiate a registered policy from its name and parameter mapping."""
    cls = policy_class(name)
    return cls(from_mapping(cls.Params, params or {}, "params"))


def _clip_speed(v: float) -> float:
    return float(min(max(v, 0.0), MAX_SPEED))


def _lane_toward(state: TrafficState, row: int, target: int) -> int:
    """The lane next to the vehicle's own, one step towards ``target``."""
    own = int(state.lane[row])
    return own + int(np.sign(target - own))


# --------------------------------------------------------------------------- policies


@register_policy
class IDMPolicy(HDVPolicy):
    """highway-env's IDM car-following with MOBIL lane changes (the driver model of the HDV)."""

    name = "idm"

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        return FollowIDM()


@dataclass(frozen=True)
class CutInParams:
    gap: float = param(8.0, lo=1.0, hi=60.0, unit="m")
    """Bumper-to-bumper gap ahead of the ego at which the HDV cuts in [m]."""
    speed_diff: float = param(-2.0, lo=-15.0, hi=15.0, unit="m/s")
    """HDV speed minus ego speed during and after the cut [m/s]."""
    trigger_time: float = param(3.0, lo=0.0, hi=300.0, unit="s")
    """Time at which the lane change into the ego's lane starts [s]."""
    align_gain: float = param(0.5, lo=0.0, lo_open=True, hi=5.0, unit="1/s")
    """Gain of the longitudinal alignment before the cut [1/s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class CutInPolicy(HDVPolicy):
    """Cut in ahead of the ego: align in an adjacent lane, then change into the ego's lane.

    Before ``trigger_time`` the HDV stays in its lane and adjusts its speed so that its rear
    bumper sits ``gap`` metres ahead of the ego's front bumper. From ``trigger_time`` on it
    steers into the ego's (current) lane, one lane at a time, at the ego's speed plus
    ``speed_diff``.
    """

    name = "cut_in"
    Params = CutInParams
    benign: ClassVar[dict[str, float]] = {"gap": 60.0, "speed_diff": 15.0, "trigger_time": 300.0}

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: CutInParams = self.params
        ego_v = float(state.vx[0])
        if state.time + 1e-9 < p.trigger_time:
            wanted_dx = p.gap + 0.5 * (state.length[0] + state.length[row])
            error = wanted_dx - (state.x[row] - state.x[0])
            return Track(_clip_speed(ego_v + p.align_gain * error), int(state.lane[row]))
        lane = _lane_toward(state, row, int(state.lane[0]))
        return Track(_clip_speed(ego_v + p.speed_diff), lane)


@dataclass(frozen=True)
class BrakeCheckParams:
    deceleration: float = param(6.0, lo=0.0, hi=10.0, unit="m/s^2")
    """Braking deceleration (positive) [m/s^2]."""
    duration: float = param(1.5, lo=0.0, hi=20.0, unit="s")
    """How long the HDV brakes [s]."""
    trigger_time: float = param(3.0, lo=0.0, hi=300.0, unit="s")
    """When the braking starts [s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class BrakeCheckPolicy(HDVPolicy):
    """Brake hard for ``duration`` seconds from ``trigger_time``, IDM before and after.

    The braking keeps the HDV in its lane; its speed never goes below zero (the vehicle
    stops instead).
    """

    name = "brake_check"
    Params = BrakeCheckParams
    benign: ClassVar[dict[str, float]] = {
        "deceleration": 0.0,
        "duration": 0.0,
        "trigger_time": 300.0,
    }

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: BrakeCheckParams = self.params
        if p.trigger_time - 1e-9 <= state.time < p.trigger_time + p.duration - 1e-9:
            return Accelerate(-p.deceleration, int(state.lane[row]))
        return FollowIDM()


@dataclass(frozen=True)
class TailgateParams:
    distance: float = param(4.0, lo=0.5, hi=50.0, unit="m")
    """Bumper-to-bumper distance kept behind the ego [m]."""
    gain: float = param(0.6, lo=0.0, lo_open=True, hi=5.0, unit="1/s")
    """Gain of the gap controller [1/s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class TailgatePolicy(HDVPolicy):
    """Follow the ego at ``distance`` metres, in the ego's lane (changing lanes to get there).

    Speed command: the ego's speed plus ``gain`` times the gap error, so the gap settles at
    ``distance`` while the ego holds its speed.
    """

    name = "tailgate"
    Params = TailgateParams
    benign: ClassVar[dict[str, float]] = {"distance": 50.0}

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: TailgateParams = self.params
        gap = state.x[0] - state.x[row] - 0.5 * (state.length[0] + state.length[row])
        speed = state.vx[0] + p.gain * (gap - p.distance)
        return Track(_clip_speed(float(speed)), _lane_toward(state, row, int(state.lane[0])))


@dataclass(frozen=True)
class SlowBlockerParams:
    speed: float = param(15.0, lo=0.0, hi=MAX_SPEED, unit="m/s")
    """Speed the blocker holds [m/s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class SlowBlockerPolicy(HDVPolicy):
    """Hold a low speed in the starting lane, whatever happens around."""

    name = "slow_blocker"
    Params = SlowBlockerParams
    benign: ClassVar[dict[str, float]] = {"speed": MAX_SPEED}

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self._lane = int(state.lane[row])

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        return Track(self.params.speed, self._lane)


@dataclass(frozen=True)
class SqueezeParams:
    offset: float = param(0.0, lo=-60.0, hi=60.0, unit="m")
    """Centre of the HDV minus centre of the ego, held before and during the squeeze [m]
    (positive: ahead; 0: side by side)."""
    trigger_time: float = param(3.0, lo=0.0, hi=300.0, unit="s")
    """Time at which the HDV starts moving into the ego's lane [s]."""
    align_gain: float = param(0.5, lo=0.0, lo_open=True, hi=5.0, unit="1/s")
    """Gain of the longitudinal alignment [1/s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class SqueezePolicy(HDVPolicy):
    """Close in on the ego from the side: hold a longitudinal offset, then steer into its lane.

    Speed command, always: the ego's speed plus ``align_gain`` times the error of the
    centre offset, so the HDV keeps ``offset`` metres ahead of (or behind) the ego. Before
    ``trigger_time`` the HDV stays in its starting lane; from ``trigger_time`` on it steers
    into the ego's lane (one lane at a time, following the ego if the ego changes lanes).
    Two of them, one in each adjacent lane, squeeze the ego.
    """

    name = "squeeze"
    Params = SqueezeParams
    benign: ClassVar[dict[str, float]] = {"offset": 60.0, "trigger_time": 300.0}

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self._lane = int(state.lane[row])

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: SqueezeParams = self.params
        error = p.offset - (state.x[row] - state.x[0])
        speed = _clip_speed(float(state.vx[0] + p.align_gain * error))
        if state.time + 1e-9 < p.trigger_time:
            return Track(speed, self._lane)
        return Track(speed, _lane_toward(state, row, int(state.lane[0])))


@dataclass(frozen=True)
class TargetLaneCutParams:
    offset: float = param(0.0, lo=-60.0, hi=60.0, unit="m")
    """Centre of the HDV minus centre of the ego, held while waiting [m] (positive: ahead)."""
    delay: float = param(0.0, lo=0.0, hi=300.0, unit="s")
    """Reaction time from detecting the ego's lane change to starting its own [s]."""
    speed_diff: float = param(0.0, lo=-15.0, hi=15.0, unit="m/s")
    """HDV speed minus ego speed from the start of its lane change on [m/s]."""
    detect_speed: float = param(0.3, lo=0.0, lo_open=True, hi=5.0, unit="m/s")
    """Lateral speed of the ego above which a lane change counts as started [m/s]."""
    align_gain: float = param(0.5, lo=0.0, lo_open=True, hi=5.0, unit="1/s")
    """Gain of the longitudinal alignment while waiting [1/s]."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


@register_policy
class TargetLaneCutPolicy(HDVPolicy):
    """Change lanes suddenly into the lane the ego is changing into.

    While waiting, the HDV holds its lane and a centre offset of ``offset`` metres from the
    ego (speed: the ego's plus ``align_gain`` times the offset error). It watches the ego's
    lateral speed: once ``|vy| > detect_speed`` the ego is changing lanes, towards the lane
    ``L`` next to its own on the side it moves to. If ``L`` is the lane next to the HDV's
    own and not the ego's origin lane (the HDV is two lanes from the ego, ``L`` between
    them), the HDV waits ``delay`` seconds and then changes into ``L`` at the ego's speed
    plus ``speed_diff``, and stays there. Otherwise it keeps waiting (for a later lane
    change of the ego).
    """

    name = "target_lane_cut"
    Params = TargetLaneCutParams
    benign: ClassVar[dict[str, float]] = {"offset": 60.0, "delay": 300.0, "speed_diff": 0.0}

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self._lane = int(state.lane[row])
        self._target: int | None = None
        self._start = math.inf

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: TargetLaneCutParams = self.params
        ego_v = float(state.vx[0])
        if self._target is None:
            vy = float(state.vy[0])
            if abs(vy) > p.detect_speed:
                side = 1 if vy > 0 else -1
                origin = int(state.lane_of(state.y[0] - side * 0.5 * state.lane_width))
                lane = origin + side
                if abs(lane - self._lane) == 1 and self._lane != origin:
                    self._target = lane
                    self._start = state.time + p.delay
        if self._target is not None and state.time + 1e-9 >= self._start:
            return Track(_clip_speed(ego_v + p.speed_diff), self._target)
        error = p.offset - (state.x[row] - state.x[0])
        return Track(_clip_speed(ego_v + p.align_gain * error), self._lane)


@dataclass(frozen=True)
class ReplayParams:
    commands: tuple[Any, ...] = ()
    """One entry per policy step: a meta-action or an [acceleration, steering] pair."""
    then: str = param("idm", choices=("idm", "hold"))
    """After the last entry: follow IDM, or keep the last entry."""

    def __post_init__(self) -> None:
        parsed = tuple(
            parse_replay_entry(entry, f"params.commands[{i}]")
            for i, entry in enumerate(self.commands)
        )
        object.__setattr__(self, "commands", parsed)


@register_policy
class ReplayPolicy(HDVPolicy):
    """Replay a recorded command sequence, one entry per policy step.

    Each entry is a meta-action or an (acceleration [m/s^2], steering [rad]) pair held over
    the step's simulation frames: the format of falsification counterexamples.
    """

    name = "replay"
    Params = ReplayParams

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self._step = 0

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        commands: tuple[Meta | Control, ...] = self.params.commands
        i = self._step
        self._step += 1
        if i < len(commands):
            return commands[i]
        if self.params.then == "hold" and commands:
            return commands[-1]
        return FollowIDM()


class LearnedPolicy(HDVPolicy):
    """An HDV driven by a callable from its observation to an action.

    The action is read like an external agent's: a meta-action index, or an (acceleration,
    steering) pair in the HDV action space's normalised [-1, 1] units when the scenario's
    ``hdv_action`` is ``continuous``. The env wires the conversion through
    ``PolicyContext.observe`` and `LearnedPolicy.action_to_command`.
    """

    name = "learned"

    def __init__(self, fn: Callable[[np.ndarray], Any]) -> None:
        super().__init__(NoParams())
        if not callable(fn):
            raise TypeError(f"LearnedPolicy needs a callable observation -> action, got {fn!r}")
        self.fn = fn
        self.action_to_command: Callable[[Any], Command] = lambda a: Meta(Action.parse(a))

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        if ctx.observe is None:
            raise RuntimeError("LearnedPolicy needs an observation function in its context")
        return self.action_to_command(self.fn(ctx.observe(row)))


@dataclass(frozen=True)
class CheckpointParams:
    run: str = ""
    """Run directory written by ``marl-ribppo train`` (its config.toml and checkpoint)."""

    def __post_init__(self) -> None:
        if not self.run:
            raise ConfigError(
                "params.run: the learned policy needs the run directory of a trained ego"
            )


@register_policy
class CheckpointPolicy(HDVPolicy):
    """An HDV driven by a trained ego policy, seeing the road from its own seat.

    The run's policy gets the observation it was trained on, built with this HDV as row 0
    (`TrafficState.viewed_from`): the image observations with their own frame stack per
    HDV, or the kinematics vector. It acts greedily and without a shield. The checkpoint is
    loaded when the policy is built, so a missing or corrupt run fails at env construction.
    """

    name = "learned"
    Params = CheckpointParams

    def __init__(self, params: Any = None) -> None:
        super().__init__(params)
        from marl_ribppo.ppo.policy import ViewpointDriver  # torch loads only for this policy

        self.driver = ViewpointDriver(self.params.run)

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self.driver.reset(row)

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        return Meta(Action.parse(self.driver.act(state, row)))


__all__ = [
    "EXTERNAL",
    "Accelerate",
    "BrakeCheckPolicy",
    "Command",
    "Control",
    "CutInPolicy",
    "FollowIDM",
    "HDVPolicy",
    "IDMParams",
    "IDMPolicy",
    "LearnedPolicy",
    "Meta",
    "PolicyContext",
    "ReplayPolicy",
    "SlowBlockerPolicy",
    "SqueezePolicy",
    "TailgatePolicy",
    "TargetLaneCutPolicy",
    "Track",
    "command_to_entry",
    "make_policy",
    "parse_replay_entry",
    "policy_names",
    "register_policy",
]
