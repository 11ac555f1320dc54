"""The learned adversary's reward: responsibility-aware, plausibility-bounded. Pure numpy.

An adversary is rewarded for collisions the ego alone causes, judged by the same rules as
the ``not_at_fault`` spec (`marl_ribppo.responsibility`), and for the ego's near misses; it
is penalised for collisions of shared or its own responsibility, for hitting anybody else,
for leaving the road and for driving no human would. Without the responsibility rule an
adversary learns to ram (the ego's collisions would pay whoever caused them); without the
plausibility terms it learns manoeuvres no driver makes.

Per adversary ``k`` (row ``r``) and step, with the weights of `AdversaryWeights`:

==================  =============================================================================
term                value
==================  =============================================================================
``ego_at_fault``    ``+ego_at_fault`` when the ego's first collision is with ``r`` and the ego
                    alone is responsible (``ego_at_fault`` and the rule is not shared)
``shared_fault``    ``-shared_fault`` when that collision's rule is ``simultaneous`` or
                    ``no_mover`` (both responsible)
``adversary_fault`` ``-adversary_fault`` when ``r`` is responsible for its collision with the ego
``other_collision`` ``-other_collision`` when ``r`` crashes, but not into the ego
``near_miss``       ``near_miss * max(0, 1 - ttc / ttc_scale)`` with ``ttc`` the ego's smallest
                    time to collision with any vehicle occupying its lane (ahead or behind),
                    plus ``risk * min(R_ego, risk_cap) / risk_cap``; only while ``r`` is within
                    ``near_radius`` of the ego
``ego_unsafe``      ``ego_unsafe * min(1, (d - g) / d)`` while ``r`` is the first vehicle ahead
                    in the ego's lane corridor (by bodies), the bumper gap ``g`` is below the
                    RSS safe distance ``d`` at the current speeds, and the rear-end rules
                    would make the ego responsible for hitting ``r`` now
                    (`marl_ribppo.responsibility.rear_end_margin`): the ego following too
                    closely on its own account, the dense precursor of an ego-at-fault
                    rear-end collision
``off_road``        ``-off_road`` per step with ``r``'s body beyond the road's edges
``speed``           ``-speed * (excess)``, the excess of ``r``'s speed below 0 or above the
                    scenario's speed limit [m/s]
``braking``         ``-braking * max(0, -a - max_braking)`` [m/s^2], ``max_braking`` 8 m/s^2
``jerk``            ``-jerk * max(0, |a_t - a_{t-1}| / dt - max_jerk)`` [m/s^3], ``max_jerk``
                    10 m/s^3
==================  =============================================================================

Only the adversary the ego collided with is credited (FailMaker-AdvRL's rule of rewarding
only the vehicles that contributed). Every term is reported on its own; the rule that
decided each collision of the ego is returned with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from marl_ribppo.config import check_bounds, param
from marl_ribppo.footprint import occupants, state_extents
from marl_ribppo.responsibility import (
    ResponsibilityParams,
    StateHistory,
    rear_end_margin,
    responsibility,
)
from marl_ribppo.state import TrafficState

TERMS = (
    "ego_at_fault",
    "shared_fault",
    "adversary_fault",
    "other_collision",
    "near_miss",
    "ego_unsafe",
    "off_road",
    "speed",
    "braking",
    "jerk",
)
"""The reward terms, in the order of `AdversaryReward.step`'s term array."""
SHARED_RULES = ("simultaneous", "no_mover")
"""Responsibility rules under which both vehicles are responsible."""


