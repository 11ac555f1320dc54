"""`Trace`: what one falsification episode recorded, policy step by policy step.

``states[0]`` is the scene right after ``reset``; ``states[k + 1]`` the scene after policy
step ``k``. Per step ``k`` the trace also holds the ego's proposed meta-action, the action
that was executed (the shield's replacement when it vetoed), the shield's reason (a
`ShieldReason` value, ``"ok"`` without a shield) and the lane the ego's lane controller was
heading for when the step began. The crashed flags are the states' own
(`Trace.crashed`).

The trace hash (`Trace.hash`) is the sha256 of every state's `TrafficState.as_array`
rounded to 1e-6, the digest the env's determinism tests use, so that a replay on another
machine (other numpy kernels) still matches.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.responsibility import Stacked, stack_states
from marl_ribppo.state import TrafficState

FloatArray = NDArray[np.float64]
HASH_DECIMALS = 6
"""States are rounded to 10^-HASH_DECIMALS before hashing (1e-6)."""


def state_digest_bytes(state: TrafficState) -> bytes:
    """The bytes of one state that enter the trace hash (rounded to 1e-6, no -0.0)."""
    # Adding 0.0 turns -0.0 into +0.0, so that a value rounding to zero hashes the same
    # whichever side of zero it came from.
    return (np.round(state.as_array(), HASH_DECIMALS) + 0.0).tobytes()


def hash_states(states: tuple[TrafficState, ...] | list[TrafficState]) -> str:
    """sha256 hex digest of a sequence of states (see `state_digest_bytes`)."""
    digest = hashlib.sha256()
    for state in states:
        digest.update(state_digest_bytes(state))
    return digest.hexdigest()


@dataclass(frozen=True, eq=False)
class Trace:
    """One episode, sampled at the policy steps (see the module docstring)."""

    states: tuple[TrafficState, ...]
    """The scene after reset and after every policy step (steps + 1 states)."""
    proposed: tuple[int, ...]
    """The ego's proposed meta-action (an `Action` value) per step."""
    executed: tuple[int, ...]
    """The meta-action executed per step (the proposed one unless the shield vetoed)."""
    shield_reason: tuple[str, ...]
    """The shield's `ShieldReason` value per step ("ok" when it let the action through)."""
    target_lane: tuple[int, ...]
    """The ego's target lane when each step began."""
    policy_period: float
    """Seconds per policy step."""
    adversaries: tuple[int, ...] = ()
    """Rows of the adversarial HDVs (the ones the manoeuvre family drives)."""

    def __post_init__(self) -> None:
        steps = len(self.states) - 1
        if steps < 0:
            raise ValueError("a Trace needs at least the initial state")
        for name in ("proposed", "executed", "shield_reason", "target_lane"):
            if len(getattr(self, name)) != steps:
                raise ValueError(
                    f"Trace.{name} has {len(getattr(self, name))} entries, expected {steps}"
                )

    @property
    def steps(self) -> int:
        """Number of policy steps."""
        return len(self.states) - 1

    @cached_property
    def stacked(self) -> Stacked:
        """The states' fields stacked over time (computed once)."""
        return stack_states(self.states)

    @property
    def crashed(self) -> NDArray[np.bool_]:
        """Crashed flags, shape (steps + 1, n_vehicles)."""
        return self.stacked.crashed

    @property
    def ego_crash_step(self) -> int | None:
        """Index of the first state in which the ego is crashed, or None."""
        hits = np.flatnonzero(self.stacked.crashed[:, 0])
        return int(hits[0]) if hits.size else None

    def hash(self) -> str:
        """sha256 of the states rounded to 1e-6 (see `hash_states`)."""
        return hash_states(self.states)

    def interventions(self) -> int:
        """Steps at which the shield replaced the proposed action."""
        return sum(1 for reason in self.shield_reason if reason != "ok")
