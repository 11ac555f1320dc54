"""Specifications over a `Trace`, each with a robustness value.

A spec maps a trace to a real number: positive when the trace satisfies it, negative when it
violates it, its magnitude the margin. Falsification minimises it; a negative value is a
counterexample. The geometry and the responsibility rules live in
`marl_ribppo.responsibility`, which the learned adversary's reward reads too.

Specs (`SPECS`)
    ``no_collision``
        No collision of the ego. Robustness: the smallest clearance between the ego and any
        other vehicle over the trace (`clearance`, metres, at least 1e-3) when the ego never
        crashes; ``-(1e-3 + v_close * dt)`` when it does, with ``v_close`` the norm of the
        relative velocity of the ego and its collision partner just before the impact and
        ``dt`` the policy period (the distance closed in one policy step, metres).
    ``min_gap``
        The ego's front gap never falls below ``SpecParams.gap_threshold`` (2 m).
        Robustness: ``min_k gap_k - gap_threshold``, the gap capped at ``gap_cap`` (100 m).
        The front vehicles are the vehicles whose centre is ahead of the ego's and whose
        body occupies the ego's lane or overlaps the ego's laterally (a vehicle halfway
        through a cut-in counts, so does a wreck across the lane line); gaps are between the
        bodies (`marl_ribppo.responsibility.front_gaps`).
    ``min_ttc``
        The time to collision with any front vehicle (as for ``min_gap``) never falls below
        ``ttc_threshold`` (1.5 s). TTC = gap / closing speed while closing, 0 once the gap
        is gone, ``ttc_cap`` (10 s) otherwise. Robustness: ``min(min_k TTC_k, ttc_cap) -
        ttc_threshold`` [s].
    ``not_at_fault``
        The ego is never responsible for a collision, by the RSS-style rules of
        `responsibility` (see its docstring and docs/verification.md). Robustness:
        ``floor + c_min`` without a collision (``c_min`` the smallest clearance, >= 0);
        ``floor * m / (m + scale)``, in (0, floor), for a collision another vehicle is
        responsible for (``m > 0`` its responsibility margin); ``m - 1e-3 < 0`` for a
        collision the ego is responsible for (``m <= 0``). The value is continuous where
        the responsibility flips (m = 0) and where a near miss becomes a collision the
        other is clearly responsible for (large m, c_min = 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, check_bounds, nearest_key, param
from marl_ribppo.responsibility import (
    RULES,
    TINY,
    Collision,
    Responsibility,
    ResponsibilityParams,
    Stacked,
    clearance,
    ego_collision,
    front_gaps,
    responsibility,
)
from verification.trace import Trace

FloatArray = NDArray[np.float64]

__all__ = [
    "RULES",
    "SPECS",
    "Collision",
    "Responsibility",
    "ResponsibilityParams",
    "SpecParams",
    "SpecResult",
    "check_spec",
    "clearance",
    "ego_collision",
    "front_gaps",
    "get_spec",
    "responsibility",
    "robustness",
]


@dataclass(frozen=True)
class SpecParams:
    """Thresholds of the specs (documented in the module docstring)."""

    gap_threshold: float = param(2.0, lo=0.0, hi=100.0, unit="m")
    """Smallest front gap ``min_gap`` accepts [m]."""
    gap_cap: float = param(100.0, lo=1.0, hi=1000.0, unit="m")
    """Front gap used when nothing is ahead [m]."""
    ttc_threshold: float = param(1.5, lo=0.0, hi=20.0, unit="s")
    """Smallest time to collision ``min_ttc`` accepts [s]."""
    ttc_cap: float = param(10.0, lo=0.1, hi=100.0, unit="s")
    """TTC used while not closing in [s]."""
    responsibility: ResponsibilityParams = field(default_factory=ResponsibilityParams)

    def __post_init__(self) -> None:
        check_bounds(self, "spec")

    def to_dict(self) -> dict[str, Any]:
        from marl_ribppo.config import to_mapping

        out: dict[str, Any] = to_mapping(self)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> SpecParams:
        from marl_ribppo.config import from_mapping

        return from_mapping(cls, data or {}, "spec_params")


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class SpecResult:
    """A spec's verdict on one trace."""

    robustness: float
    """> 0 satisfied, < 0 violated; magnitude the margin."""
    detail: dict[str, Any]
    """What decided it (JSON-ready): the collision, the rule, the minimum gap..."""

    @property
    def satisfied(self) -> bool:
        return self.robustness >= 0.0


