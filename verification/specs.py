"""Specifications over a `Trace`, each with a robustness value.

A spec maps a trace to a real number: positive when the trace satisfies it, negative when it
violates it, its magnitude the margin. Falsification minimises it; a negative value is a
counterexample. The geometry and the responsibility rules live in
`marl_ribppo.responsibility`, which the learned adversary's reward reads too.

Specs (`SPECS`)
    ``no_collision``
        No collision of the ego. Robustness without a collision: the *near-miss margin*
        ``m`` below (metres, at most ``gap_cap``, at least 1e-9 for ``"sloped"`` and 1e-3
        for ``"clearance"``); with one,
        ``-(1e-3 + v_close * dt)``, with ``v_close`` the norm of the relative velocity of
        the ego and its collision partner just before the impact and ``dt`` the policy
        period (the distance closed in one policy step, metres).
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
        ``floor + max(m, 0)`` without a collision (``m`` the near-miss margin, capped at
        ``gap_cap``); ``floor * r / (r + scale)``, in (0, floor), for a collision another
        vehicle is responsible for (``r > 0`` its responsibility margin); ``r - 1e-3 < 0``
        for a collision the ego is responsible for (``r <= 0``). The value is continuous
        where the responsibility flips (r = 0) and where a near miss becomes a collision
        the other is clearly responsible for (large r, m = 0).
    ``rss_invariant``
        The ego never breaks the RSS invariant by its own doing
        (`marl_ribppo.rss_monitor`, docs/verification.md, "The RSS invariant monitor"):
        at no state does it make a pair unsafe (gap below the RSS safe distance, or lateral
        gap below what both lateral speeds towards each other cover in the response time)
        nor fail to respond (brake by ``brake_min``, not move towards) from the response
        time after a danger began. Robustness: the smallest margin [m] among the entries
        that count against the ego, negative exactly when there is one; ``gap_cap``
        without any. Same `ResponsibilityParams` as ``not_at_fault``.

Near-miss margin (``SpecParams.robustness``)
    ``"sloped"`` (the default)::

        m = min_{k, j} c_kj * min(1, ttc_kj / ttc_horizon) ** 2

    over the states ``k`` and the other vehicles ``j``, with ``c_kj`` the clearance between
    the ego's body and ``j``'s (the rotated rectangles, `body_contact`, metres) and
    ``ttc_kj`` the time until the two bodies would touch if both kept their velocities
    (inf when they would not; ``ttc_horizon`` 4 s). A pair that is not on course to touch
    within the horizon counts with its clearance; a closer one, or one closing faster,
    counts less, quadratically in its time to contact. So ``m > 0`` exactly when no body
    touches another (``c > 0`` implies ``ttc > 0``), it falls continuously to 0 as a near
    miss tightens, and a vehicle closing in at 8 m/s from 8 m (ttc 1 s: 8 * (1/4)^2 =
    0.5 m) scores below one keeping its distance 2 m beside the ego (2 m, normal traffic
    in the next lane): the search sees a slope towards the collision where the smallest
    clearance is a plateau.
    ``"clearance"``: ``m = min_{k, j} c_kj`` with the axis-aligned boxes around the bodies
    (`clearance`), the robustness before the sloped margin existed. Those boxes overlap
    for a body at an angle (a lane change) without any contact, which pins ``m`` at
    1e-3 for many traces without a collision.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marl_ribppo import rss_monitor
from marl_ribppo.config import check_bounds, param
from marl_ribppo.registry import Registry
from marl_ribppo.responsibility import (
    RULES,
    TINY,
    BodyContact,
    Collision,
    Responsibility,
    ResponsibilityParams,
    Stacked,
    body_contact,
    clearance,
    ego_collision,
    front_gaps,
    responsibility,
)
from verification.trace import Trace

FloatArray = NDArray[np.float64]

MARGINS = ("sloped", "clearance")
"""The near-miss margins of ``no_collision`` and ``not_at_fault`` (module docstring)."""
SLOPED_FLOOR = 1e-9
"""[m] The smallest ``no_collision`` robustness without a collision, ``"sloped"`` margin."""

__all__ = [
    "MARGINS",
    "RULES",
    "SPECS",
    "Collision",
    "Responsibility",
    "ResponsibilityParams",
    "SpecParams",
    "SpecResult",
    "body_contact",
    "check_spec",
    "clearance",
    "ego_collision",
    "front_gaps",
    "get_spec",
    "near_miss",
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
    robustness: str = param(
        "sloped", choices=MARGINS, doc="near-miss margin of no_collision and not_at_fault"
    )
    """Near-miss margin without a collision: ``"sloped"`` (clearance weighted by the time to
    contact) or ``"clearance"`` (the smallest box clearance, as before)."""
    ttc_horizon: float = param(4.0, lo=0.0, lo_open=True, hi=100.0, unit="s")
    """``"sloped"``: a pair's clearance counts in full from this time to contact on [s]."""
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


