"""Shared helpers of the verification tests; loads the Hypothesis profile ($HYPOTHESIS_PROFILE)."""

import numpy as np
import pytest

from marl_ribppo import TrafficState
from verification.strategies import load_profile
from verification.trace import Trace

load_profile()


def build_trace(x, y, vx, vy=None, ax=None, crashed=None, dt=0.5, adversaries=(1,)):
    """A Trace from per-state arrays of shape (T, n) (row 0 the ego)."""
    x = np.asarray(x, dtype=float)
    T, n = x.shape
    y = np.broadcast_to(np.asarray(y, dtype=float), (T, n))
    vx = np.broadcast_to(np.asarray(vx, dtype=float), (T, n))
    vy = np.zeros((T, n)) if vy is None else np.broadcast_to(np.asarray(vy, dtype=float), (T, n))
    ax = np.zeros((T, n)) if ax is None else np.broadcast_to(np.asarray(ax, dtype=float), (T, n))
    crashed = np.zeros((T, n), bool) if crashed is None else np.asarray(crashed, dtype=bool)
    states = tuple(
        TrafficState(x=x[k], y=y[k], vx=vx[k], vy=vy[k], ax=ax[k], crashed=crashed[k], time=k * dt)
        for k in range(T)
    )
    steps = T - 1
    return Trace(
        states=states,
        proposed=(1,) * steps,
        executed=(1,) * steps,
        shield_reason=("ok",) * steps,
        target_lane=tuple(int(s.lane[0]) for s in states[:-1]),
        policy_period=dt,
        adversaries=tuple(adversaries),
    )


@pytest.fixture
def make_trace():
    return build_trace
