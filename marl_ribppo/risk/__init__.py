"""Risk fields of the paper's risk-aware mechanism (Section III.A): pure numpy.

Public names::

    RiskParams, DEFAULT_RISK
    static_risk(dx, dy, params), dynamic_risk(dx, dy, dv, params), hybrid_risk(dx, dy, dv, params)
    risk_map(state, xs, ys, params), ego_risk(state, params), vehicle_risks(state, params)
    vehicle_risks_batch(batch, params, keep)   # every scene of a TrafficBatch at once
    plot_risk_field(out, params)   # imports matplotlib only when called

Sign conventions: ``dx = x_AV - x_HDV``, ``dy = y_AV - y_HDV``, ``dv = vx_HDV - vx_AV``.
"""

from __future__ import annotations

from marl_ribppo.risk.fields import (
    DEFAULT_RISK,
    RiskParams,
    dynamic_risk,
    ego_risk,
    hybrid_risk,
    risk_map,
    static_risk,
    vehicle_risks,
    vehicle_risks_batch,
)
from marl_ribppo.risk.plot import plot_risk_field

__all__ = [
    "DEFAULT_RISK",
    "RiskParams",
    "dynamic_risk",
    "ego_risk",
    "hybrid_risk",
    "plot_risk_field",
    "risk_map",
    "static_risk",
    "vehicle_risks",
    "vehicle_risks_batch",
]
