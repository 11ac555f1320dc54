"""The scripted HDV policies: IDM/MOBIL, the adversarial manoeuvres, and replay.

Every policy is pure: it reads a `TrafficState` and returns a `Command`; none imports the
simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from marl_ribppo.config import check_bounds, param
from marl_ribppo.hdv.base import (
    HDVPolicy,
    PolicyContext,
    clip_speed,
    lane_toward,
    register_policy,
)
from marl_ribppo.hdv.commands import (
    Accelerate,
    Command,
    Control,
    FollowIDM,
    Meta,
    Track,
    parse_replay_entry,
)
from marl_ribppo.state import TrafficState
from marl_ribppo.vehicle import MAX_SPEED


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
    after: str = param("track", choices=("track", "idm"))
    """After the cut: keep tracking the ego's speed plus ``speed_diff`` (``track``), or, once
    settled in the ego's lane, drive on with IDM/MOBIL (``idm``)."""

    def __post_init__(self) -> None:
        check_bounds(self, "params")


SETTLED = 0.5
"""Distance [m] from the lane centre within which a cut-in counts as complete."""


@register_policy
class CutInPolicy(HDVPolicy):
    """Cut in ahead of the ego: align in an adjacent lane, then change into the ego's lane.

    Before ``trigger_time`` the HDV stays in its lane and adjusts its speed so that its rear
    bumper sits ``gap`` metres ahead of the ego's front bumper. From ``trigger_time`` on it
    steers into the ego's (current) lane, one lane at a time, at the ego's speed plus
    ``speed_diff``. With ``after = "idm"`` it follows IDM/MOBIL from the first step at which
    it is in the ego's lane within `SETTLED` of its centre (the cut is done); with
    ``"track"`` it keeps the ego's speed plus ``speed_diff``, so a slower cut-in keeps
    braking the ego (the falsification family's manoeuvre).
    """

    name = "cut_in"
    Params = CutInParams
    benign: ClassVar[dict[str, float]] = {"gap": 60.0, "speed_diff": 15.0, "trigger_time": 300.0}

    def __init__(self, params: Any = None) -> None:
        super().__init__(params)
        self._done = False

    def reset(self, state: TrafficState, row: int, ctx: PolicyContext) -> None:
        self._done = False

    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        p: CutInParams = self.params
        ego_v = float(state.vx[0])
        if p.after == "idm" and not self._done and state.time + 1e-9 >= p.trigger_time:
            lane = int(state.lane[row])
            centred = abs(float(state.y[row]) - lane * state.lane_width) < SETTLED
            self._done = lane == int(state.lane[0]) and centred
        if self._done:
            return FollowIDM()
        if state.time + 1e-9 < p.trigger_time:
            wanted_dx = p.gap + 0.5 * (state.length[0] + state.length[row])
            error = wanted_dx - (state.x[row] - state.x[0])
            return Track(clip_speed(ego_v + p.align_gain * error), int(state.lane[row]))
        lane = lane_toward(state, row, int(state.lane[0]))
        return Track(clip_speed(ego_v + p.speed_diff), lane)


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
        return Track(clip_speed(float(speed)), lane_toward(state, row, int(state.lane[0])))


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
        speed = clip_speed(float(state.vx[0] + p.align_gain * error))
        if state.time + 1e-9 < p.trigger_time:
            return Track(speed, self._lane)
        return Track(speed, lane_toward(state, row, int(state.lane[0])))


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
            return Track(clip_speed(ego_v + p.speed_diff), self._target)
        error = p.offset - (state.x[row] - state.x[0])
        return Track(clip_speed(ego_v + p.align_gain * error), self._lane)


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
