"""AgileRL IPPO on the highway: one network per agent group (``ego`` and ``hdv``, from the
agent names), trained on a vector of environments.

Each environment is wrapped in SuperSuit's ``black_death_v3``: AgileRL's vector env fills
the observations of agents that have left with NaN, and IPPO's networks then fail on the
first crashed HDV. ``black_death`` keeps every agent present until the episode ends, with
zero observations and rewards once it has left. Needs AgileRL in a virtual environment of
its own (it pins ``pettingzoo<1.27``; this package runs on PettingZoo 1.26 without
PettingZoo's registry).

    python docs/examples/agilerl_ippo.py --total-steps 20000 --seed 0
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import supersuit as ss
import torch
from agilerl.algorithms import IPPO
from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv

import marl_ribppo


def make_env(scenario: str):
    return ss.black_death_v3(
        marl_ribppo.parallel_env(scenario, hdv_policy="external", max_cycles=80)
    )


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=20_000, help="vector env steps")
    parser.add_argument("--learn-step", type=int, default=128, help="steps per rollout")
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="normal")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)

    probe = make_env(args.scenario)
    agent_ids = list(probe.possible_agents)
    vec_env = AsyncPettingZooVecEnv([lambda: make_env(args.scenario)] * args.num_envs)
    agent = IPPO(
        observation_spaces=[probe.observation_space(a) for a in agent_ids],
        action_spaces=[probe.action_space(a) for a in agent_ids],
        agent_ids=agent_ids,
        learn_step=args.learn_step,
        batch_size=64,
        lr=3e-4,
        device="cpu",
    )
    obs, info = vec_env.reset(seed=args.seed)
    done = {a: np.zeros(args.num_envs) for a in agent_ids}
    scores = np.zeros(args.num_envs)
    finished: list[float] = []
    steps = 0
    while steps < args.total_steps:
        fields = [defaultdict(list) for _ in range(6)]
        states, actions, log_probs, rewards, dones, values = fields
        for _ in range(args.learn_step):
            action, log_prob, _, value = agent.get_action(obs=obs, infos=info)
            next_obs, reward, termination, truncation, info = vec_env.step(action)
            steps += 1
            scores += np.nan_to_num(np.asarray(reward["ego_0"], dtype=float))
            for a in obs:
                states[a].append(obs[a])
                actions[a].append(action[a])
                log_probs[a].append(log_prob[a])
                rewards[a].append(reward[a])
                values[a].append(value[a])
                dones[a].append(done[a])
            done = {
                a: np.logical_or(termination[a], truncation[a]).astype(float) for a in termination
            }
            obs = next_obs
            for i in np.flatnonzero(done["ego_0"]):  # the ego's episode ends every agent's
                finished.append(float(scores[i]))
                scores[i] = 0.0
        agent.learn((states, actions, log_probs, rewards, dones, values, next_obs, done))
        last = float(np.mean(finished[-10:])) if finished else float("nan")
        print(f"steps {steps} episodes {len(finished)} ego return (last 10) {last:.2f}", flush=True)
    vec_env.close()
    return {"steps": float(steps), "episodes": float(len(finished)), "ego_return": last}


if __name__ == "__main__":
    main()
