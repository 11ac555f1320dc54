"""How the shield's defaults were chosen, as functions that re-make every number.

``docs/shield.md`` quotes the results of these calls. The env (highway-env) is imported
inside the functions, so importing this module stays light.

* `measure_lane_change`: the lateral trajectory of the ego's real lane controller
  (highway-env's steering controller, driven by our env), sampled every 0.1 s, and the
  duration ``T`` that the shield's cubic should span to match it.
* `lane_change_risk_curve`: ``R_total`` against the distance of a single target-lane
  vehicle, for choosing ``R_safe``.
* `veto_rates`: how often the shield vetoes random meta-actions in a scenario, per reason
  and per proposed action.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.shield.core import SafetyShield, ShieldParams, ShieldReason
from marl_ribppo.state import TrafficState

COMPLETION = 0.95
"""Fraction of the lateral distance at which a lane change counts as done (0.2 m short of
the centre for 4 m lanes, a tenth of a car's width)."""


def _smooth_step(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return (3.0 - 2.0 * u) * u * u


def measure_lane_change(
    speed: float = 25.0,
    lane: int = 1,
    direction: int = -1,
    horizon: float = 3.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Lateral progress of one real lane change of the ego in an empty three-lane road.

    The ego starts centred in ``lane`` at ``speed`` (also its desired speed), proposes one
    lane change (``direction`` -1 left, +1 right), then IDLE; the env runs with
    ``policy_frequency = 10`` so that ``y`` is read every 0.1 s (the lateral controller
    acts every simulation frame whatever the policy frequency). Returns::

        t, y, progress        arrays: time [s], y [m], fraction of the lateral distance
        t50, t90, t95, t99    first time [s] the progress reaches 50 / 90 / 95 / 99 %
        duration              t95: the shield's rule for T (COMPLETION of the distance)
        least_squares         T [s] minimising the squared progress error of the cubic
        max_error             largest |cubic - measured| lateral gap [m] with T = duration
        x_r                   speed * duration / 2 [m], the paper's x_r
    """
    from marl_ribppo import parallel_env

    env = parallel_env(
        {
            "name": "empty",
            "policy_frequency": 10,
            "ego": {"lane": lane, "speed": speed, "desired_speed": speed},
        }
    )
    env.reset(seed=seed)
    state = env.traffic_state()
    lane_width = state.lane_width
    y0 = float(state.y[0])
    times, ys = [float(state.time)], [y0]
    first = Action.LANE_LEFT if direction < 0 else Action.LANE_RIGHT
    env.step({"ego_0": int(first)})
    while True:
        state = env.traffic_state()
        times.append(float(state.time))
        ys.append(float(state.y[0]))
        if state.time >= horizon - 1e-9 or not env.agents:
            break
        env.step({"ego_0": int(Action.IDLE)})
    env.close()
    t = np.array(times) - times[0]
    y = np.array(ys)
    progress = (y - y0) / (direction * lane_width)

    def first_time(level: float) -> float:
        above = np.flatnonzero(progress >= level)
        if above.size == 0:
            return math.nan
        i = int(above[0])
        if i == 0:
            return 0.0
        # Linear interpolation between the two samples around the crossing.
        p0, p1 = progress[i - 1], progress[i]
        return float(t[i - 1] + (level - p0) / (p1 - p0) * (t[i] - t[i - 1]))

    # Least-squares duration by a fine scan (no optimiser needed for one parameter).
    grid = np.linspace(0.3, horizon, 2701)
    errors = [float(np.sum((_smooth_step(t / g) - progress) ** 2)) for g in grid]
    least_squares = float(grid[int(np.argmin(errors))])
    duration = first_time(COMPLETION)
    max_error = float(np.max(np.abs(_smooth_step(t / duration) - progress))) * lane_width
    return {
        "speed": speed,
        "t": t,
        "y": y,
        "progress": progress,
        "t50": first_time(0.5),
        "t90": first_time(0.9),
        "t95": duration,
        "t99": first_time(0.99),
        "duration": duration,
        "least_squares": least_squares,
        "max_error": max_error,
        "x_r": 0.5 * speed * duration,
    }


def lane_change_scene(
    gap_behind: float | None = None,
    closing_speed: float = 0.0,
    gap_ahead: float | None = None,
    front_speed_difference: float = 0.0,
    speed: float = 25.0,
    ego_lane: int = 1,
    target_lane: int = 0,
) -> TrafficState:
    """The ego centred in ``ego_lane`` and up to two vehicles in ``target_lane``.

    ``gap_behind`` / ``gap_ahead``: bumper-to-bumper gaps [m] to a rear / front vehicle of
    the target lane (None: no such vehicle). The rear one is ``closing_speed`` faster than
    the ego, the front one ``front_speed_difference`` faster (negative: slower). Cars are
    5 m long, so a gap g puts the centres g + 5 m apart.
    """
    xs, ys, vs = [0.0], [ego_lane * 4.0], [speed]
    if gap_behind is not None:
        xs.append(-(gap_behind + 5.0))
        ys.append(target_lane * 4.0)
        vs.append(speed + closing_speed)
    if gap_ahead is not None:
        xs.append(gap_ahead + 5.0)
        ys.append(target_lane * 4.0)
        vs.append(speed + front_speed_difference)
    return TrafficState(x=xs, y=ys, vx=vs)


def lane_change_risk_curve(
    gaps: Sequence[float],
    closing_speeds: Sequence[float] = (-3.0, 0.0, 2.0, 5.0, 10.0),
    params: ShieldParams | None = None,
    behind: bool = True,
) -> dict[float, list[float]]:
    """``R_total`` of a left lane change next to one target-lane vehicle.

    For each closing speed [m/s] (the vehicle's speed minus the ego's when ``behind``,
    the ego's minus the vehicle's when ahead), the risk at each bumper-to-bumper gap [m].
    """
    shield = SafetyShield(params)
    out: dict[float, list[float]] = {}
    for dv in closing_speeds:
        risks = []
        for g in gaps:
            if behind:
                scene = lane_change_scene(gap_behind=g, closing_speed=dv)
            else:
                scene = lane_change_scene(gap_ahead=g, front_speed_difference=-dv)
            risks.append(shield.lane_change_risk(scene, -1))
        out[float(dv)] = risks
    return out


def veto_rates(
    scenario: str = "normal",
    episodes: int = 20,
    seed: int = 0,
    params: ShieldParams | None = None,
    execute: str = "shielded",
) -> dict[str, Any]:
    """Vetoes of uniformly random meta-actions of the ego, per reason and per action.

    Episode ``k`` is reset with seed ``seed + k``; the proposals come from one generator
    seeded with ``seed``. Every policy step the ego proposes an action uniformly at random
    and `SafetyShield.check` is called on it, with the ego's target lane tracked as the
    env tracks it (each executed lane change moves it by one, within the road). With
    ``execute="shielded"`` the shield's action is executed (the shield in the loop, as in
    training); with ``"proposed"`` the proposal is (the shield only watches). Returns
    counts and rates (vetoed / proposed) overall, per reason and per proposed action, and
    the number of ego collisions.
    """
    if execute not in ("shielded", "proposed"):
        raise ValueError(f"execute must be 'shielded' or 'proposed', got {execute!r}")
    from marl_ribppo import parallel_env

    shield = SafetyShield(params)
    env = parallel_env(scenario)
    rng = np.random.default_rng(seed)
    proposed = {a.name: 0 for a in Action}
    vetoed = {a.name: 0 for a in Action}
    by_reason = {r.value: 0 for r in ShieldReason if r is not ShieldReason.OK}
    by_action_reason: dict[str, dict[str, int]] = {a.name: {} for a in Action}
    risks: list[float] = []
    steps = collisions = 0
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        state = env.traffic_state()
        target_lane = int(state.lane[0])
        while env.agents:
            state = env.traffic_state()
            action = Action(int(rng.integers(len(Action))))
            decision = shield.check(state, action, target_lane=target_lane)
            steps += 1
            proposed[action.name] += 1
            if not math.isnan(decision.risk):
                risks.append(decision.risk)
            if not decision.allowed:
                vetoed[action.name] += 1
                by_reason[decision.reason.value] += 1
                cell = by_action_reason[action.name]
                cell[decision.reason.value] = cell.get(decision.reason.value, 0) + 1
            executed = decision.action if execute == "shielded" else action
            if executed.is_lane_change:
                target_lane = min(max(target_lane + executed.lane_delta, 0), state.lane_count - 1)
            _, _, _, _, infos = env.step({"ego_0": int(executed)})
            collisions += int(bool(infos.get("ego_0", {}).get("crashed", False)))
    env.close()
    total_vetoes = sum(vetoed.values())
    lane_changes = proposed["LANE_LEFT"] + proposed["LANE_RIGHT"]
    risky = by_reason["lane_change_risk"] + by_reason["target_gap"]
    return {
        "scenario": scenario,
        "episodes": episodes,
        "seed": seed,
        "execute": execute,
        "steps": steps,
        "proposed": proposed,
        "vetoed": vetoed,
        "by_reason": by_reason,
        "by_action_reason": by_action_reason,
        "veto_rate": total_vetoes / max(steps, 1),
        "veto_rate_by_action": {a: vetoed[a] / max(proposed[a], 1) for a in proposed},
        "veto_rate_by_reason": {r: c / max(steps, 1) for r, c in by_reason.items()},
        "on_road_lane_change_veto_rate": risky / max(lane_changes - by_reason["off_road"], 1),
        "median_lane_change_risk": float(np.median(risks)) if risks else math.nan,
        "collisions": collisions,
    }
