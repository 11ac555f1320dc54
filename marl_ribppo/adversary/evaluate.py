"""``marl-ribppo adversary evaluate``: how often a trained adversary provokes the ego.

The adversary drives greedily in its training scene against a frozen ego (its own, or
another with ``ego``) for ``episodes`` seeded episodes. Reported, each as a proportion with
its Clopper-Pearson interval: ``ego_at_fault_rate`` (the ego collided and the ego alone is
responsible), ``ego_at_fault_with_adversary_rate`` (that collision was with an adversary),
``adversary_fault_rate`` (the ego collided with an adversary that is responsible),
``shared_fault_rate``, ``adversary_crash_rate`` (an adversary crashed, into anybody),
``ego_collision_rate``; the ego's mean speed; the count of every responsibility rule.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.adversary.config import load_adversary_config
from marl_ribppo.adversary.env import RULE_NAMES, AdversaryEnv

RATES = {
    "ego_at_fault_rate": "ego_at_fault",
    "ego_at_fault_with_adversary_rate": "ego_at_fault_with_adversary",
    "adversary_fault_rate": "adversary_fault",
    "shared_fault_rate": "shared_fault",
    "adversary_crash_rate": "adversary_crashed",
    "ego_collision_rate": "ego_collision",
}


def adversary_inputs(
    run: Path, ego: str | None = None, scenario: str | None = None
) -> list[tuple[str, Path]]:
    """What `evaluate_adversary` reads, as `marl_ribppo.rundir.check_outputs_apart` takes
    it: the adversary run (its checkpoint, config and scene), the frozen ego's run unless
    it is the greedy ego, and ``scenario`` when it names a file."""
    from marl_ribppo.egos import GREEDY

    reads = [("adversary run", run)]
    frozen = ego if ego is not None else load_adversary_config(run).ego
    if frozen != GREEDY:
        reads.append(("ego run", Path(frozen)))
    if scenario is not None and Path(scenario).is_file():
        reads.append(("scenario file", Path(scenario)))
    return reads


def evaluate_adversary(
    run: Path,
    episodes: int = 100,
    seed: int = 0,
    ego: str | None = None,
    scenario: str | None = None,
) -> dict[str, Any]:
    """Roll the run's greedy adversary out (see the module docstring); JSON-ready.

    ``scenario`` (a name or TOML path) evaluates it in another scene instead of its own,
    e.g. its own with the ego's stack configured otherwise; the trained HDV rows and the
    observation must match (`AdversaryNetwork` checks the observation size)."""
    import torch

    from marl_ribppo.adversary.policy import AdversaryNetwork
    from marl_ribppo.adversary.trainer import SCENARIO_FILE
    from marl_ribppo.intervals import clopper_pearson, mean_interval

    config = load_adversary_config(run)
    network = AdversaryNetwork(run)
    torch.set_num_threads(1)
    env = AdversaryEnv(
        scenario or str(run / SCENARIO_FILE),
        config.hdvs,
        ego or config.ego,
        config.shield,
        config.reward,
    )
    network.check_observation(env.obs_dim, scenario or "its own scene")
    records = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            while True:
                actions = np.array([network.act(o) for o in obs])
                obs, _, terminated, truncated, info = env.step(actions)
                if terminated or truncated:
                    records.append(info["episode_metrics"])
                    break
    finally:
        env.close()
    report: dict[str, Any] = {
        name: clopper_pearson(int(sum(r[key] for r in records)), len(records))
        for name, key in RATES.items()
    }
    report["ego_mean_speed"] = mean_interval(np.array([r["ego_mean_speed"] for r in records]))
    rules = Counter(RULE_NAMES[int(r["rule"])] for r in records if r["rule"] >= 0)
    report.update(
        episodes=episodes,
        seed=seed,
        ego=ego or config.ego,
        rules=dict(sorted(rules.items())),
        adversary=str(run),
        scenario=scenario or "own",
        checkpoint_sha256=network.sha256,
    )
    return report


def format_adversary_report(report: dict[str, Any]) -> str:
    lines = [
        f"adversary evaluate: {report['adversary']} against ego {report['ego']}, "
        f"{report['episodes']} episodes from seed {report['seed']}",
        f"{'metric':<34} {'value':>8} {'95% CI':>22}",
    ]
    for name in (*RATES, "ego_mean_speed"):
        m = report[name]
        lines.append(f"{name:<34} {m['mean']:>8.3f}   [{m['ci_low']:>7.3f}, {m['ci_high']:>7.3f}]")
    rules = ", ".join(f"{k} {v}" for k, v in report["rules"].items()) or "none"
    lines.append(f"collision rules: {rules}")
    return "\n".join(lines)


def write_report(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