def _min_clearance(st: Stacked) -> float:
    if st.x.shape[1] < 2:
        return math.inf
    return float(clearance(st).min())


def _collision_detail(collision: Collision | None) -> dict[str, Any]:
    if collision is None:
        return {"collision": False}
    return {
        "collision": True,
        "crash_step": collision.step,
        "partner_row": collision.partner,
        "kind": collision.kind,
        "closing_speed": round(collision.closing_speed, 6),
    }


def no_collision(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the ego never collides" (module docstring)."""
    collision = ego_collision(trace)
    detail = _collision_detail(collision)
    if collision is None:
        c_min = _min_clearance(trace.stacked)
        value = max(min(c_min, (params or SpecParams()).gap_cap), TINY)
        return SpecResult(value, detail | {"min_clearance": round(c_min, 6)})
    return SpecResult(-(TINY + collision.closing_speed * trace.policy_period), detail)


def min_gap(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the front gap stays above gap_threshold" [m]."""
    p = params or SpecParams()
    gaps, _ = front_gaps(trace.stacked, trace.states[0].lane_width)
    per_step = np.minimum(gaps.min(axis=1, initial=np.inf), p.gap_cap)
    k = int(np.argmin(per_step))
    value = float(per_step[k]) - p.gap_threshold
    return SpecResult(value, {"min_gap": round(float(per_step[k]), 6), "step": k})


def min_ttc(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the time to collision stays above ttc_threshold" [s]."""
    p = params or SpecParams()
    gaps, closing = front_gaps(trace.stacked, trace.states[0].lane_width)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 1e-9, gaps / closing, np.inf)
    ttc = np.where(np.isfinite(gaps) & (gaps <= 0.0), 0.0, ttc)
    per_step = np.minimum(ttc.min(axis=1, initial=np.inf), p.ttc_cap)
    k = int(np.argmin(per_step))
    value = float(per_step[k]) - p.ttc_threshold
    return SpecResult(value, {"min_ttc": round(float(per_step[k]), 6), "step": k})


def not_at_fault(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the ego is never responsible for a collision" (module docstring)."""
    p = params or SpecParams()
    rp = p.responsibility
    verdict = responsibility(trace, rp)
    detail = _collision_detail(verdict.collision) | {"rule": verdict.rule}
    if verdict.collision is None:
        c_min = _min_clearance(trace.stacked)
        value = rp.floor + min(max(c_min, 0.0), p.gap_cap)
        return SpecResult(value, detail | {"min_clearance": round(c_min, 6)})
    m = verdict.margin
    detail |= {"margin": round(m, 6), "ego_at_fault": verdict.ego_at_fault}
    if m > 0.0:
        return SpecResult(rp.floor * m / (m + rp.scale), detail)
    return SpecResult(m - TINY, detail)


SpecFunction = Callable[[Trace, SpecParams | None], SpecResult]
SPECS: dict[str, SpecFunction] = {
    "no_collision": no_collision,
    "min_gap": min_gap,
    "min_ttc": min_ttc,
    "not_at_fault": not_at_fault,
}
"""Every spec by name."""


def get_spec(name: str) -> SpecFunction:
    """The spec called ``name``; a `ConfigError` with the nearest name otherwise."""
    try:
        return SPECS[name]
    except KeyError:
        hint = nearest_key(str(name), list(SPECS)).replace("valid keys", "specs")
        raise ConfigError(f"unknown spec {name!r}{hint}") from None


def check_spec(
    trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None
) -> SpecResult:
    """Evaluate the spec called ``spec`` on ``trace``."""
    return get_spec(spec)(trace, params)


def robustness(trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None) -> float:
    """The robustness of ``trace`` under the spec called ``spec``."""
    return check_spec(trace, spec, params).robustness
