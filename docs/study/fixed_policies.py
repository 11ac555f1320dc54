"""Returns of three fixed policies under the settings of the paper study's first rounds.

It drives the ego of a study run (``normal``, the shield as an action mask, the MPC's
front-gap constraint off: the paper spec's settings for the shielded variants; FASTER and
SLOWER stepping from the previous target, as in the study's first two rounds) on the
study's evaluation episodes (seeds 10000 + k) with three fixed policies, each falling back
to the next allowed action when the mask forbids its first choice:

- ``faster``: FASTER, else IDLE (what the collapsed greedy policies of docs/study.md do);
- ``idle``: IDLE, else SLOWER (keeps its target speed and lane);
- ``slower``: SLOWER, else IDLE (slows to a crawl).

For each it prints the mean undiscounted return, the mean return discounted with the
trainer's gamma = 0.99, the collision episodes and the mean speed. A reward under which
``faster`` earns more than ``idle`` makes crashing the better policy, whatever the learner:

    python docs/study/fixed_policies.py 30
    python docs/study/fixed_policies.py 30 --reward collision=3 --reward speed_range=20,30
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marl_ribppo import Action
from marl_ribppo.config import deep_merge
from marl_ribppo.env.gym_env import gym_env
from marl_ribppo.ppo.evaluate import eval_overrides
from marl_ribppo.study.spec import Run, load_spec

POLICIES = {
    "faster": (Action.FASTER, Action.IDLE),
    "idle": (Action.IDLE, Action.SLOWER),
    "slower": (Action.SLOWER, Action.IDLE),
}
GAMMA = 0.99


@dataclass(frozen=True)
class Outcome:
    policy: str
    ret: float
    discounted: float
    collisions: int
    episodes: int
    mean_speed: float

    def line(self) -> str:
        return (
            f"{self.policy:>6}: return {self.ret:7.2f}  discounted {self.discounted:6.2f}  "
            f"collisions {self.collisions}/{self.episodes}  mean speed {self.mean_speed:6.2f} m/s"
        )


def parse_reward(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as a ``[reward]`` table; ``a,b`` is a pair of numbers."""
    table: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--reward expects KEY=VALUE, got {item!r}")
        parts = [float(p) for p in value.split(",")]
        table[key.strip()] = parts[0] if len(parts) == 1 else parts
    return table


def choose(first_choices: tuple[Action, ...], mask: Any) -> int:
    for action in first_choices:
        if mask is None or mask[action]:
            return int(action)
    return int(np.flatnonzero(mask)[0])


def main(episodes: int, reward: dict[str, Any] | None = None) -> list[Outcome]:
    spec = load_spec("paper")
    config = spec.train_config(Run("normal", "ppo-s", 0))
    overrides = eval_overrides(config, None)
    if reward:
        overrides = deep_merge(overrides, {"reward": reward})
    env = gym_env("normal", **overrides)
    outcomes = []
    for name, first_choices in POLICIES.items():
        returns, discounted, speeds, collisions = [], [], [], 0
        for k in range(episodes):
            _, info = env.reset(seed=spec.eval_seed + k)
            done, ret, disc, weight = False, 0.0, 0.0, 1.0
            while not done:
                action = choose(first_choices, info.get("action_mask"))
                _, r, terminated, truncated, info = env.step(action)
                ret, disc, weight = ret + r, disc + weight * r, weight * GAMMA
                done = terminated or truncated
            summary = env.par_env.episode_summary()
            collisions += int(summary["collisions"] > 0)
            returns.append(ret)
            discounted.append(disc)
            speeds.append(float(summary["mean_speed"]))
        outcome = Outcome(
            name,
            float(np.mean(returns)),
            float(np.mean(discounted)),
            collisions,
            episodes,
            float(np.mean(speeds)),
        )
        print(outcome.line(), flush=True)
        outcomes.append(outcome)
    env.close()
    return outcomes


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes", type=int, nargs="?", default=30)
    parser.add_argument("--reward", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    main(args.episodes, parse_reward(args.reward))
