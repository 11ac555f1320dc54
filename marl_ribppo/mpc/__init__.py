"""The ego's longitudinal model-predictive speed controller.

- `params`: `MPCParams` (the scenario's ``[mpc]`` table), `MPCResult`, solver settings
  (no cvxpy import);
- `program`: `LongitudinalMPC`, the QP written once in cvxpy (DPP), its Clarabel retry and
  its explicit fallback rule;
- `fast`: the fast path that calls OSQP directly on the data cvxpy compiled;
- `batched`: `BatchedQP`, the program condensed and solved for many parameter vectors at
  once by an interior-point method (``[mpc] solver = "ipm"``, `solve_many`).

cvxpy loads when the first controller is built, not with this package.
"""

from __future__ import annotations

from marl_ribppo.mpc.params import FALLBACK_TAU, FAR_GAP, OSQP_SETTINGS, MPCParams, MPCResult
from marl_ribppo.mpc.program import LongitudinalMPC, MPCRequest, solve_many

__all__ = [
    "FALLBACK_TAU",
    "FAR_GAP",
    "OSQP_SETTINGS",
    "LongitudinalMPC",
    "MPCParams",
    "MPCRequest",
    "MPCResult",
    "solve_many",
]
