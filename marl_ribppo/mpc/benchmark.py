"""``marl-ribppo bench mpc``: the MPC's fast path against solving through cvxpy, same run.

Both controllers solve the same sequence of problems: a random closed loop of a speed
tracker behind a front vehicle whose gap and speed drift, so that warm starts matter as
they do in an episode. Reported per path: the median and 90th percentile of one solve
(milliseconds), the fallbacks, and the largest difference of the two paths' accelerations.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from marl_ribppo.mpc.params import MPCParams
from marl_ribppo.mpc.program import LongitudinalMPC
from marl_ribppo.vehicle import MAX_SPEED


def problems(n: int, seed: int = 0) -> list[tuple[float, float, float, float, float]]:
    """``n`` solve inputs (speed, previous acceleration, target speed, gap, front speed)."""
    rng = np.random.default_rng(seed)
    out = []
    speed, accel, gap, front = 22.0, 0.0, 30.0, 21.0
    for _ in range(n):
        target = float(rng.uniform(18.0, 30.0))
        gap = float(np.clip(gap + rng.normal(0.0, 3.0), -2.0, 80.0))
        front = float(np.clip(front + rng.normal(0.0, 0.5), 0.0, 35.0))
        has_front = rng.random() < 0.8
        out.append((speed, accel, target, gap if has_front else float("inf"), front))
        accel = float(np.clip(accel + rng.normal(0.0, 0.8), -6.0, 3.0))
        speed = float(np.clip(speed + 0.5 * accel, 0.0, MAX_SPEED))
    return out


def _time(
    mpc: LongitudinalMPC, inputs: Sequence[tuple[float, ...]]
) -> tuple[list[float], list[float], int]:
    seconds, accelerations, fallbacks = [], [], 0
    mpc.reset()
    for args in inputs:
        t0 = time.perf_counter()
        result = mpc.solve(*args)
        seconds.append(time.perf_counter() - t0)
        accelerations.append(result.acceleration)
        fallbacks += int(result.used_fallback)
    return seconds, accelerations, fallbacks


def bench_mpc(solves: int = 400, seed: int = 0) -> dict[str, Any]:
    """Time ``solves`` solves on both paths (see the module docstring)."""
    params = MPCParams()
    inputs = problems(solves, seed)
    table: dict[str, Any] = {"solves": solves, "horizon": params.horizon, "paths": {}}
    results = {}
    for name, fast in (("fast path (OSQP direct)", True), ("through cvxpy", False)):
        mpc = LongitudinalMPC(params, fast=fast)
        _time(mpc, inputs[:20])  # warm up (imports, first setup)
        seconds, accelerations, fallbacks = _time(mpc, inputs)
        ms = 1000.0 * np.asarray(seconds)
        results[name] = np.asarray(accelerations)
        table["paths"][name] = {
            "fast": mpc.fast,
            "median_ms": float(np.median(ms)),
            "p90_ms": float(np.percentile(ms, 90)),
            "fallbacks": fallbacks,
        }
    a, b = results.values()
    table["max_acceleration_difference"] = float(np.max(np.abs(a - b)))
    fast_row, cvxpy_row = table["paths"].values()
    table["speedup"] = cvxpy_row["median_ms"] / fast_row["median_ms"]
    return table


def format_mpc_table(table: dict[str, Any]) -> str:
    lines = [
        f"bench mpc: {table['solves']} solves of the horizon-{table['horizon']} QP, same inputs",
        f"{'path':<26} {'median ms':>10} {'p90 ms':>8} {'fallbacks':>10}",
    ]
    for name, row in table["paths"].items():
        lines.append(
            f"{name:<26} {row['median_ms']:>10.3f} {row['p90_ms']:>8.3f} {row['fallbacks']:>10}"
        )
    lines.append(
        f"speed-up of the fast path: {table['speedup']:.1f}x; largest acceleration difference "
        f"between the paths: {table['max_acceleration_difference']:.2e} m/s^2"
    )
    return "\n".join(lines)
