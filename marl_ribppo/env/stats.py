"""Per-episode statistics of the ego, as `HighwayParallelEnv.episode_summary` reports them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from marl_ribppo.shield import ShieldReason

SHIELD_REASON_KEYS = tuple(r.value for r in ShieldReason if r is not ShieldReason.OK)
"""The veto reasons counted per episode (every `ShieldReason` but OK)."""


@dataclass
class EpisodeStats:
    """What the env accumulates over an episode (one instance per episode)."""

    steps: int = 0
    speed_sum: float = 0.0
    """Sum of the ego's speed after each step [m/s]."""
    collisions: int = 0
    lane_changes: int = 0
    """Steps after which the ego's lane index changed."""
    goal_reached: bool = False
    off_road: bool = False
    """Whether the ego left the road (a crash: see `marl_ribppo.env.parallel`)."""
    mpc_fallbacks: int = 0
    emergency_brakes: int = 0
    """Steps the MPC's emergency brake commanded (`MPCParams.emergency_brake`), or the
    safety model's fail-safe brake (`marl_ribppo.safety`)."""
    shield_misses: int = 0
    """Steps at which no acceleration the ego could command kept the safety model's margin
    one step ahead (the fail-safe brake was applied all the same)."""
    risky_time: float = 0.0
    """Time the ego's risk exceeded the scenario's ``risk_threshold`` [s]."""
    shield: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SHIELD_REASON_KEYS, 0))
    """Vetoes by reason."""

    def summary(self, time: float, distance: float) -> dict[str, Any]:
        """The JSON-ready metrics (``time`` [s] and ``distance`` [m] come from the state)."""
        return {
            "steps": self.steps,
            "time_s": time,
            "distance_m": distance,
            "mean_speed": self.speed_sum / max(self.steps, 1),
            "collisions": self.collisions,
            "lane_changes": self.lane_changes,
            "goal_reached": self.goal_reached,
            "off_road": self.off_road,
            "mpc_fallbacks": self.mpc_fallbacks,
            "emergency_brakes": self.emergency_brakes,
            "shield_misses": self.shield_misses,
            "risky_time_s": self.risky_time,
            "risky_time_fraction": self.risky_time / max(time, 1e-9),
            "shield_interventions": sum(self.shield.values()),
            "shield_interventions_by_reason": dict(self.shield),
        }
