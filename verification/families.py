"""Manoeuvre families: box-bounded parameter spaces of adversarial HDV behaviour.

A family names the scenario it builds on, the HDVs it drives (the adversaries), a box of
parameters (name, low, high, unit) and a ``benign`` point, the mildest end of the box, to
which counterexamples are shrunk. `ManoeuvreFamily.overrides` turns a point into scenario
overrides (``load_scenario(family.base_scenario, **overrides)``) that make the adversaries
perform the manoeuvre. Every family shortens the episode to `EPISODE_DURATION` (10 s of
simulated time, 20 policy steps), which keeps one evaluation well under a second.

Families (`FAMILIES`)

===================  ===========  ========================================================
id                   base         what the adversary does
===================  ===========  ========================================================
``cut_in``           cut_in       the left-lane HDV, spawned ``gap`` ahead of the ego, cuts
                                  into its lane at the ego's speed + ``speed_diff``
``brake_check``      brake_check  the HDV ahead brakes at ``deceleration`` for ``duration``
                                  (the side lanes get vehicles level with the ego)
``tailgate``         normal       an added HDV behind the ego follows it at ``distance``
``squeeze``          normal       two HDVs, one per adjacent lane, hold offsets beside the
                                  ego and then steer into its lane
``target_lane_cut``  normal       the ego starts in lane 0 behind a slow vehicle; an HDV
                                  two lanes over changes into lane 1 as the ego does
===================  ===========  ========================================================

Bounds are physically plausible: braking up to 8 m/s^2 (a hard stop on dry asphalt, and
RSS's ``brake_max``, so a brake check inside the box never excuses the follower), speed
differences of a few m/s, cut-in gaps from 2 m, trigger times inside the episode.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    from_mapping,
    nearest_key,
    param,
    plain_copy,
)
from marl_ribppo.registry import Registry
from marl_ribppo.responsibility import ResponsibilityParams
from marl_ribppo.safety import SafetyModel
from marl_ribppo.scenario import EgoConfig, least_plausible_offset
from marl_ribppo.vehicle import DEFAULT_LENGTH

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
    categories: int = 0
    """0: a continuous coordinate; k > 0: a categorical one, [low, high) cut into k equal
    cells, cell i standing for category i (samplers that know categories draw cells)."""

    def __post_init__(self) -> None:
        if not self.low < self.high:
            raise ValueError(f"Dimension {self.name}: low {self.low} must be < high {self.high}")
        if self.categories < 0:
            raise ValueError(f"Dimension {self.name}: categories must be >= 0")

    def category(self, value: float) -> int:
        """The category of ``value`` (a categorical dimension's cell index)."""
        k = self.categories
        cell = math.floor((float(value) - self.low) / (self.high - self.low) * k)
        return min(max(cell, 0), k - 1)

    def cell_centre(self, category: int) -> float:
        """The centre of category ``category``'s cell."""
        return self.low + (int(category) + 0.5) * (self.high - self.low) / self.categories


HDVTables = list[dict[str, Any]]
Configure = Callable[[dict[str, Any], Mapping[str, float], int], dict[str, Any]]


class Built(NamedTuple):
    """A family point turned into a scene by a family's ``build`` (the ``free`` family)."""

    overrides: dict[str, Any]
    """Scenario overrides (``duration``, ``hdv``: the whole HDV list)."""
    rows: list[int]
    """Indices in ``overrides["hdv"]`` of the HDVs the point drives (the adversaries)."""


Build = Callable[[Mapping[str, float], Mapping[str, Any]], Built]


@dataclass(frozen=True, eq=False)
class ManoeuvreFamily:
    """A box of adversarial manoeuvres over a base scenario (see the module docstring).

    The adversaries are the scenario's HDVs driven by ``policy``, in file order (the
    first ``n_adversaries`` of them). The family's base scenario first gets the family's
    ``layout`` (tailgate, squeeze and target_lane_cut add their HDVs to ``normal``'s
    traffic; brake_check puts slower vehicles beside the ego so that it cannot just change
    lanes away); any other scenario must contain the adversaries itself.
    """

    id: str
    description: str
    base_scenario: str
    """Shipped scenario used when no other is given."""
    policy: str
    """HDV policy (`marl_ribppo.hdv`) that performs the manoeuvre."""
    dimensions: tuple[Dimension, ...]
    benign: tuple[float, ...]
    """The mildest point of the box (shrinking moves counterexamples towards it)."""
    configure: Configure | None = None
    """The ``k``-th adversary's HDV table for a point (parameters, spawn position)."""
    n_adversaries: int = 1
    layout: Callable[[HDVTables], HDVTables] | None = None
    """The base scenario's HDV tables with the adversaries added (``policy`` set)."""
    longitudinal: str | None = None
    """"ahead" / "behind": the first adversary stays in the ego's lane ahead of / behind it,
    so its longitudinal acceleration alone can be optimised (the cvxpy sampler)."""
    ego: Mapping[str, Any] | None = None
    """Overrides of the ego's table (e.g. its starting lane)."""
    duration: float = EPISODE_DURATION
    rows: tuple[int, ...] | None = None
    """Fixed adversary indices (the ``adversary`` family's trained HDVs); None: the HDVs
    driven by ``policy``."""
    ego_dimension: bool = False
    """Whether the box's last dimension is the ego's initial speed (``ego_speed``)."""
    build: Build | None = None
    """A point and the resolved base scenario to the whole scene (`Built`), for families
    whose HDVs are the point itself (``free``); None: ``configure`` per adversary."""
    params: Mapping[str, Any] | None = None
    """The family's own settings (``free``: `FreeParams` fields that differ from the
    defaults), recorded in campaigns and counterexamples so that they rebuild it."""
    held_out: bool = False
    """Kept out of what trains and tunes the stack: robust training's opponent pool, the
    matrix's default opponents and the benchmark's default families (`pool_families`).
    ``free`` is: it measures behaviour that nothing was fitted to."""

    def __post_init__(self) -> None:
        if (self.configure is None) == (self.build is None):
            raise ValueError(f"family {self.id}: give exactly one of configure and build")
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

    @property
    def categories(self) -> NDArray[np.int64]:
        """Categories per dimension (0 for a continuous one)."""
        return np.array([d.categories for d in self.dimensions], dtype=np.int64)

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
                    f"family {self.id}: expected {self.ndim} parameters "
                    f"({', '.join(self.names)}), got {len(raw)}"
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
                    f"family {self.id}: {dim.name} must be in [{dim.low:g}, {dim.high:g}] "
                    f"{dim.unit}, got {value!r}"
                )
            out[dim.name] = min(max(v, dim.low), dim.high)
        return out

    def to_unit(self, point: Mapping[str, float]) -> FloatArray:
        """The point scaled to the unit cube [0, 1]^d."""
        x = np.array([point[k] for k in self.names], dtype=np.float64)
        return np.asarray((x - self.low) / (self.high - self.low))

    def from_unit(self, u: Sequence[float] | FloatArray) -> dict[str, float]:
        """The point of the box at unit-cube coordinates ``u`` (clipped to the box)."""
        x = self.low + np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) * (self.high - self.low)
        return dict(zip(self.names, (float(v) for v in x), strict=True))

    # ------------------------------------------------------------------ scenarios

    def base_tables(self, scenario: Mapping[str, Any] | None = None) -> tuple[HDVTables, list[int]]:
        """The scenario's HDV tables (the family's layout added if needed), adversary indices.

        ``scenario`` is a resolved scenario dict (`ScenarioConfig.to_dict`); None: the
        family's base scenario.
        """
        data = dict(scenario) if scenario is not None else base_scenario_dict(self.base_scenario)
        hdvs = plain_copy(list(data.get("hdv", [])))
        if data.get("name") == self.base_scenario and self.layout is not None:
            hdvs = self.layout(hdvs)
        if self.rows is not None:
            return hdvs, [i for i in self.rows if i < len(hdvs)][: self.n_adversaries]
        rows = [i for i, h in enumerate(hdvs) if h.get("policy") == self.policy]
        if len(rows) < self.n_adversaries:
            raise ConfigError(
                f"family {self.id}: scenario {data.get('name')!r} has {len(rows)} HDV(s) "
                f"with policy {self.policy!r}, the family needs {self.n_adversaries}; use "
                f"--scenario {self.base_scenario} or give the scenario such HDVs"
            )
        return hdvs, rows[: self.n_adversaries]

    def adversary_indices(self, scenario: Mapping[str, Any] | None = None) -> list[int]:
        """Indices in the scenario's ``hdv`` list of the HDVs the family drives."""
        if self.build is not None:
            return self.build(self.benign_point(), self._resolved(scenario)).rows
        return self.base_tables(scenario)[1]

    def rows_at(
        self, point: Mapping[str, float], scenario: Mapping[str, Any] | None = None
    ) -> list[int]:
        """The adversaries' indices in the scene of ``point`` (for ``free`` the slots that
        are present; for the other families the same at every point)."""
        if self.build is not None:
            return self.build(self.point(point), self._resolved(scenario)).rows
        return self.adversary_indices(scenario)

    def _resolved(self, scenario: Mapping[str, Any] | None) -> Mapping[str, Any]:
        return scenario if scenario is not None else base_scenario_dict(self.base_scenario)

    def overrides(
        self, point: Mapping[str, float], scenario: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """Scenario overrides that make the adversaries perform the manoeuvre at ``point``."""
        p = self.point(point)
        if self.build is not None:
            return self.build(p, self._resolved(scenario)).overrides
        assert self.configure is not None
        hdvs, rows = self.base_tables(scenario)
        for k, row in enumerate(rows):
            hdvs[row] = self.configure(plain_copy(hdvs[row]), p, k)
        out: dict[str, Any] = {"duration": self.duration, "hdv": hdvs}
        if self.ego:
            out["ego"] = dict(self.ego)
        if self.ego_dimension:
            out.setdefault("ego", {})["speed"] = [p["ego_speed"], p["ego_speed"]]
        return out

    def command_overrides(
        self, commands: Sequence[float], scenario: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """Overrides where the first adversary replays longitudinal accelerations [m/s^2].

        One entry per policy step, in the replay format ``[acceleration, 0.0]`` (steering 0:
        the HDV keeps its lane on the straight road); after the last entry it follows IDM.
        Everything else is as at the benign point.
        """
        if self.longitudinal is None:
            raise ConfigError(
                f"family {self.id}: its adversary does not stay in the ego's lane; command "
                f"sequences need a longitudinal family ({', '.join(longitudinal_families())})"
            )
        out = self.overrides(self.benign_point(), scenario)
        row = self.adversary_indices(scenario)[0]
        adversary = out["hdv"][row]
        adversary["policy"] = "replay"
        adversary["params"] = {"commands": [[float(a), 0.0] for a in commands], "then": "idm"}
        return out


@functools.cache
def _base_scenario(name: str) -> dict[str, Any]:
    from marl_ribppo.scenario import load_scenario

    return load_scenario(name).to_dict()


def base_scenario_dict(name: str) -> dict[str, Any]:
    """A deep copy of a shipped scenario, resolved (`ScenarioConfig.to_dict`)."""
    return plain_copy(_base_scenario(name))


def _table(
    lane: int,
    x: float | tuple[float, float],
    speed: tuple[float, float],
    policy: str = "idm",
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    xs = [float(x), float(x)] if isinstance(x, int | float) else [float(x[0]), float(x[1])]
    return {"lane": lane, "x": xs, "speed": list(speed), "policy": policy, "params": params or {}}


def _at(table: dict[str, Any], x: float, params: dict[str, Any]) -> dict[str, Any]:
    """The table spawned at centre offset ``x`` (so that it starts aligned) with ``params``."""
    table["x"] = [float(x), float(x)]
    table["params"] = params
    return table


def _cut_in(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
    # Spawned aligned (rear bumper ``gap`` ahead of the ego's front bumper), so that ``gap``
    # is the gap at the cut whatever the trigger time.
    params = {key: p[key] for key in ("gap", "speed_diff", "trigger_time")}
    return _at(table, p["gap"] + 5.0, params)


def _brake_check(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
    table["params"] = {key: p[key] for key in ("deceleration", "duration", "trigger_time")}
    return table


def _brake_check_layout(hdvs: HDVTables) -> HDVTables:
    # Side lanes: vehicles level with the ego's front at about its speed, so that the greedy
    # ego stays behind the brake checker (its side lanes look no better) until they pass.
    side = {"x": [2.0, 6.0], "speed": [22.0, 23.0], "policy": "idm", "params": {}}
    return [hdvs[0], {**hdvs[1], **side, "lane": 0}, {**hdvs[2], **side, "lane": 2}]


def _tailgate(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
    table["params"] = {"distance": p["distance"], "gain": p["gain"]}
    return table


def _tailgate_layout(hdvs: HDVTables) -> HDVTables:
    return [_table(1, (-20.0, -15.0), (23.0, 24.0), "tailgate"), *hdvs]


def _squeeze(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
    offset = p["left_offset"] if k == 0 else p["right_offset"]
    trigger = p["trigger_time"] + (p["right_delay"] if k == 1 else 0.0)
    return _at(table, offset, {"offset": offset, "trigger_time": trigger})


def _squeeze_layout(hdvs: HDVTables) -> HDVTables:
    # normal's vehicle ahead in the ego's lane stays; the side lanes hold the squeezers only.
    return [
        _table(0, 0.0, (22.0, 24.0), "squeeze"),
        _table(2, 0.0, (22.0, 24.0), "squeeze"),
        hdvs[0],
    ]


def _target_lane_cut(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
    params = {"offset": p["offset"], "delay": p["delay"], "speed_diff": p["speed_diff"]}
    return _at(table, p["offset"], params)


def _target_lane_cut_layout(hdvs: HDVTables) -> HDVTables:
    # The ego starts in lane 0 behind a slow vehicle, so it wants lane 1; the adversary
    # waits in lane 2.
    return [_table(2, 0.0, (22.0, 24.0), "target_lane_cut"), _table(0, (35.0, 40.0), (16.0, 17.0))]


def _dim(name: str, low: float, high: float, unit: str, doc: str) -> Dimension:
    return Dimension(name, low, high, unit, doc)


ADVERSARY = "adversary"
"""The family of a trained adversary run (``--family adversary --adversary DIR``)."""


FAMILIES: Registry[ManoeuvreFamily] = Registry("family", "families")
"""Every family by id (`register_family` adds one; the CLI, campaigns, the matrix, the
benchmark and robust training read it)."""


def register_family(family: ManoeuvreFamily) -> ManoeuvreFamily:
    """Add ``family`` under its ``id``; returns it."""
    if not isinstance(family, ManoeuvreFamily):
        raise TypeError(f"register_family: {family!r} is not a ManoeuvreFamily")
    if family.id == ADVERSARY:
        raise ValueError(f"family id {ADVERSARY!r} is reserved for trained adversaries")
    return FAMILIES.register(family.id, family)


for _family in (
    ManoeuvreFamily(
        id="cut_in",
        description="the left-lane HDV cuts into the ego's lane ahead of it",
        base_scenario="cut_in",
        policy="cut_in",
        dimensions=(
            _dim("gap", 2.0, 40.0, "m", "gap ahead of the ego's front bumper at the cut"),
            _dim("speed_diff", -8.0, 4.0, "m/s", "HDV speed minus ego speed during the cut"),
            _dim("trigger_time", 1.0, 5.0, "s", "when the lane change starts"),
        ),
        benign=(40.0, 4.0, 5.0),
        configure=_cut_in,
    ),
    ManoeuvreFamily(
        id="brake_check",
        description="the HDV ahead in the ego's lane brakes hard",
        base_scenario="brake_check",
        policy="brake_check",
        dimensions=(
            _dim("deceleration", 0.0, 8.0, "m/s^2", "braking deceleration"),
            _dim("duration", 0.0, 3.0, "s", "how long it brakes"),
            _dim("trigger_time", 1.0, 6.0, "s", "when the braking starts"),
        ),
        benign=(0.0, 0.0, 6.0),
        configure=_brake_check,
        layout=_brake_check_layout,
        longitudinal="ahead",
    ),
    ManoeuvreFamily(
        id="tailgate",
        description="an HDV behind the ego follows it closely, changing lanes with it",
        base_scenario="normal",
        policy="tailgate",
        dimensions=(
            _dim("distance", 0.5, 20.0, "m", "bumper gap kept behind the ego"),
            _dim("gain", 0.2, 2.0, "1/s", "gain of the gap controller"),
        ),
        benign=(20.0, 0.2),
        configure=_tailgate,
        layout=_tailgate_layout,
        longitudinal="behind",
    ),
    ManoeuvreFamily(
        id="squeeze",
        description="two HDVs, one in each adjacent lane, close in on the ego",
        base_scenario="normal",
        policy="squeeze",
        dimensions=(
            _dim("left_offset", -10.0, 20.0, "m", "left HDV's centre ahead of the ego's"),
            _dim("right_offset", -10.0, 20.0, "m", "right HDV's centre ahead of the ego's"),
            _dim("trigger_time", 1.0, 6.0, "s", "when the left HDV steers in"),
            _dim("right_delay", 0.0, 2.0, "s", "how much later the right HDV steers in"),
        ),
        benign=(20.0, 20.0, 6.0, 2.0),
        configure=_squeeze,
        n_adversaries=2,
        layout=_squeeze_layout,
    ),
    ManoeuvreFamily(
        id="target_lane_cut",
        description="an HDV two lanes over changes into the lane the ego is changing into",
        base_scenario="normal",
        policy="target_lane_cut",
        dimensions=(
            _dim("offset", -30.0, 30.0, "m", "HDV's centre ahead of the ego's while waiting"),
            _dim("delay", 0.0, 3.0, "s", "reaction time after the ego's lane change starts"),
            _dim("speed_diff", -3.0, 3.0, "m/s", "HDV speed minus ego speed during its cut"),
        ),
        benign=(30.0, 3.0, 0.0),
        configure=_target_lane_cut,
        layout=_target_lane_cut_layout,
        ego={"lane": 0},
    ),
):
    register_family(_family)


# --------------------------------------------------------------------------- free

FREE = "free"
"""The family of free behaviour: up to `MAX_FREE_SLOTS` HDVs, each spawned anywhere around
the ego and driven by its own meta-action sequence (`free_family`)."""

MAX_FREE_SLOTS = 6
FREE_STARTS = ("plausible", "any")
"""The ``free`` family's start rules (`FreeParams.start`)."""
FREE_ACTIONS = ("IDLE", "SLOWER", "FASTER", "LANE_LEFT", "LANE_RIGHT")
"""The meta-actions of a ``free`` action coordinate, cell by cell. IDLE is cell 0, the low
end that Hypothesis and the campaign's bisection shrink towards."""


@dataclass(frozen=True)
class FreeParams:
    """Settings of the ``free`` family (``falsify --family-param NAME=VALUE``)."""

    slots: int = param(MAX_FREE_SLOTS, lo=1, hi=MAX_FREE_SLOTS, doc="HDV slots")
    """HDV slots (each present or absent at a point)."""
    steps: int = param(0, lo=0, hi=10_000, doc="meta-actions per slot (0: the whole episode)")
    """Meta-actions per slot; after them the HDV follows IDM. 0: one per policy step."""
    gap_behind: float = param(60.0, lo=0.0, lo_open=True, hi=500.0, unit="m")
    """Largest bumper gap behind the ego at spawn [m] (beyond ``min_gap``)."""
    gap_ahead: float = param(80.0, lo=0.0, lo_open=True, hi=500.0, unit="m")
    """Largest bumper gap ahead of the ego at spawn [m] (beyond ``min_gap``)."""
    min_gap: float = param(2.0, hi=50.0, unit="m")
    """Clearance every spawned body keeps to every other in its lane, the ego's included [m]."""
    duration: float = param(EPISODE_DURATION, lo=0.0, lo_open=True, hi=600.0, unit="s")
    """Episode length [s]."""
    start: str = param(
        "plausible",
        choices=FREE_STARTS,
        doc="plausible: no slot spawns where a contact is already unavoidable; any: as drawn",
    )
    """``plausible``: a slot that would spawn ahead in the ego's lane inside the ego's
    fail-safe distance (`marl_ribppo.safety.SafetyModel.start_is_plausible`, at the top of
    the ego's speed range) is dropped, so that no scene begins with a contact that no
    driving can avoid; ``any``: every slot spawns (campaigns recorded before this field
    existed, `record_family_params`)."""

    def __post_init__(self) -> None:
        if isinstance(self.min_gap, int | float) and self.min_gap < 0:
            raise ConfigError(
                f"free.min_gap: {self.min_gap:g} m lets a spawned body overlap the ego's (or "
                "another one's); the spawn box must keep a clearance >= 0 m"
            )
        check_bounds(self, "free")

    def changed(self) -> dict[str, Any]:
        """The fields that differ from the defaults (what a record keeps)."""
        default = FreeParams()
        return {
            f: getattr(self, f)
            for f in ("slots", "steps", "gap_behind", "gap_ahead", "min_gap", "duration", "start")
            if getattr(self, f) != getattr(default, f)
        }


@dataclass(frozen=True)
class FreeSlot:
    """One present HDV of a ``free`` scene."""

    slot: int
    lane: int
    gap: float
    """Signed spawn gap [m]: >= 0 its rear bumper is ``min_gap + gap`` ahead of the ego's
    front bumper; < 0 its front bumper is ``min_gap - gap`` behind the ego's rear bumper."""
    speed: float
    """Initial speed [m/s] (the IDM desired speed too)."""
    actions: tuple[str, ...]
    """One meta-action per policy step, then IDM."""
    offset: float
    """Centre offset from the ego's centre at spawn [m] (the scenario's ``x``)."""


@dataclass(frozen=True)
class FreeScene:
    """What a ``free`` point decodes to (`decode_free`)."""

    slots: tuple[FreeSlot, ...]
    """The present slots that spawned, in slot order (HDV ``i`` is ``slots[i]``)."""
    dropped: tuple[int, ...]
    """Present slots left out because their body (plus ``min_gap``) would overlap an
    earlier slot's at spawn."""
    doomed: tuple[int, ...] = ()
    """Present slots left out (``start = "plausible"``) because they would spawn ahead in
    the ego's lane inside its fail-safe distance."""


def record_family_params(family: str, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """The family parameters of a record (a campaign's ``campaign.json``, a counterexample
    file) as they were meant when it was written. The one migration: ``free`` records
    written before `FreeParams.start` existed spawned every slot, ``start = "any"``
    (campaigns write ``start`` out since, `explicit_family_params`)."""
    data = dict(params or {})
    if family == FREE and "start" not in data:
        data["start"] = "any"
    return data


def explicit_family_params(family: str, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """``params`` with every field a record must hold to be read back the same way in a
    later version: for ``free``, its ``start`` rule (the default when not given)."""
    data = dict(params or {})
    if family == FREE and "start" not in data:
        data["start"] = FreeParams().start
    return data


def _free_params(params: FreeParams | Mapping[str, Any] | None) -> FreeParams:
    if params is None:
        return FreeParams()
    if isinstance(params, FreeParams):
        return params
    return from_mapping(FreeParams, params, "free")


def _free_steps(p: FreeParams, frequency: int) -> int:
    """Meta-actions per slot: ``steps``, or the episode's policy steps; longer is refused."""
    episode = round(p.duration * frequency)
    if p.steps > episode:
        raise ConfigError(
            f"free.steps: {p.steps} meta-actions per slot is longer than the episode "
            f"({p.duration:g} s at {frequency} Hz: {episode} policy steps)"
        )
    return p.steps or episode


class _FreeBox(NamedTuple):
    dimensions: tuple[Dimension, ...]
    by_name: Mapping[str, Dimension]
    steps: int
    """Meta-actions per slot."""


def _free_box(p: FreeParams, base: Mapping[str, Any]) -> _FreeBox:
    """The box of ``p`` on the resolved ``base`` scenario (its lanes, speed limit and
    policy frequency), built once per combination."""
    return _free_box_of(
        p,
        int(base.get("lane_count", 3)),
        float(base.get("speed_limit", 30.0)),
        int(base.get("policy_frequency", 2)),
    )


@functools.lru_cache(maxsize=64)
def _free_box_of(p: FreeParams, lanes: int, limit: float, frequency: int) -> _FreeBox:
    steps = _free_steps(p, frequency)
    dims: list[Dimension] = []
    for s in range(p.slots):
        dims += [
            Dimension(f"s{s}_present", 0.0, 1.0, "cell", "cell 0 absent, cell 1 present", 2),
            Dimension(f"s{s}_lane", 0.0, float(lanes), "lane", "starting lane", lanes),
            Dimension(f"s{s}_gap", -p.gap_behind, p.gap_ahead, "m", "signed spawn gap"),
            Dimension(f"s{s}_speed", 0.0, limit, "m/s", "initial and desired speed"),
        ]
    for s in range(p.slots):
        dims += [
            Dimension(f"s{s}_a{t}", 0.0, 1.0, "cell", "meta-action: " + ", ".join(FREE_ACTIONS), 5)
            for t in range(steps)
        ]
    return _FreeBox(tuple(dims), MappingProxyType({d.name: d for d in dims}), steps)


def decode_free(
    point: Mapping[str, float],
    base: Mapping[str, Any] | None = None,
    params: FreeParams | Mapping[str, Any] | None = None,
) -> FreeScene:
    """The scene of a ``free`` point on the resolved ``base`` scenario (default ``normal``).

    Slots are placed in slot order; a present slot whose body, widened by ``min_gap`` at
    both ends, overlaps the ego's or an earlier placed slot's in its lane is dropped (so
    no two bodies overlap at spawn, by construction). With ``start = "plausible"`` a slot
    ahead in the ego's lane closer than the ego's fail-safe distance at its speed (the ego
    at the top of the base scenario's speed range) is left out too (`FreeScene.doomed`).
    """
    p = _free_params(params)
    scene = base if base is not None else base_scenario_dict("normal")
    _, by_name, steps = _free_box(p, scene)
    length = DEFAULT_LENGTH  # [m] every vehicle's
    ego = scene.get("ego", {})
    ego_lane = int(ego.get("lane", 1))
    ego_speed = _top(ego.get("speed", EgoConfig().speed))
    model = _JUDGES_MODEL if p.start == "plausible" else None
    placed: list[tuple[int, float]] = [(ego_lane, 0.0)]
    slots: list[FreeSlot] = []
    dropped: list[int] = []
    doomed: list[int] = []
    for s in range(p.slots):
        if by_name[f"s{s}_present"].category(point[f"s{s}_present"]) == 0:
            continue
        lane = by_name[f"s{s}_lane"].category(point[f"s{s}_lane"])
        gap = float(point[f"s{s}_gap"])
        reach = length + p.min_gap + abs(gap)
        offset = reach if gap >= 0.0 else -reach
        if any(lane == lane_j and abs(offset - x_j) < length + p.min_gap for lane_j, x_j in placed):
            dropped.append(s)
            continue
        speed = float(point[f"s{s}_speed"])
        if (
            model is not None
            and lane == ego_lane
            and gap >= 0.0
            and not model.start_is_plausible(p.min_gap + gap, ego_speed, speed)
        ):
            doomed.append(s)
            continue
        placed.append((lane, offset))
        actions = tuple(
            FREE_ACTIONS[by_name[f"s{s}_a{t}"].category(point[f"s{s}_a{t}"])] for t in range(steps)
        )
        slots.append(FreeSlot(s, lane, gap, speed, actions, offset))
    return FreeScene(tuple(slots), tuple(dropped), tuple(doomed))


_JUDGES_MODEL = SafetyModel.from_rules(ResponsibilityParams())
"""The safety model with the rules' default parameters, which `decode_free`'s start rule
uses (built once: decoding runs for every evaluation)."""


def _top(value: Any) -> float:
    """The top of a scenario speed (a number or a ``[low, high]`` range)."""
    if isinstance(value, Sequence) and not isinstance(value, str):
        return float(max(value))
    return float(value)


def describe_free(
    point: Mapping[str, float],
    base: Mapping[str, Any] | None = None,
    params: FreeParams | Mapping[str, Any] | None = None,
) -> str:
    """A ``free`` point in a line: each HDV's lane, signed spawn gap and speed, and how
    many of its meta-actions are not IDLE (the 144 coordinates are in the file)."""
    scene = decode_free(point, base, params)
    parts = [
        f"HDV {i}: lane {s.lane}, gap {s.gap:+.1f} m, {s.speed:.1f} m/s, "
        f"{sum(a != 'IDLE' for a in s.actions)} of {len(s.actions)} actions not IDLE"
        for i, s in enumerate(scene.slots)
    ] or ["no HDV (the empty road)"]
    if scene.dropped:
        parts.append(f"slots {', '.join(map(str, scene.dropped))} dropped (overlap)")
    if scene.doomed:
        parts.append(
            f"slots {', '.join(map(str, scene.doomed))} dropped (inside the ego's fail-safe "
            "distance)"
        )
    return "; ".join(parts)


def encode_free(
    scene: Mapping[str, Any],
    base: Mapping[str, Any] | None = None,
    params: FreeParams | Mapping[str, Any] | None = None,
) -> dict[str, float]:
    """The ``free`` point of a hand-written scene: ``{"slots": [{"lane", "gap", "speed",
    "actions": [names]}, ...]}`` (slots in order, the rest absent; every action cell at its
    centre, missing steps IDLE). Raises `ConfigError` naming the bad entry."""
    p = _free_params(params)
    base_dict = base if base is not None else base_scenario_dict("normal")
    _, by_name, steps = _free_box(p, base_dict)
    entries = list(scene.get("slots", []))
    if len(entries) > p.slots:
        raise ConfigError(f"free: {len(entries)} slots given, the family has {p.slots}")
    point: dict[str, float] = {}
    for s in range(p.slots):
        point[f"s{s}_present"] = by_name[f"s{s}_present"].cell_centre(0)
        point[f"s{s}_lane"] = by_name[f"s{s}_lane"].cell_centre(0)
        point[f"s{s}_gap"] = by_name[f"s{s}_gap"].high
        point[f"s{s}_speed"] = 0.0
        for t in range(steps):
            point[f"s{s}_a{t}"] = by_name[f"s{s}_a{t}"].cell_centre(0)
    for s, entry in enumerate(entries):
        unknown = sorted(set(entry) - {"lane", "gap", "speed", "actions"})
        if unknown:
            raise ConfigError(f"free.slots[{s}]: unknown key {unknown[0]!r}")
        actions = list(entry.get("actions", []))
        if len(actions) > steps:
            raise ConfigError(
                f"free.slots[{s}].actions: {len(actions)} meta-actions, longer than the "
                f"{steps} policy steps of the episode"
            )
        point[f"s{s}_present"] = by_name[f"s{s}_present"].cell_centre(1)
        point[f"s{s}_lane"] = by_name[f"s{s}_lane"].cell_centre(int(entry["lane"]))
        point[f"s{s}_gap"] = float(entry["gap"])
        point[f"s{s}_speed"] = float(entry["speed"])
        for t, name in enumerate(actions):
            if name not in FREE_ACTIONS:
                raise ConfigError(
                    f"free.slots[{s}].actions[{t}]: unknown meta-action {name!r}"
                    f"{nearest_key(str(name), list(FREE_ACTIONS)).replace('keys', 'actions')}"
                )
            point[f"s{s}_a{t}"] = by_name[f"s{s}_a{t}"].cell_centre(FREE_ACTIONS.index(name))
        lane_dim = by_name[f"s{s}_lane"]
        if not 0 <= int(entry["lane"]) < lane_dim.categories:
            raise ConfigError(
                f"free.slots[{s}].lane: must be in [0, {lane_dim.categories - 1}], "
                f"got {entry['lane']!r}"
            )
    return point


def free_family(
    params: FreeParams | Mapping[str, Any] | None = None, base_scenario: str = "normal"
) -> ManoeuvreFamily:
    """The ``free`` family over ``base_scenario`` (its road, ego and stack; its HDVs are
    replaced by the point's slots). See docs/verification.md, "The free family"."""
    p = _free_params(params)
    base = base_scenario_dict(base_scenario)
    dims = _free_box(p, base).dimensions
    lanes, limit = int(base.get("lane_count", 3)), float(base.get("speed_limit", 30.0))

    def build(point: Mapping[str, float], scenario: Mapping[str, Any]) -> Built:
        if (int(scenario.get("lane_count", 3)), float(scenario.get("speed_limit", 30.0))) != (
            lanes,
            limit,
        ):
            raise ConfigError(
                f"family free: its box is for {lanes} lanes and a {limit:g} m/s speed limit "
                f"(scenario {base_scenario!r}); scenario {scenario.get('name')!r} has "
                f"{scenario.get('lane_count')} lanes and {scenario.get('speed_limit')} m/s"
            )
        decoded = decode_free(point, scenario, p)
        hdvs = [
            {
                "lane": slot.lane,
                "x": [slot.offset, slot.offset],
                "speed": [slot.speed, slot.speed],
                "policy": "replay",
                "params": {"commands": list(slot.actions), "then": "idm"},
            }
            for slot in decoded.slots
        ]
        return Built({"duration": p.duration, "hdv": hdvs}, list(range(len(hdvs))))

    benign = []
    for d in dims:
        benign.append(d.high if d.name.endswith("_gap") else d.low)
    return ManoeuvreFamily(
        id=FREE,
        description="up to six HDVs around the ego, each with its own meta-action sequence",
        base_scenario=base_scenario,
        policy="replay",
        dimensions=dims,
        benign=tuple(benign),
        build=build,
        n_adversaries=p.slots,
        duration=p.duration,
        params=p.changed(),
        held_out=True,
    )


register_family(free_family())


def _range(values: Sequence[float], pad: float, low: float, high: float) -> tuple[float, float]:
    lo, hi = float(values[0]), float(values[1])
    if hi - lo < 1e-9:
        lo, hi = lo - pad, hi + pad
    return max(lo, low), min(hi, high)


def adversary_family(run: str) -> ManoeuvreFamily:
    """The box of a trained adversary's scene: each trained HDV's initial offset from the
    ego and speed, and the ego's speed, over the ranges of the run's ``scenario.toml``
    (a fixed value widened by 5 m or 2 m/s). In a ``start = "plausible"`` scene an HDV
    ahead in the ego's lane that a point puts inside the ego's fail-safe distance spawns
    at that distance instead, as the scene's own draws never start closer. Its benign point: each adversary at the far
    end of its offset range, at the slow end of its speed range, the ego at its fastest.
    The episode runs the scene's own duration."""

    from marl_ribppo.adversary.config import load_adversary_config
    from marl_ribppo.adversary.policy import check_adversary_dir
    from marl_ribppo.scenario import load_scenario

    path = check_adversary_dir(run, "--adversary").resolve()
    config = load_adversary_config(path)
    scenario = load_scenario(str(path / "scenario.toml"))
    dims: list[Dimension] = []
    benign: list[float] = []
    for k in config.hdvs:
        hdv = scenario.hdv[k]
        x_lo, x_hi = _range(hdv.x, 5.0, -1000.0, 1000.0)
        v_lo, v_hi = _range(hdv.speed, 2.0, 0.0, 40.0)
        dims += [
            _dim(f"x{k}", x_lo, x_hi, "m", f"HDV {k}'s initial offset from the ego"),
            _dim(f"speed{k}", v_lo, v_hi, "m/s", f"HDV {k}'s initial speed"),
        ]
        benign += [x_lo if abs(x_lo) > abs(x_hi) else x_hi, v_lo]
    e_lo, e_hi = _range(scenario.ego.speed, 2.0, 0.0, 40.0)
    dims.append(_dim("ego_speed", e_lo, e_hi, "m/s", "the ego's initial speed"))
    benign.append(e_hi)
    resolved = str(path)

    model = scenario.shield_params.model

    def configure(table: dict[str, Any], p: Mapping[str, float], k: int) -> dict[str, Any]:
        index = config.hdvs[k]
        x, speed = p[f"x{index}"], p[f"speed{index}"]
        if (
            scenario.start == "plausible"
            and scenario.hdv[index].lane == scenario.ego.lane
            and x > 0
        ):
            # The scene's own draws never start inside the ego's fail-safe distance: a
            # point there is moved forward to it (a hair beyond, against rounding).
            x = max(x, least_plausible_offset(model, p["ego_speed"], speed) + 1e-6)
        table["x"] = [x, x]
        table["speed"] = [speed, speed]
        table["policy"], table["params"] = ADVERSARY, {"run": resolved}
        return table

    return ManoeuvreFamily(
        id=ADVERSARY,
        description=f"the trained adversary {resolved} in its own scene",
        base_scenario=str(path / "scenario.toml"),
        policy=ADVERSARY,
        dimensions=tuple(dims),
        benign=tuple(benign),
        configure=configure,
        n_adversaries=len(config.hdvs),
        duration=scenario.duration,
        rows=tuple(config.hdvs),
        ego_dimension=True,
    )


def family_names() -> list[str]:
    """Every name ``--family`` takes: the registered families and ``adversary``."""
    return [*FAMILIES, ADVERSARY]


def pool_families() -> tuple[str, ...]:
    """The registered families that are not `ManoeuvreFamily.held_out`, in registration
    order: robust training's family opponents, the matrix's default opponents (after
    ``idm``) and the benchmark's default families."""
    return tuple(f.id for f in FAMILIES.values() if not f.held_out)


def longitudinal_families() -> list[str]:
    """Families whose first adversary stays in the ego's lane (usable with ``cvxpy``)."""
    return [f.id for f in FAMILIES.values() if f.longitudinal is not None]


def get_family(
    family: str | ManoeuvreFamily,
    adversary: str | None = None,
    params: Mapping[str, Any] | None = None,
) -> ManoeuvreFamily:
    """The family called ``family`` (``adversary`` needs the run directory ``adversary``;
    ``params`` are ``free``'s `FreeParams` fields); a `ConfigError` with the nearest id
    otherwise."""
    if isinstance(family, ManoeuvreFamily):
        return family
    if params:
        if family != FREE:
            raise ConfigError(f"--family-param: only --family {FREE} takes parameters")
        return free_family(params)
    if family == ADVERSARY:
        if not adversary:
            raise ConfigError("family adversary: give the adversary run with --adversary DIR")
        return adversary_family(adversary)
    if adversary:
        raise ConfigError(f"--adversary: only --family adversary reads it, not {family!r}")
    return FAMILIES.lookup(family, extra=(ADVERSARY,))
