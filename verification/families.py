"""Manoeuvre families: box-bounded parameter spaces of adversarial HDV behaviour.

A family names the scenario it builds on, the HDVs it drives (the adversaries), a box of
parameters (name, low, high, unit) and a ``benign`` point, the mildest end of the box, to
which counterexamples are shrunk. `ManoeuvreFamily.overrides` turns a point into scenario
overrides (``load_scenario(family.base_scenario, **overrides)``) that make the adversaries
perform the manoeuvre. Every family shortens the episode to `EPISODE_DURATION` (10 s of
simulated time, 20 policy steps), which keeps one evaluation well under a second.

Families (`FAMILIES`)

=================  ===========  ==========================================================
id                 base         what the adversary does
=================  ===========  ==========================================================
``cut_in``         cut_in       the left-lane HDV aligns ``gap`` ahead of the ego, then cuts
                                into its lane at the ego's speed + ``speed_diff``
``brake_check``    brake_check  the HDV ahead brakes at ``deceleration`` for ``duration``
``tailgate``       normal       an added HDV behind the ego follows it at ``distance``
``squeeze``        normal       two HDVs, one per adjacent lane, hold offsets beside the ego
                                and then steer into its lane
``target_lane_cut`` normal      the ego starts in lane 0 behind a slow vehicle; an HDV two
                                lanes over changes into lane 1 as the ego changes into it
=================  ===========  ==========================================================

Bounds are physically plausible: braking up to 8 m/s^2 (a hard stop on dry asphalt, and
RSS's ``brake_max``, so a brake check inside the box never excuses the follower), speed
differences of a few m/s, cut-in gaps from 2 m, trigger times inside the episode.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, nearest_key

EPISODE_DURATION = 10.0  # [s] simulated time of one evaluation

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Dimension:
    """One parameter of a family: its name, bounds and unit."""

    name: str
    low: float
    high: float
    unit: str
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.low < self.high:
            raise ValueError(f"Dimension {self.name}: low {self.low} must be < high {self.high}")


HDVBuilder = Callable[[Mapping[str, float]], list[dict[str, Any]]]


@dataclass(frozen=True, eq=False)
class ManoeuvreFamily:
    """A box of adversarial manoeuvres over a base scenario (see the module docstring)."""

    id: str
    description: str
    base_scenario: str
    """Shipped scenario the overrides apply to."""
    dimensions: tuple[Dimension, ...]
    benign: tuple[float, ...]
    """The mildest point of the box (shrinking moves counterexamples towards it)."""
    adversaries: tuple[int, ...]
    """Indices (in the scenario's ``hdv`` list) of the HDVs the family drives."""
    build_hdvs: HDVBuilder
    """The scenario's full ``hdv`` list for a point."""
    longitudinal: str | None = None
    """"ahead" / "behind": the first adversary stays in the ego's lane ahead of / behind it,
    so its longitudinal acceleration alone can be optimised (the cvxpy sampler)."""
    ego: Mapping[str, Any] | None = None
    """Overrides of the ego's table (e.g. its starting lane)."""
    duration: float = EPISODE_DURATION

    def __post_init__(self) -> None:
        if len(self.benign) != len(self.dimensions):
            raise ValueError(f"family {self.id}: benign has the wrong number of entries")
        for dim, value in zip(self.dimensions, self.benign, strict=True):
            if not dim.low <= value <= dim.high:
                raise ValueError(f"family {self.id}: benign {dim.name}={value} outside the box")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dimensions)

    @property
    def low(self) -> FloatArray:
        return np.array([d.low for d in self.dimensions], dtype=np.float64)

    @property
    def high(self) -> FloatArray:
        return np.array([d.high for d in self.dimensions], dtype=np.float64)

    @property
    def ndim(self) -> int:
        return len(self.dimensions)

    def benign_point(self) -> dict[str, float]:
        return dict(zip(self.names, self.benign, strict=True))

    def point(self, values: Sequence[float] | Mapping[str, float] | FloatArray) -> dict[str, float]:
        """A validated point: a mapping name -> value, every value inside the box.

        Raises `ConfigError` naming the parameter for a missing, unknown or out-of-range one.
        """
        if isinstance(values, Mapping):
            unknown = [k for k in values if k not in self.names]
            if unknown:
                raise ConfigError(
                    f"family {self.id}: unknown parameter {unknown[0]!r}"
                    f"{nearest_key(str(unknown[0]), list(self.names))}"
                )
            missing = [k for k in self.names if k not in values]
            if missing:
                raise ConfigError(f"family {self.id}: missing parameter {missing[0]!r}")
            raw = [values[k] for k in self.names]
        else:
            raw = list(values)
            if len(raw) != self.ndim:
                raise ConfigError(
                    f"family {self.id}: expected {self.ndim} parameters ({', '.join(self.names)}), got {len(raw)}"
                )
        out: dict[str, float] = {}
        for dim, value in zip(self.dimensions, raw, strict=True):
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"family {self.id}: {dim.name} must be a number, got {value!r}"
                ) from None
            if not (np.isfinite(v) and dim.low - 1e-9 <= v <= dim.high + 1e-9):
                raise ConfigError(
                    f"family {self.id}: {dim.name} must be in [{dim.low:g}, {dim.high:g}] {dim.unit}, got {value!r}"
                )
            out[dim.name] = min(max(v, dim.low), dim.high)
        return out

    def to_unit(self, point: Mapping[str, float]) -> FloatArray:
        """The point scaled to the unit cube [0, 1]^d."""
        x = np.array([point[k] for k in self.names], dtype=np.float64)
        return (x - self.low) / (self.high - self.low)

    def from_unit(self, u: Sequence[float] | FloatArray) -> dict[str, float]:
        """The point of the box at unit-cube coordinates ``u`` (clipped to the box)."""
        x = self.low + np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) * (self.high - self.low)
        return dict(zip(self.names, (float(v) for v in x), strict=True))

    def overrides(self, point: Mapping[str, float]) -> dict[str, Any]:
        """Scenario overrides that make the adversaries perform the manoeuvre at ``point``."""
        p = self.point(point)
        out: dict[str, Any] = {
            "name": f"{self.base_scenario}__{self.id}",
            "duration": self.duration,
            "hdv": self.build_hdvs(p),
        }
        if self.ego:
            out["ego"] = dict(self.ego)
        return out

    def command_overrides(self, commands: Sequence[float]) -> dict[str, Any]:
        """Overrides where the first adversary replays longitudinal accelerations [m/s^2].

        One entry per policy step, in the replay format ``[acceleration, 0.0]`` (steering 0:
        the HDV keeps its lane on the straight road); after the last entry it follows IDM.
        The other HDVs are those of the benign point.
        """
        if self.longitudinal is None:
            raise ConfigError(
                f"family {self.id}: its adversary does not stay in the ego's lane; command "
                f"sequences need a longitudinal family ({', '.join(longitudinal_families())})"
            )
        out = self.overrides(self.benign_point())
        hdvs = out["hdv"]
        adversary = dict(hdvs[self.adversaries[0]])
        adversary["policy"] = "replay"
        adversary["params"] = {
            "commands": [[float(a), 0.0] for a in commands],
            "then": "idm",
        }
        hdvs[self.adversaries[0]] = adversary
        out["name"] = f"{self.base_scenario}__{self.id}__commands"
        return out


