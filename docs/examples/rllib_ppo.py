"""RLlib multi-agent PPO on the highway: one policy for the ego, one shared by the HDVs.

The parallel env goes through RLlib's ``ParallelPettingZooEnv``; the policy mapping sends
``ego_0`` to the ``ego`` module and ``hdv_*`` to ``hdv``. An HDV that crashes is done on its
own (RLlib ends that agent's episode and keeps stepping the others). Needs
``pip install "marl-ribppo[rllib]"`` in a virtual environment of its own: RLlib pins
gymnasium to one release, which the interop extras do not share (`.ci/ray.sh` runs it).

    python docs/examples/rllib_ppo.py --iterations 5 --seed 0
"""

from __future__ import annotations

import argparse
from typing import Any

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import marl_ribppo


def policy_for(agent_id: str, *args: Any, **kwargs: Any) -> str:
    return "ego" if agent_id.startswith("ego") else "hdv"


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--batch", type=int, default=1000, help="agent steps per iteration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="normal")
    args = parser.parse_args(argv)

    scenario = args.scenario
    register_env(
        "marl_ribppo_highway",
        lambda cfg: ParallelPettingZooEnv(
            marl_ribppo.parallel_env(scenario, hdv_policy="external", max_cycles=80)
        ),
    )
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        config = (
            PPOConfig()
            .environment("marl_ribppo_highway")
            .env_runners(num_env_runners=0)
            .multi_agent(policies={"ego", "hdv"}, policy_mapping_fn=policy_for)
            .training(
                train_batch_size_per_learner=args.batch,
                minibatch_size=min(128, args.batch),
                num_epochs=2,
                lr=3e-4,
            )
            .debugging(seed=args.seed)
        )
        algo = config.build_algo()
        result: dict[str, Any] = {}
        for i in range(args.iterations):
            result = algo.train()
            runners = result.get("env_runners", {})
            returns = runners.get("module_episode_returns_mean", {})
            steps = runners.get("num_agent_steps_sampled_lifetime", {})
            steps = sum(steps.values()) if isinstance(steps, dict) else steps
            print(
                f"iteration {i + 1} agent steps {steps:.0f} "
                f"ego return {returns.get('ego', float('nan')):.2f} "
                f"hdv return {returns.get('hdv', float('nan')):.2f}",
                flush=True,
            )
        algo.stop()
    finally:
        ray.shutdown()
    runners = result.get("env_runners", {})
    returns = runners.get("module_episode_returns_mean", {})
    return {
        "iterations": float(args.iterations),
        "ego_return": float(returns.get("ego", float("nan"))),
        "hdv_return": float(returns.get("hdv", float("nan"))),
    }


if __name__ == "__main__":
    main()
