"""Adversaries that do not learn, beside trained ones, in an adversary scene.

    python docs/adversarial/fixed_policies.py SCENE EGO EPISODES [ADVERSARY_RUN ...]

Drives HDV 0 of SCENE (a scenario name or TOML path) against the frozen EGO (``greedy`` or a
run directory) for EPISODES episodes from seed 1000 with each of: the five meta-actions held
constant, uniformly random meta-actions (seeded), and the greedy policy of every
ADVERSARY_RUN. Prints, per policy, the episodes in which the ego was at fault, the
adversary was at fault, the fault was shared, and the adversary crashed, and how often each
action was taken. docs/adversarial.md, section 6.1, shows what it printed.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Callable

import numpy as np

from marl_ribppo.adversary.env import AdversaryEnv
from marl_ribppo.adversary.policy import AdversaryNetwork

OUTCOMES = ("ego_at_fault", "adversary_fault", "shared_fault", "adversary_crashed")


def policies(runs: list[str]) -> dict[str, Callable[[np.ndarray], int]]:
    rng = np.random.default_rng(0)
    out: dict[str, Callable[[np.ndarray], int]] = {
        f"always {a}": (lambda obs, a=a: a) for a in range(5)
    }
    out["random"] = lambda obs: int(rng.integers(5))
    for run in runs:
        network = AdversaryNetwork(run)
        out[run] = network.act
    return out


def main(argv: list[str]) -> None:
    scene, ego, episodes, runs = argv[0], argv[1], int(argv[2]), argv[3:]
    env = AdversaryEnv(scene, (0,), ego)
    try:
        for name, act in policies(runs).items():
            outcomes: Counter[str] = Counter()
            actions: Counter[int] = Counter()
            for k in range(episodes):
                obs, _ = env.reset(seed=1000 + k)
                while True:
                    chosen = np.array([act(o) for o in obs])
                    actions[int(chosen[0])] += 1
                    obs, _, terminated, truncated, info = env.step(chosen)
                    if terminated or truncated:
                        metrics = info["episode_metrics"]
                        outcomes.update({key: int(metrics[key]) for key in OUTCOMES})
                        break
            counts = " ".join(f"{key} {outcomes[key]}" for key in OUTCOMES)
            print(
                f"{name:<32} episodes {episodes} {counts} actions {dict(sorted(actions.items()))}"
            )
    finally:
        env.close()


if __name__ == "__main__":
    main(sys.argv[1:])
