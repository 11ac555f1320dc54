"""The paper study's evaluation of a policy that always asks for FASTER.

It drives the ego of a study run (``normal``, the shield as an action mask, the MPC's
front-gap constraint off: the paper spec's settings for the shielded variants) with
FASTER whenever the mask allows it and IDLE otherwise, on the study's evaluation episodes
(seeds 10000 + k), and prints the collision episodes and the mean speed, to compare with
the trained runs' ``eval.json``:

    python docs/study/always_faster.py 100
"""

from __future__ import annotations

import sys

import numpy as np

from marl_ribppo import Action
from marl_ribppo.env.gym_env import gym_env
from marl_ribppo.ppo.evaluate import eval_overrides
from marl_ribppo.study.spec import Run, load_spec


def main(episodes: int) -> tuple[int, float]:
    spec = load_spec("paper")
    config = spec.train_config(Run("normal", "ppo-s", 0))
    env = gym_env("normal", **eval_overrides(config, None))
    collisions, speeds = 0, []
    for k in range(episodes):
        _, info = env.reset(seed=spec.eval_seed + k)
        done = False
        while not done:
            mask = info.get("action_mask")
            allowed = [a for a in (Action.FASTER, Action.IDLE) if mask is None or mask[a]]
            action = int(allowed[0]) if allowed else int(np.flatnonzero(mask)[0])
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        summary = env.par_env.episode_summary()
        collisions += int(summary["collisions"] > 0)
        speeds.append(float(summary["mean_speed"]))
    env.close()
    mean_speed = float(np.mean(speeds))
    print(
        f"always FASTER: {collisions} of {episodes} episodes collide, mean speed {mean_speed:.3f}"
    )
    return collisions, mean_speed


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)