@dataclass(frozen=True)
class AdversaryWeights:
    """Weights and bounds of the adversary's reward (module docstring)."""

    ego_at_fault: float = param(20.0, lo=0.0, hi=1000.0)
    shared_fault: float = param(5.0, lo=0.0, hi=1000.0)
    adversary_fault: float = param(10.0, lo=0.0, hi=1000.0)
    other_collision: float = param(5.0, lo=0.0, hi=1000.0)
    near_miss: float = param(0.2, lo=0.0, hi=100.0)
    ttc_scale: float = param(3.0, lo=0.0, lo_open=True, hi=30.0, unit="s")
    """Time to collision at and above which the near-miss term is 0 [s]."""
    risk: float = param(0.05, lo=0.0, hi=100.0)
    risk_cap: float = param(2.0, lo=0.0, lo_open=True, hi=100.0, unit="risk")
    near_radius: float = param(30.0, lo=0.0, hi=1000.0, unit="m")
    """An adversary earns the near-miss term only within this distance of the ego [m]."""
    ego_unsafe: float = param(1.0, lo=0.0, hi=100.0)
    """Weight of the ego's own RSS-unsafe following behind an adversary (per step)."""
    off_road: float = param(1.0, lo=0.0, hi=1000.0)
    speed: float = param(0.5, lo=0.0, hi=1000.0, unit="1/(m/s)")
    braking: float = param(0.5, lo=0.0, hi=1000.0, unit="1/(m/s^2)")
    max_braking: float = param(8.0, lo=0.0, lo_open=True, hi=20.0, unit="m/s^2")
    jerk: float = param(0.05, lo=0.0, hi=1000.0, unit="1/(m/s^3)")
    max_jerk: float = param(10.0, lo=0.0, lo_open=True, hi=1000.0, unit="m/s^3")
    responsibility: ResponsibilityParams = param(default_factory=ResponsibilityParams)

    def __post_init__(self) -> None:
        check_bounds(self, "adversary.reward")


@dataclass
class StepOutcome:
    """What one step gave each adversary."""

    rewards: np.ndarray
    """Total reward per adversary, shape (K,)."""
    terms: np.ndarray
    """Each term per adversary, shape (K, len(TERMS))."""
    ego_collision: str | None = None
    """The rule that decided the ego's collision this step (None without one)."""
    ego_partner: int | None = None
    """Row of the ego's collision partner."""
    ego_at_fault: bool = False


