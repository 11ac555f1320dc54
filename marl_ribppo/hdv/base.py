"""The HDV policy interface, the per-vehicle driver model, and the policy registry.

Adding a policy is one class: subclass `HDVPolicy`, give it a ``name`` and a frozen
``Params`` dataclass (bounds in ``param(...)``), implement `HDVPolicy.command`, and decorate
it with `register_policy`. Scenario files then accept ``policy = "<name>"`` and
``params = {...}``, validated against ``Params``.

Policies that live above the environment (a trained ego run, a learned adversary) are not
imported here: their distributions declare them in the ``marl_ribppo.hdv_policies``
entry-point group (name = ``module:Class``), and the registry loads one the first time a
scenario names it. Entry points are read from the installed package metadata, so they
resolve the same way in spawned worker processes, where import-time registration calls
would be missing.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import metadata
from typing import Any, ClassVar

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError, check_bounds, from_mapping, nearest_key, param
from marl_ribppo.hdv.commands import Command, Meta
from marl_ribppo.state import TrafficState
from marl_ribppo.vehicle import MAX_SPEED

ENTRY_POINT_GROUP = "marl_ribppo.hdv_policies"
"""Entry-point group of HDV policies defined outside this package (see the module doc)."""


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

    def check_observation(self, shape: tuple[int, ...]) -> None:  # noqa: B027
        """Called once at env construction with the shape of the kinematics observation a
        learned policy will read (``PolicyContext.observe``); raise `ConfigError` when the
        policy cannot read it. Scripts read the state and accept any."""

    @abstractmethod
    def command(self, state: TrafficState, row: int, ctx: PolicyContext) -> Command:
        """The command to hold over the next policy step for the vehicle in ``row``."""


_REGISTRY: dict[str, type[HDVPolicy]] = {}
EXTERNAL = "external"
"""The policy name that makes an HDV an agent (driven by the caller's actions)."""


def register_policy(cls: type[HDVPolicy]) -> type[HDVPolicy]:
    """Class decorator adding a policy to the registry under ``cls.name`` (names are unique)."""
    name = getattr(cls, "name", None)
    if not name:
        raise TypeError(f"{cls.__name__} needs a class attribute 'name'")
    known = _REGISTRY.get(name)
    if name == EXTERNAL or (known is not None and known is not cls):
        raise TypeError(f"HDV policy name {name!r} is taken ({known or 'external agents'})")
    _REGISTRY[name] = cls
    return cls


@functools.cache
def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def policy_names() -> list[str]:
    """Every policy a scenario may name: the registered ones, the entry points, ``external``."""
    return sorted({*_REGISTRY, *_entry_points(), EXTERNAL})


def policy_class(name: str) -> type[HDVPolicy]:
    """The policy class called ``name`` (an entry point is loaded on first use)."""
    cls = _REGISTRY.get(name)
    if cls is not None:
        return cls
    entry = _entry_points().get(name)
    if entry is None:
        hint = nearest_key(str(name), policy_names()).replace("valid keys", "known")
        raise ConfigError(f"unknown HDV policy {name!r}{hint}")
    loaded = entry.load()
    if not (isinstance(loaded, type) and issubclass(loaded, HDVPolicy) and loaded.name == name):
        raise ConfigError(
            f"HDV policy {name!r}: entry point {entry.value!r} is not an HDVPolicy named {name!r}"
        )
    return register_policy(loaded)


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


def clip_speed(v: float) -> float:
    return float(min(max(v, 0.0), MAX_SPEED))


def lane_toward(state: TrafficState, row: int, target: int) -> int:
    """The lane next to the vehicle's own, one step towards ``target``."""
    own = int(state.lane[row])
    return own + int(np.sign(target - own))


class LearnedPolicy(HDVPolicy):
    """An HDV driven by a callable from its observation to an action.

    The action is read like an external agent's: a meta-action index, or an (acceleration,
    steering) pair in the HDV action space's normalised [-1, 1] units when the scenario's
    ``hdv_action`` is ``continuous``. The env wires the conversion through
    ``PolicyContext.observe`` and `LearnedPolicy.action_to_command`.
    """

    name = "callable"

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
