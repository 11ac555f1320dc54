"""Stable-Baselines3 PPO on every agent of the highway (ego and HDVs), with SuperSuit.

One policy is shared by all five agents (parameter sharing): SuperSuit turns the parallel
env into a vector env with one slot per agent. ``black_death_v3`` keeps a slot for an agent
that has left (a crashed HDV) and feeds it zeros until the episode ends, which the vector
conversion needs (it assumes a fixed set of agents).

    python docs/examples/sb3_supersuit.py --total-steps 20000 --seed 0
"""

from __future__ import annotations

import argparse

import numpy as np
import stable_baselines3 as sb3
import supersuit as ss
import torch

import marl_ribppo


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="normal")
    parser.add_argument("--n-steps", type=int, default=256, help="PPO rollout per agent slot")
    args = parser.parse_args(argv)

    env = marl_ribppo.parallel_env(
        args.scenario, hdv_policy="external", max_cycles=80, seed=args.seed
    )
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(env))
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="stable_baselines3")
    torch.manual_seed(args.seed)  # SuperSuit's ConcatVecEnv has no seed(): no PPO(seed=...)
    model = sb3.PPO(
        "MlpPolicy",
        vec,
        n_steps=args.n_steps,
        batch_size=min(256, args.n_steps * 5),
        n_epochs=4,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=args.total_steps)

    # One greedy episode with the trained shared policy.
    test = marl_ribppo.parallel_env(args.scenario, hdv_policy="external", max_cycles=80)
    observations, _ = test.reset(seed=args.seed + 1000)
    returns: dict[str, float] = {}
    while test.agents:
        agents = list(observations)
        actions, _ = model.predict(np.stack([observations[a] for a in agents]), deterministic=True)
        step = {a: int(u) for a, u in zip(agents, actions, strict=True)}
        observations, rewards, _, _, _ = test.step(step)
        for agent, r in rewards.items():
            returns[agent] = returns.get(agent, 0.0) + float(r)
    summary = test.episode_summary()
    vec.close()
    result = {
        "timesteps": float(model.num_timesteps),
        "ego_return": returns.get("ego_0", 0.0),
        "ego_mean_speed": float(summary["mean_speed"]),
        "collisions": float(summary["collisions"]),
    }
    print(" ".join(f"{k} {v:.2f}" for k, v in result.items()))
    return result


if __name__ == "__main__":
    main()