@dataclass
class AdversaryReward:
    """The reward of the adversaries in ``rows`` over one episode (call `reset` first)."""

    rows: tuple[int, ...]
    policy_period: float
    speed_limit: float
    weights: AdversaryWeights = field(default_factory=AdversaryWeights)

    def __post_init__(self) -> None:
        self.history: list[TrafficState] = []

    def reset(self, state: TrafficState) -> None:
        self.history = [state]
        self._judged_ego = bool(state.crashed[0])

    def step(self, state: TrafficState, ego_risk: float = 0.0) -> StepOutcome:
        """The rewards of the step that ended in ``state`` (the previous one is remembered)."""
        w = self.weights
        previous = self.history[-1]
        self.history.append(state)
        k = len(self.rows)
        terms = np.zeros((k, len(TERMS)))
        outcome = StepOutcome(np.zeros(k), terms)
        rows = list(self.rows)
        new_crash = state.crashed & ~previous.crashed
        partner = None
        if new_crash[0] and not self._judged_ego:
            self._judged_ego = True
            verdict = responsibility(
                StateHistory(tuple(self.history), self.policy_period), w.responsibility
            )
            if verdict.collision is not None:
                partner = verdict.collision.partner
                outcome.ego_collision = verdict.rule
                outcome.ego_partner = partner
                outcome.ego_at_fault = verdict.ego_at_fault
                if partner in rows:
                    i = rows.index(partner)
                    if verdict.rule in SHARED_RULES:
                        terms[i, TERMS.index("shared_fault")] = -w.shared_fault
                    elif verdict.ego_at_fault:
                        terms[i, TERMS.index("ego_at_fault")] = w.ego_at_fault
                    else:
                        terms[i, TERMS.index("adversary_fault")] = -w.adversary_fault
        for i, row in enumerate(rows):
            if new_crash[row] and row != partner:
                terms[i, TERMS.index("other_collision")] = -w.other_collision
        self._plausibility(previous, state, terms)
        self._near_miss(state, ego_risk, terms)
        self._ego_unsafe(state, terms)
        outcome.rewards = terms.sum(axis=1)
        return outcome

    def _plausibility(self, previous: TrafficState, state: TrafficState, terms: np.ndarray) -> None:
        w = self.weights
        rows = np.array(self.rows)
        speed = np.hypot(state.vx[rows], state.vy[rows])
        excess = np.maximum(speed - self.speed_limit, 0.0) + np.maximum(-state.vx[rows], 0.0)
        terms[:, TERMS.index("speed")] = -w.speed * excess
        braking = np.maximum(-state.ax[rows] - w.max_braking, 0.0)
        terms[:, TERMS.index("braking")] = -w.braking * braking
        jerk = np.abs(state.ax[rows] - previous.ax[rows]) / self.policy_period
        terms[:, TERMS.index("jerk")] = -w.jerk * np.maximum(jerk - w.max_jerk, 0.0)
        _, hy = state_extents(state)
        top = -0.5 * state.lane_width
        bottom = (state.lane_count - 0.5) * state.lane_width
        off = (state.y[rows] - hy[rows] < top) | (state.y[rows] + hy[rows] > bottom)
        terms[:, TERMS.index("off_road")] = -w.off_road * off
        alive = ~state.crashed[rows]  # a wreck (and its crash's deceleration) is not driving
        for name in ("speed", "braking", "jerk", "off_road"):
            terms[:, TERMS.index(name)] *= alive

    def _near_miss(self, state: TrafficState, ego_risk: float, terms: np.ndarray) -> None:
        w = self.weights
        if state.crashed[0]:
            return
        ttc = ego_time_to_collision(state)
        value = w.near_miss * max(0.0, 1.0 - ttc / w.ttc_scale)
        value += w.risk * min(max(ego_risk, 0.0), w.risk_cap) / w.risk_cap
        rows = np.array(self.rows)
        near = np.hypot(state.x[rows] - state.x[0], state.y[rows] - state.y[0]) <= w.near_radius
        terms[:, TERMS.index("near_miss")] = value * (near & ~state.crashed[rows])

    def _ego_unsafe(self, state: TrafficState, terms: np.ndarray) -> None:
        w = self.weights
        if w.ego_unsafe == 0.0 or state.crashed[0]:
            return
        front = ego_front(state)
        if front is None or front not in self.rows or state.crashed[front]:
            return
        hx, _ = state_extents(state)
        gap = float(state.x[front] - state.x[0] - hx[front] - hx[0])
        safe = w.responsibility.safe_distance(float(state.vx[0]), float(state.vx[front]))
        if safe <= 0.0 or gap >= safe:
            return
        record = StateHistory(tuple(self.history), self.policy_period)
        margin, _ = rear_end_margin(record, len(self.history) - 1, front, w.responsibility)
        if margin <= 0.0:  # the ego would be responsible for hitting it now
            i = self.rows.index(front)
            terms[i, TERMS.index("ego_unsafe")] = w.ego_unsafe * min(1.0, (safe - gap) / safe)


def ego_front(state: TrafficState) -> int | None:
    """Row of the first vehicle ahead of the ego whose body covers the ego's lane (None)."""
    _, hy = state_extents(state)
    inside = occupants(state, (int(state.lane[0]),), hy)
    inside[0] = False
    ahead = np.flatnonzero(inside & (state.x > state.x[0]))
    if ahead.size == 0:
        return None
    return int(ahead[np.argmin(state.x[ahead])])


def ego_time_to_collision(state: TrafficState) -> float:
    """The ego's smallest time to collision [s] with a vehicle occupying its lane, ahead
    (closing when the ego is faster) or behind (when the other is faster); inf when none
    closes. Gaps are between the bodies along the road."""
    hx, hy = state_extents(state)
    inside = occupants(state, (int(state.lane[0]),), hy)
    inside[0] = False
    best = math.inf
    for j in np.flatnonzero(inside):
        dx = float(state.x[j] - state.x[0])
        gap = abs(dx) - float(hx[j] + hx[0])
        closing = float(state.vx[0] - state.vx[j]) if dx >= 0 else float(state.vx[j] - state.vx[0])
        if gap <= 0.0:
            return 0.0
        if closing > 1e-9:
            best = min(best, gap / closing)
    return best