def near_miss(st: Stacked, params: SpecParams | None = None) -> tuple[float, dict[str, Any]]:
    """The near-miss margin ``m`` of the module docstring [m] (inf without other vehicles)
    and what decided it (JSON-ready: the smallest clearance, and for ``"sloped"`` the step,
    the vehicle row, its clearance and its time to contact)."""
    p = params or SpecParams()
    if st.x.shape[1] < 2:
        return math.inf, {"min_clearance": math.inf}
    if p.robustness == "clearance":
        c_min = _min_clearance(st)
        return c_min, {"min_clearance": round(c_min, 6)}
    contact: BodyContact = body_contact(st)
    c, ttc = contact.clearance, contact.time_to_contact
    weighted = c * np.minimum(1.0, ttc / p.ttc_horizon) ** 2
    k, j = np.unravel_index(int(np.argmin(weighted)), weighted.shape)
    m = float(weighted[k, j])
    t_kj = float(ttc[k, j])
    return m, {
        "min_clearance": round(float(c.min()), 6),
        "near_miss": {
            "step": int(k),
            "partner_row": int(j) + 1,
            "clearance": round(float(c[k, j]), 6),
            "time_to_contact": round(t_kj, 6) if math.isfinite(t_kj) else None,
        },
    }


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
        p = params or SpecParams()
        m, why = near_miss(trace.stacked, p)
        floor = TINY if p.robustness == "clearance" else SLOPED_FLOOR
        return SpecResult(max(min(m, p.gap_cap), floor), detail | why)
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
        m, why = near_miss(trace.stacked, p)
        return SpecResult(rp.floor + min(max(m, 0.0), p.gap_cap), detail | why)
    m = verdict.margin
    detail |= {"margin": round(m, 6), "ego_at_fault": verdict.ego_at_fault}
    if m > 0.0:
        return SpecResult(rp.floor * m / (m + rp.scale), detail)
    return SpecResult(m - TINY, detail)


def rss_invariant(trace: Trace, params: SpecParams | None = None) -> SpecResult:
    """Robustness of "the ego never breaks the RSS invariant by its own doing" [m]
    (module docstring), capped at ``gap_cap``."""
    p = params or SpecParams()
    result = rss_monitor.rss_invariant(trace, p.responsibility)
    finite = result.min_margin[np.isfinite(result.min_margin)]
    detail: dict[str, Any] = {
        "own_breaks": result.own_breaks,
        "steps": result.steps,
        "min_margin": round(float(finite.min()), 6) if finite.size else None,
        "first_break": None,
    }
    if result.first is not None:
        first = result.first
        detail["first_break"] = {
            "step": first.step,
            "partner_row": first.partner,
            "kind": first.kind,
            "reason": first.reason,
            "margin": round(first.margin, 6),
        }
    return SpecResult(min(result.robustness, p.gap_cap), detail)


SpecFunction = Callable[[Trace, SpecParams | None], SpecResult]
SPECS: Registry[SpecFunction] = Registry(
    "spec",
    "specs",
    {
        "no_collision": no_collision,
        "min_gap": min_gap,
        "min_ttc": min_ttc,
        "not_at_fault": not_at_fault,
        "rss_invariant": rss_invariant,
    },
)
"""Every spec by name (`register_spec` adds one; the CLI and campaigns read it)."""


def register_spec(name: str, spec: SpecFunction) -> SpecFunction:
    """Add ``spec`` (a trace and `SpecParams` to a `SpecResult`) under ``name``."""
    return SPECS.register(name, spec)


def get_spec(name: str) -> SpecFunction:
    """The spec called ``name``; a `ConfigError` with the nearest name otherwise."""
    return SPECS.lookup(name)


def check_spec(
    trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None
) -> SpecResult:
    """Evaluate the spec called ``spec`` on ``trace``."""
    return get_spec(spec)(trace, params)


def robustness(trace: Trace, spec: str = "not_at_fault", params: SpecParams | None = None) -> float:
    """The robustness of ``trace`` under the spec called ``spec``."""
    return check_spec(trace, spec, params).robustness