@functools.cache
def _base_hdvs(name: str) -> tuple[dict[str, Any], ...]:
    from marl_ribppo.scenario import load_scenario

    return tuple(load_scenario(name).to_dict()["hdv"])


def base_hdvs(name: str) -> list[dict[str, Any]]:
    """A deep copy of the shipped scenario's ``hdv`` tables."""
    return copy.deepcopy(list(_base_hdvs(name)))


def _hdv(
    lane: int,
    x: float | tuple[float, float],
    speed: tuple[float, float],
    policy: str = "idm",
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    xs = [float(x), float(x)] if isinstance(x, int | float) else [float(x[0]), float(x[1])]
    return {"lane": lane, "x": xs, "speed": list(speed), "policy": policy, "params": params or {}}


def _cut_in(p: Mapping[str, float]) -> list[dict[str, Any]]:
    hdvs = base_hdvs("cut_in")
    # Spawned aligned (rear bumper ``gap`` ahead of the ego's front bumper at the start), so
    # that ``gap`` is the gap at the cut whatever the trigger time.
    offset = p["gap"] + 5.0
    hdvs[0]["x"] = [offset, offset]
    hdvs[0]["params"] = {k: p[k] for k in ("gap", "speed_diff", "trigger_time")}
    return hdvs


def _brake_check(p: Mapping[str, float]) -> list[dict[str, Any]]:
    hdvs = base_hdvs("brake_check")
    hdvs[0]["params"] = {k: p[k] for k in ("deceleration", "duration", "trigger_time")}
    return hdvs


def _tailgate(p: Mapping[str, float]) -> list[dict[str, Any]]:
    hdvs = base_hdvs("normal")
    adversary = _hdv(
        1, (-20.0, -15.0), (23.0, 24.0), "tailgate", {"distance": p["distance"], "gain": p["gain"]}
    )
    return [adversary, *hdvs]


def _squeeze(p: Mapping[str, float]) -> list[dict[str, Any]]:
    # normal's vehicle ahead in the ego's lane; the two side lanes hold the squeezers only
    # (spawned at their offsets, so that they are aligned from the start).
    ahead = base_hdvs("normal")[0]
    left = _hdv(
        0,
        p["left_offset"],
        (22.0, 24.0),
        "squeeze",
        {"offset": p["left_offset"], "trigger_time": p["trigger_time"]},
    )
    right = _hdv(
        2,
        p["right_offset"],
        (22.0, 24.0),
        "squeeze",
        {"offset": p["right_offset"], "trigger_time": p["trigger_time"] + p["right_delay"]},
    )
    return [left, right, ahead]


def _target_lane_cut(p: Mapping[str, float]) -> list[dict[str, Any]]:
    adversary = _hdv(
        2,
        p["offset"],
        (22.0, 24.0),
        "target_lane_cut",
        {"offset": p["offset"], "delay": p["delay"], "speed_diff": p["speed_diff"]},
    )
    blocker = _hdv(0, (35.0, 40.0), (16.0, 17.0))
    return [adversary, blocker]


def _dim(name: str, low: float, high: float, unit: str, doc: str) -> Dimension:
    return Dimension(name, low, high, unit, doc)


FAMILIES: dict[str, ManoeuvreFamily] = {
    f.id: f
    for f in (
        ManoeuvreFamily(
            id="cut_in",
            description="the left-lane HDV cuts into the ego's lane ahead of it",
            base_scenario="cut_in",
            dimensions=(
                _dim("gap", 2.0, 40.0, "m", "gap ahead of the ego's front bumper at the cut"),
                _dim("speed_diff", -8.0, 4.0, "m/s", "HDV speed minus ego speed during the cut"),
                _dim("trigger_time", 1.0, 5.0, "s", "when the lane change starts"),
            ),
            benign=(40.0, 4.0, 5.0),
            adversaries=(0,),
            build_hdvs=_cut_in,
        ),
        ManoeuvreFamily(
            id="brake_check",
            description="the HDV ahead in the ego's lane brakes hard",
            base_scenario="brake_check",
            dimensions=(
                _dim("deceleration", 0.0, 8.0, "m/s^2", "braking deceleration"),
                _dim("duration", 0.0, 3.0, "s", "how long it brakes"),
                _dim("trigger_time", 1.0, 6.0, "s", "when the braking starts"),
            ),
            benign=(0.0, 0.0, 6.0),
            adversaries=(0,),
            build_hdvs=_brake_check,
            longitudinal="ahead",
        ),
        ManoeuvreFamily(
            id="tailgate",
            description="an HDV behind the ego follows it closely, changing lanes with it",
            base_scenario="normal",
            dimensions=(
                _dim("distance", 0.5, 20.0, "m", "bumper gap kept behind the ego"),
                _dim("gain", 0.2, 2.0, "1/s", "gain of the gap controller"),
            ),
            benign=(20.0, 0.2),
            adversaries=(0,),
            build_hdvs=_tailgate,
            longitudinal="behind",
        ),
        ManoeuvreFamily(
            id="squeeze",
            description="two HDVs, one in each adjacent lane, close in on the ego",
            base_scenario="normal",
            dimensions=(
                _dim("left_offset", -10.0, 20.0, "m", "left HDV's centre ahead of the ego's"),
                _dim("right_offset", -10.0, 20.0, "m", "right HDV's centre ahead of the ego's"),
                _dim("trigger_time", 1.0, 6.0, "s", "when the left HDV steers in"),
                _dim("right_delay", 0.0, 2.0, "s", "how much later the right HDV steers in"),
            ),
            benign=(20.0, 20.0, 6.0, 2.0),
            adversaries=(0, 1),
            build_hdvs=_squeeze,
        ),
        ManoeuvreFamily(
            id="target_lane_cut",
            description="an HDV two lanes over changes into the lane the ego is changing into",
            base_scenario="normal",
            dimensions=(
                _dim("offset", -30.0, 30.0, "m", "HDV's centre ahead of the ego's while waiting"),
                _dim("delay", 0.0, 3.0, "s", "reaction time after the ego's lane change starts"),
                _dim("speed_diff", -3.0, 3.0, "m/s", "HDV speed minus ego speed during its cut"),
            ),
            benign=(30.0, 3.0, 0.0),
            adversaries=(0,),
            build_hdvs=_target_lane_cut,
            ego={"lane": 0},
        ),
    )
}
"""Every manoeuvre family by id."""


def family_names() -> list[str]:
    return list(FAMILIES)


def longitudinal_families() -> list[str]:
    """Families whose first adversary stays in the ego's lane (usable with ``cvxpy``)."""
    return [f.id for f in FAMILIES.values() if f.longitudinal is not None]


def get_family(family: str | ManoeuvreFamily) -> ManoeuvreFamily:
    """The family called ``family``; a `ConfigError` with the nearest id otherwise."""
    if isinstance(family, ManoeuvreFamily):
        return family
    try:
        return FAMILIES[family]
    except KeyError:
        hint = nearest_key(str(family), list(FAMILIES)).replace("valid keys", "families")
        raise ConfigError(f"unknown family {family!r}{hint}") from None
