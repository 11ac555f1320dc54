"""``marl-ribppo bench shield``: the shield's latency beside the reference loop, in one run.

`bench_shield` times three calls on the same random 6-HDV scenes:

* ``check``: `SafetyShield.check` of a lane change (the expensive path: selection, both
  target lanes' neighbours, Eq. (15) over the samples and the risk set);
* ``mask``: `SafetyShield.mask`, all five actions (the two lane changes share one pass);
* ``reference``: `marl_ribppo.shield.reference.reference_check` of the same lane change,
  a Python loop over samples and vehicles.

Each call is timed on its own with ``time.perf_counter_ns``; the table reports the median
and the 99th percentile, and checks per second from the mean. Numbers depend on the
machine; the ratios are what carries over.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.shield.core import SafetyShield, ShieldParams
from marl_ribppo.shield.reference import reference_check
from marl_ribppo.state import TrafficState

TARGET_US = 50.0
"""Latency target of a lane-change check with six HDVs [us] (median)."""

N_SCENES = 64


def random_scene(rng: np.random.Generator, n_hdvs: int = 6, lane_count: int = 3) -> TrafficState:
    """A plausible highway scene: ego in the middle lane, HDVs in every lane around it.

    HDVs of one lane are at least 7 m apart (centre to centre) and never overlap the ego;
    lateral positions jitter by up to 0.3 m around the lane centres.
    """
    ego_lane = lane_count // 2
    xs, lanes = [0.0], [ego_lane]
    while len(xs) < n_hdvs + 1:
        x = float(rng.uniform(-60.0, 80.0))
        lane = int(rng.integers(lane_count))
        if all(abs(x - xo) >= 7.0 for xo, lo in zip(xs, lanes, strict=True) if lo == lane):
            xs.append(x)
            lanes.append(lane)
    n = len(xs)
    y = np.array(lanes, dtype=float) * 4.0 + rng.uniform(-0.3, 0.3, n)
    vx = np.concatenate(([rng.uniform(20.0, 28.0)], rng.uniform(15.0, 32.0, n - 1)))
    return TrafficState(
        x=xs, y=y, vx=vx, ax=rng.uniform(-2.0, 1.0, n), lane_count=lane_count, lane_width=4.0
    )


def _time_calls(
    fn: Callable[[TrafficState], Any], scenes: list[TrafficState], repeats: int
) -> list[float]:
    """Latency of each of ``repeats`` calls [us], cycling through the scenes."""
    for scene in scenes[:8]:  # warm-up: caches, lazy imports
        fn(scene)
    out = []
    clock = time.perf_counter_ns
    for i in range(repeats):
        scene = scenes[i % len(scenes)]
        t0 = clock()
        fn(scene)
        out.append((clock() - t0) / 1000.0)
    return out


def _summary(latencies: list[float]) -> dict[str, float]:
    ordered = sorted(latencies)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    mean = statistics.fmean(ordered)
    return {
        "calls": float(len(ordered)),
        "median_us": statistics.median(ordered),
        "p99_us": p99,
        "per_second": 1e6 / mean if mean > 0 else float("inf"),
    }


def bench_shield(repeats: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Latency of a lane-change `check`, of `mask` and of the reference loop.

    ``repeats`` calls of ``check`` and ``mask`` and ``max(20, repeats // 20)`` of the
    (slow) reference, on `N_SCENES` random 6-HDV scenes drawn from ``seed``. Returns a dict
    with one entry per call (``calls``, ``median_us``, ``p99_us``, ``per_second``), the
    ratios of the reference median to the others' medians, and the target.
    """
    if repeats < 1:
        raise ValueError(f"bench_shield: repeats must be >= 1, got {repeats}")
    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng) for _ in range(N_SCENES)]
    params = ShieldParams()
    shield = SafetyShield(params)
    left = Action.LANE_LEFT
    table: dict[str, Any] = {
        "check": _summary(_time_calls(lambda s: shield.check(s, left), scenes, repeats)),
        "mask": _summary(_time_calls(shield.mask, scenes, repeats)),
        "reference": _summary(
            _time_calls(lambda s: reference_check(s, left, params), scenes, max(20, repeats // 20))
        ),
    }
    ref = table["reference"]["median_us"]
    table["speedup_check"] = ref / table["check"]["median_us"]
    table["speedup_mask"] = ref / table["mask"]["median_us"]
    table["target_us"] = TARGET_US
    table["meets_target"] = table["check"]["median_us"] < TARGET_US
    table["hdvs"] = 6
    table["n_samples"] = params.n_samples
    return table


def format_shield_table(table: dict[str, Any]) -> str:
    """The `bench_shield` result as a text table with ratios and the target."""
    rows = [
        ("check (lane change)", table["check"], 1.0 / table["speedup_check"]),
        ("mask (all 5 actions)", table["mask"], 1.0 / table["speedup_mask"]),
        ("reference loop check", table["reference"], 1.0),
    ]
    lines = [
        f"shield, {table['hdvs']} HDVs, N = {table['n_samples']} samples",
        f"{'call':<22}{'calls':>7}{'median us':>11}{'p99 us':>9}{'per s':>10}{'vs ref':>9}",
    ]
    for name, r, ratio in rows:
        lines.append(
            f"{name:<22}{int(r['calls']):>7}{r['median_us']:>11.1f}{r['p99_us']:>9.1f}"
            f"{r['per_second']:>10.0f}{ratio:>9.3f}"
        )
    verdict = "meets" if table["meets_target"] else "misses"
    lines.append(
        f"check median {table['check']['median_us']:.1f} us {verdict} the "
        f"{table['target_us']:g} us target; {table['speedup_check']:.0f}x faster than the "
        f"reference loop (mask: {table['speedup_mask']:.0f}x)"
    )
    return "\n".join(lines)
