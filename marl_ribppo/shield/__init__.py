"""The safety-assisted mechanism of the paper's Section VI: pure numpy.

Public names::

    ShieldParams, ShieldReason, ShieldDecision, SafetyShield, LaneChangeProfile
    rss_safe_distance(v_rear, v_front, response_time, accel_max, brake_min, brake_max)
    smooth_step(u)                                             # the normalised lane-change cubic
    bench_shield(repeats, seed), format_shield_table(table)   # marl-ribppo bench shield
    plot_shield(out, params, scene)                            # imports matplotlib when called

Typical use, once per policy step of the ego::

    shield = SafetyShield(ShieldParams())
    decision = shield.check(state, proposed_action, target_lane=lane_controller_target)
    execute(decision.action)

See ``docs/shield.md`` for the rules, the parameters and their calibration.
"""

from __future__ import annotations

from marl_ribppo.shield.benchmark import bench_shield, format_shield_table
from marl_ribppo.shield.core import (
    LaneChangeProfile,
    SafetyShield,
    ShieldDecision,
    ShieldParams,
    ShieldReason,
    rss_safe_distance,
    smooth_step,
)
from marl_ribppo.shield.plot import plot_shield

__all__ = [
    "LaneChangeProfile",
    "SafetyShield",
    "ShieldDecision",
    "ShieldParams",
    "ShieldReason",
    "bench_shield",
    "format_shield_table",
    "plot_shield",
    "rss_safe_distance",
    "smooth_step",
]
