"""``marl-ribppo evaluate``: roll a trained ego out and report metrics with 95% intervals.

Every algorithm is evaluated the same way: its greedy policy (the most likely allowed action
for our PPO variants, ``predict(deterministic=True)`` for Stable-Baselines3), or with
``policy="sample"`` (``--policy sample``) a draw from its distribution, the policy PPO
trains and the one behind the training curves (seeded with each episode's seed), drives the ego
on the scenario it was trained on (or ``--scenario``) for ``episodes`` seeded episodes.
``--shield on`` puts the safety shield and the MPC's front-gap constraint in the ego's stack
(masking for our variants, replacement for the baselines), ``--shield off`` removes both,
and ``--front-gap on|off`` sets the gap constraint on its own; by default the run's own
stack is kept.

Metrics (each ``{"mean", "ci_low", "ci_high"}``):

- ``return_raw``: the undiscounted episode return of R_t (comparable across algorithms);
  ``return_train``: of the reward the algorithm trains on (balanced or raw);
- ``mean_speed``, ``speed_std``, ``speed_var``: the ego's speed over the episode, its
  standard deviation [m/s] and its variance [(m/s)^2] (the paper reports the variance);
- ``collision_rate``: fraction of episodes that end in a collision (Clopper-Pearson
  interval); ``collisions_per_100_episodes``: the same per 100 episodes (the paper's
  unit); ``collisions_per_100``: collisions per 100 km driven (bootstrap interval);
- ``own_breaks_per_1000_steps``: states at which the ego broke the RSS invariant by its own
  doing (`marl_ribppo.rss_monitor`, docs/verification.md, "The RSS invariant monitor"),
  per 1000 policy steps (bootstrap interval); the report also holds their count
  ``own_breaks`` and the ``monitored_steps`` it is a rate of;
- ``risky_time_s``, ``risky_time_fraction``: time in a risky area (see docs/risk_field.md);
- ``lane_changes_per_km``: lane changes per km driven (bootstrap interval);
- ``shield_interventions``: actions the shield replaced per episode (0 without a shield).

Per-episode means use Student's t interval, cut at 0 for the quantities that cannot be
negative (and at 1 for ``risky_time_fraction``).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.intervals import (
    FRACTION,
    NONNEGATIVE,
    clopper_pearson,
    mean_interval,
    ratio_interval,
)
from marl_ribppo.ppo.config import TrainConfig, load_run_config

METRICS = (
    "return_raw",
    "return_train",
    "mean_speed",
    "speed_std",
    "speed_var",
    "collision_rate",
    "collisions_per_100_episodes",
    "collisions_per_100",
    "risky_time_s",
    "risky_time_fraction",
    "lane_changes_per_km",
    "shield_interventions",
)
MONITOR_METRICS = (
    "own_breaks_per_1000_steps",
    "shield_misses_per_1000_steps",
    "emergency_brakes_per_100_steps",
)
"""Metrics of the RSS invariant monitor and of the safety model's controller (steps with no
safe acceleration; fail-safe and emergency brakes): printed after ``collisions_per_100``
and kept out of `METRICS`, which every stored evaluation (and the study's aggregate of
them) holds."""
ROWS = (
    *METRICS[: METRICS.index("collisions_per_100") + 1],
    *MONITOR_METRICS,
    *METRICS[METRICS.index("collisions_per_100") + 1 :],
)
"""The rows of `format_report`, in order."""
NAME_WIDTH = max(len(key) for key in ROWS)


def summarise(records: list[dict[str, float]], seed: int) -> dict[str, Any]:
    """The METRICS of a list of ``info["episode_metrics"]`` records; with the monitor's
    ``own_breaks`` and ``monitored_steps`` in every record (`monitored`), also
    ``own_breaks_per_1000_steps`` and the two totals."""
    col = {k: np.array([r[k] for r in records], dtype=np.float64) for k in records[0]}
    km = col["distance_m"] / 1000.0
    rate = clopper_pearson(int(col["collision"].sum()), len(records))
    report: dict[str, Any] = {
        "return_raw": mean_interval(col["return_raw"]),
        "return_train": mean_interval(col["return_train"]),
        "mean_speed": mean_interval(col["mean_speed"]),  # may be < 0: a vehicle may reverse
        "speed_std": mean_interval(col["speed_std"], bounds=NONNEGATIVE),
        "speed_var": mean_interval(col["speed_std"] ** 2, bounds=NONNEGATIVE),
        "collision_rate": rate,
        "collisions_per_100_episodes": {k: 100.0 * v for k, v in rate.items()},
        "collisions_per_100": ratio_interval(col["collision"], km, 100.0, seed),
    }
    if "own_breaks" in col and "monitored_steps" in col:
        breaks, steps = col["own_breaks"], col["monitored_steps"]
        report["own_breaks_per_1000_steps"] = ratio_interval(breaks, steps, 1000.0, seed + 2)
        report["own_breaks"] = int(breaks.sum())
        report["monitored_steps"] = int(steps.sum())
    if "shield_misses" in col and "emergency_brakes" in col:
        length = col["length"]
        report["shield_misses_per_1000_steps"] = ratio_interval(
            col["shield_misses"], length, 1000.0, seed + 3
        )
        report["emergency_brakes_per_100_steps"] = ratio_interval(
            col["emergency_brakes"], length, 100.0, seed + 4
        )
    return report | {
        "risky_time_s": mean_interval(col["risky_time_s"], bounds=NONNEGATIVE),
        "risky_time_fraction": mean_interval(col["risky_time_fraction"], bounds=FRACTION),
        "lane_changes_per_km": ratio_interval(col["lane_changes"], km, 1.0, seed + 1),
        "shield_interventions": mean_interval(col["shield_interventions"], bounds=NONNEGATIVE),
    }


def monitored(
    metrics: dict[str, float], states: list[Any], policy_period: float
) -> dict[str, float]:
    """An episode's ``metrics`` with the RSS invariant monitor's verdict on its ``states``
    (the `TrafficState` after reset and after every step): ``own_breaks`` and
    ``monitored_steps``."""
    from marl_ribppo.responsibility import StateHistory
    from marl_ribppo.rss_monitor import rss_invariant

    verdict = rss_invariant(StateHistory(tuple(states), policy_period))
    return metrics | {
        "own_breaks": float(verdict.own_breaks),
        "monitored_steps": float(verdict.steps),
    }


def eval_overrides(
    config: TrainConfig, shield: str | None, front_gap: str | None = None
) -> dict[str, Any]:
    """The run's env overrides with the safety stack switched as asked.

    ``shield`` on / off / None (as trained): ``on`` masks for our PPO variants (their
    policies read the mask) and replaces for the Stable-Baselines3 baselines, and it turns
    the MPC's front-gap constraint on with it (``off`` off), unless ``front_gap`` (on / off)
    sets that on its own; both None keep the run's own stack.
    """
    from marl_ribppo.config import deep_merge
    from marl_ribppo.ppo.learners import learner_for
    from marl_ribppo.scenario import safety_overrides

    overrides = config.env_overrides()
    if shield is None and front_gap is None:
        return overrides
    mode = overrides["shield"]["mode"]
    gap = overrides["ego"]["front_gap_constraint"]
    if shield is not None:
        on = shield == "on"
        mode = learner_for(config).shield_mode if on else "off"
        gap = on
    if front_gap is not None:
        gap = front_gap == "on"
    return deep_merge(overrides, safety_overrides(mode, front_gap=gap))


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads (the run's ``torch_threads``, as in
    training), then restore the caller's count. Torch's default of one thread per core makes
    a greedy evaluation several times slower beside other CPU-bound processes (docs/study.md,
    "Where it stands")."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def evaluate(
    run_dir: Path,
    episodes: int,
    scenario: str | None = None,
    seed: int = 0,
    shield: str | None = None,
    gif: Path | None = None,
    front_gap: str | None = None,
    simulator: str | None = None,
    policy: str = "greedy",
) -> dict[str, Any]:
    """Evaluate the run in ``run_dir``; returns the JSON-ready report.

    ``simulator`` (``highway`` / ``numpy``) overrides the simulator; None evaluates on the
    run's own (its ``simulator`` setting, by default the scenario's)."""
    from marl_ribppo.config import deep_merge
    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.ppo.envs import EpisodeMetrics
    from marl_ribppo.ppo.policy import load_policy
    from marl_ribppo.scenario import simulator_overrides

    config = load_run_config(run_dir)
    with torch_threads(config.torch_threads):
        driver = load_policy(run_dir, config, policy)
        name = scenario or config.scenario
        overrides = deep_merge(
            eval_overrides(config, shield, front_gap), simulator_overrides(simulator)
        )

        def make_env() -> Any:
            base = gym_env(
                name,
                max_cycles=config.max_cycles or None,
                render_mode="rgb_array" if gif else None,
                **overrides,
            )
            return EpisodeMetrics(base, balanced=config.variant.balanced)

        env = make_env()
        base = env.unwrapped
        period = 1.0 / base.par_env.config.policy_frequency
        seeds = [seed + k for k in range(episodes)]
        batched = (
            base.par_env.config.simulator == "numpy"
            and gif is None
            and policy == "greedy"
            and hasattr(driver, "act_batch")
        )
        if batched:
            env.close()
            records = batched_records(make_env, driver, seeds, period)
        else:
            records = one_by_one_records(env, driver, seeds, period, gif)
        report: dict[str, Any] = summarise(records, seed)
        report.update(
            episodes=episodes,
            algo=config.algo,
            scenario=str(name),
            seed=seed,
            policy=policy,
            simulator=base.par_env.config.simulator,
        )
        return report


def one_by_one_records(
    env: Any, driver: Any, seeds: Sequence[int], period: float, gif: Path | None
) -> list[dict[str, float]]:
    """The `monitored` records of episodes ``seeds`` run one after the other on ``env``
    (an `marl_ribppo.ppo.envs.EpisodeMetrics` env, closed at the end), the first drawn
    into ``gif`` when given."""
    base = env.unwrapped
    records: list[dict[str, float]] = []
    frames: list[Any] = []
    for k, episode_seed in enumerate(seeds):
        obs, info = env.reset(seed=episode_seed)
        driver.reset(episode_seed)
        states = [base.traffic_state()]
        record = gif is not None and k == 0
        if record:
            frames.append(base.render())
        while True:
            action = driver.act(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            states.append(base.traffic_state())
            if record:
                frames.append(base.render())
            if terminated or truncated:
                records.append(monitored(info["episode_metrics"], states, period))
                break
    env.close()
    if gif is not None:
        from marl_ribppo.gif import save_gif

        save_gif(gif, frames, base.par_env.config.policy_frequency)
    return records


BATCH = 64
"""Episodes `batched_records` steps together at most."""


def batched_records(
    make_env: Callable[[], Any], driver: Any, seeds: Sequence[int], period: float
) -> list[dict[str, float]]:
    """The `monitored` records of greedy episodes ``seeds`` (one each) on the numpy
    simulator, up to `BATCH` at a time as the scenes of one `marl_ribppo.sim.BatchSim`:
    the live episodes' actions from one forward pass (``driver.act_batch``, each the
    action the policy gives alone), their ego MPCs solved in one call, the frames of all
    scenes at once. ``make_env`` builds one `marl_ribppo.ppo.envs.EpisodeMetrics` env;
    each record is the one the episode gives alone on its own env."""
    from marl_ribppo.env.vector import new_batch, step_scenes

    records: list[dict[str, float]] = []
    for start in range(0, len(seeds), BATCH):
        chunk = seeds[start : start + BATCH]
        envs = [make_env() for _ in chunk]
        pars = [env.unwrapped.par_env for env in envs]
        sim = new_batch(pars)
        obs, infos = [], []
        for env, episode_seed in zip(envs, chunk, strict=True):
            o, info = env.reset(seed=episode_seed)
            obs.append(o)
            infos.append(info)
        states = [[env.unwrapped.traffic_state()] for env in envs]
        done: list[dict[str, float] | None] = [None] * len(envs)
        live = list(range(len(envs)))
        while live:
            actions = driver.act_batch([obs[i] for i in live], [infos[i] for i in live])
            outputs = step_scenes(
                sim,
                [envs[i] for i in live],
                [pars[i] for i in live],
                actions,
                pars[0].config.frames_per_step,
            )
            for i, output in zip(live, outputs, strict=True):
                obs[i], _, terminated, truncated, infos[i] = output
                states[i].append(envs[i].unwrapped.traffic_state())
                if terminated or truncated:
                    done[i] = monitored(infos[i]["episode_metrics"], states[i], period)
            live = [i for i in live if done[i] is None]
        for env in envs:
            env.close()
        records += [r for r in done if r is not None]
    return records


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"evaluate: algo {report['algo']}, scenario {report['scenario']}, {report['episodes']} episodes, seed {report['seed']}"
        + (f", policy {report['policy']}" if report.get("policy", "greedy") != "greedy" else "")
        + (
            f", simulator {report['simulator']}"
            if report.get("simulator", "highway") != "highway"
            else ""
        ),
        f"{'metric':<{NAME_WIDTH}} {'mean':>10} {'95% CI':>23}",
    ]
    for key in ROWS:
        if key not in report:  # a report written before the monitor existed
            continue
        m = report[key]
        lines.append(
            f"{key:<{NAME_WIDTH}} {m['mean']:>10.3f}   [{m['ci_low']:>8.3f}, {m['ci_high']:>8.3f}]"
        )
    return "\n".join(lines)


def write_json(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2))
