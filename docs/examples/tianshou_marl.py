"""Tianshou's multi-agent collector on the highway: full episodes while the ego drives.

    pip install tianshou supersuit
    python docs/examples/tianshou_marl.py [--episodes 5] [--scenario normal]

Every vehicle of `normal` is an agent, each driven here by Tianshou's masked random policy
(put a learning `Algorithm` per agent in its place). Tianshou's `PettingZooEnv` takes an
AEC env and ends its episode as soon as one agent is done, so on the raw env an episode
stopped at the first HDV crash while the ego still drove (docs/interop.md, "Tianshou").
SuperSuit's ``black_death_v3`` keeps a crashed HDV in the episode (zero observation and
reward) until everyone is done, and the ego's end (a crash, or the time limit) ends the
others too. `EgoEnds` records, per episode, the step the ego was done at and the step the
episode ended at: they are the same step.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, ClassVar

from pettingzoo.utils.wrappers import BaseParallelWrapper


class EgoEnds(BaseParallelWrapper):  # type: ignore[misc]
    """Records ``(steps, ego_done_at, first_hdv_done_at)`` of every finished episode."""

    episodes: ClassVar[list[tuple[int, int | None, int | None]]] = []

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.steps, self.ego_done_at, self.hdv_done_at = 0, None, None
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]) -> Any:
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        self.steps += 1
        for agent in terminations:
            if terminations[agent] or truncations[agent]:
                if agent == "ego_0" and self.ego_done_at is None:
                    self.ego_done_at = self.steps
                elif agent != "ego_0" and self.hdv_done_at is None:
                    self.hdv_done_at = self.steps
        if terminations and all(terminations[a] or truncations[a] for a in terminations):
            EgoEnds.episodes.append((self.steps, self.ego_done_at, self.hdv_done_at))
        return obs, rewards, terminations, truncations, infos


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--scenario", default="normal")
    parser.add_argument("--max-cycles", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import supersuit as ss
    from pettingzoo.utils.conversions import parallel_to_aec
    from tianshou.algorithm.multiagent.marl import MultiAgentPolicy
    from tianshou.algorithm.random import MARLRandomDiscreteMaskedOffPolicyAlgorithm
    from tianshou.data import Collector
    from tianshou.env import DummyVectorEnv, PettingZooEnv

    from marl_ribppo import parallel_env

    def make() -> PettingZooEnv:
        env = parallel_env(
            args.scenario, hdv_policy="external", simulator="numpy", max_cycles=args.max_cycles
        )
        return PettingZooEnv(parallel_to_aec(ss.black_death_v3(EgoEnds(env))))

    import numpy as np

    np.random.seed(args.seed)  # noqa: NPY002 (Tianshou's random policies draw from it)
    probe = make()
    policy = MultiAgentPolicy(
        {
            agent: MARLRandomDiscreteMaskedOffPolicyAlgorithm(
                action_space=probe.action_space
            ).policy
            for agent in probe.agents
        }
    )
    venv = DummyVectorEnv([make])
    venv.seed(args.seed)
    EgoEnds.episodes.clear()
    stats = Collector(policy, venv).collect(n_episode=args.episodes, reset_before_collect=True)
    venv.close()
    episodes = list(EgoEnds.episodes)
    for steps, ego_done_at, hdv_done_at in episodes:
        print(
            f"episode: {steps} steps, the ego done at step {ego_done_at}, the first HDV "
            f"at step {hdv_done_at}"
        )
    return {
        "episodes": int(stats.n_collected_episodes),
        "agents": len(probe.agents),
        "lengths": [int(n) for n in stats.lens],
        "ends": episodes,
    }


if __name__ == "__main__":
    main(sys.argv[1:])
