"""``marl-ribppo bench``: speed measured side by side with a reference in the same run.

`bench_env` times policy steps per second of this env (every vehicle an agent, and scripted
HDVs) and of highway-env's own ``highway-v0`` configured with the same lanes, number of
vehicles and simulation / policy frequencies (all vehicles controlled with its MultiAgent
action and observation, and one controlled vehicle), and reports the ratios.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _best_rate(run: Callable[[], tuple[int, float]], repeats: int) -> float:
    """Best steps/s over ``repeats`` runs (the least disturbed by the rest of the machine)."""
    best = 0.0
    for _ in range(repeats):
        steps, seconds = run()
        best = max(best, steps / max(seconds, 1e-12))
    return best


def _time_ours(scenario: str, hdv_policy: str, steps: int, seed: int) -> tuple[int, float]:
    from marl_ribppo.env.parallel import HighwayParallelEnv

    env = HighwayParallelEnv(scenario, hdv_policy=hdv_policy)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed, done = 0.0, 0
    episode = 0
    while done < steps:
        if not env.agents:
            episode += 1
            env.reset(seed=seed + episode)
        actions = {a: int(rng.integers(5)) for a in env.agents}
        t0 = time.perf_counter()
        env.step(actions)
        elapsed += time.perf_counter() - t0
        done += 1
    env.close()
    return done, elapsed


def _time_highway_env(
    lanes: int,
    vehicles: int,
    sim_hz: int,
    policy_hz: int,
    all_controlled: bool,
    steps: int,
    seed: int,
) -> tuple[int, float]:
    import gymnasium
    import highway_env  # noqa: F401  (registers highway-v0)

    config: dict[str, Any] = {
        "lanes_count": lanes,
        "simulation_frequency": sim_hz,
        "policy_frequency": policy_hz,
        "duration": 10_000,
        "offscreen_rendering": True,
    }
    if all_controlled:
        config.update(
            controlled_vehicles=vehicles,
            vehicles_count=0,
            action={"type": "MultiAgentAction", "action_config": {"type": "DiscreteMetaAction"}},
            observation={
                "type": "MultiAgentObservation",
                "observation_config": {"type": "Kinematics"},
            },
        )
    else:
        config.update(controlled_vehicles=1, vehicles_count=vehicles - 1)
    env = gymnasium.make("highway-v0", config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed, done, episode = 0.0, 0, 0
    n_controlled = vehicles if all_controlled else 1
    while done < steps:
        action: Any = tuple(int(a) for a in rng.integers(5, size=n_controlled))
        if not all_controlled:
            action = action[0]
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - t0
        done += 1
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    env.close()
    return done, elapsed


def bench_env(
    scenario: str = "normal", steps: int = 400, repeats: int = 3, seed: int = 0
) -> dict[str, Any]:
    """Policy steps per second, ours against highway-env, with the ratios."""
    from marl_ribppo.scenario import load_scenario

    config = load_scenario(scenario)
    vehicles = 1 + len(config.hdv)
    lanes, sim_hz, pol_hz = config.lane_count, config.simulation_frequency, config.policy_frequency
    rates = {
        "ours_all_agents": _best_rate(
            lambda: _time_ours(scenario, "external", steps, seed), repeats
        ),
        "highway_env_all_controlled": _best_rate(
            lambda: _time_highway_env(lanes, vehicles, sim_hz, pol_hz, True, steps, seed), repeats
        ),
        "ours_scripted_hdvs": _best_rate(lambda: _time_ours(scenario, "idm", steps, seed), repeats),
        "highway_env_one_controlled": _best_rate(
            lambda: _time_highway_env(lanes, vehicles, sim_hz, pol_hz, False, steps, seed), repeats
        ),
    }
    return {
        "scenario": config.name,
        "vehicles": vehicles,
        "lanes": lanes,
        "simulation_frequency": sim_hz,
        "policy_frequency": pol_hz,
        "steps": steps,
        "steps_per_s": rates,
        "ratios": {
            "all_agents_vs_highway_env_all_controlled": rates["ours_all_agents"]
            / rates["highway_env_all_controlled"],
            "scripted_vs_highway_env_one_controlled": rates["ours_scripted_hdvs"]
            / rates["highway_env_one_controlled"],
        },
        "targets": {
            "all_agents_vs_highway_env_all_controlled": 3.0,
            "scripted_vs_highway_env_one_controlled": 1.0,
        },
    }


def format_table(table: dict[str, Any]) -> str:
    r = table["steps_per_s"]
    q = table["ratios"]
    t = table["targets"]
    lines = [
        f"bench env: scenario {table['scenario']}, {table['vehicles']} vehicles, {table['lanes']} lanes, "
        f"{table['simulation_frequency']} Hz simulation / {table['policy_frequency']} Hz policy, "
        f"{table['steps']} steps, best of repeats",
        f"{'configuration':<44} {'steps/s':>9}",
        f"{'marl-ribppo, every vehicle an agent':<44} {r['ours_all_agents']:>9.1f}",
        f"{'highway-v0, every vehicle controlled':<44} {r['highway_env_all_controlled']:>9.1f}",
        f"{'marl-ribppo, scripted HDVs (ego only)':<44} {r['ours_scripted_hdvs']:>9.1f}",
        f"{'highway-v0, one controlled vehicle':<44} {r['highway_env_one_controlled']:>9.1f}",
        f"{'ratio':<44} {'value':>9} {'target':>7}",
    ]
    for key, label in (
        ("all_agents_vs_highway_env_all_controlled", "all agents / highway-v0 all controlled"),
        ("scripted_vs_highway_env_one_controlled", "scripted HDVs / highway-v0 one controlled"),
    ):
        ok = "ok" if q[key] >= t[key] else "BELOW TARGET"
        lines.append(f"{label:<44} {q[key]:>8.2f}x {t[key]:>6.1f}x  {ok}")
    return "\n".join(lines)
