"""A CleanRL-style single-file PPO on the PettingZoo parallel env: every agent (the ego and
the HDVs) acts with one shared policy; agents that leave mid-episode are masked out.

Each of the ``num_steps`` steps of a rollout stores, per agent slot, the observation,
action, log-probability, value, reward, and whether the slot held a live agent. GAE runs
per slot over the live steps; a slot's trajectory ends where its agent terminated (no
bootstrap) or where the episode was truncated (bootstrap from V of the last observation).

    python docs/examples/cleanrl_ppo.py --total-steps 20000 --seed 0
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

import marl_ribppo


class Agent(nn.Module):
    def __init__(self, obs_dim: int, n_actions: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, 1))
        self.actor = nn.Sequential(nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, n_actions))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def act(
        self, x: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        dist = Categorical(logits=self.actor(x))
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action), dist.entropy(), self.value(x)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=20_000, help="env steps")
    parser.add_argument("--num-steps", type=int, default=128, help="env steps per rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="normal")
    parser.add_argument("--lr", type=float, default=3e-4)
    args = parser.parse_args(argv)
    gamma, lam, clip, epochs = 0.99, 0.95, 0.2, 4

    torch.manual_seed(args.seed)
    env = marl_ribppo.parallel_env(args.scenario, hdv_policy="external", max_cycles=80)
    slots = list(env.possible_agents)  # ego_0, hdv_0, ...
    obs_dim = int(np.prod(env.observation_space(slots[0]).shape))
    agent = Agent(obs_dim, int(env.action_space(slots[0]).n))
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.lr, eps=1e-5)

    T, N = args.num_steps, len(slots)
    obs_buf = torch.zeros(T, N, obs_dim)
    act_buf = torch.zeros(T, N, dtype=torch.long)
    logp_buf, val_buf, rew_buf = torch.zeros(T, N), torch.zeros(T, N), torch.zeros(T, N)
    live_buf, end_buf, boot_buf = torch.zeros(T, N), torch.zeros(T, N), torch.zeros(T, N)

    observations, _ = env.reset(seed=args.seed)
    episodes, ego_returns, ego_return, steps = 0, [], 0.0, 0
    while steps < args.total_steps:
        for t in range(T):
            x = torch.zeros(N, obs_dim)
            live = torch.zeros(N)
            for i, name in enumerate(slots):
                if name in observations:
                    x[i] = torch.as_tensor(observations[name], dtype=torch.float32).flatten()
                    live[i] = 1.0
            with torch.no_grad():
                action, logp, _, value = agent.act(x)
            obs_buf[t], act_buf[t], logp_buf[t] = x, action, logp
            val_buf[t], live_buf[t] = value, live
            step = {n: int(action[i]) for i, n in enumerate(slots) if n in observations}
            observations, rewards, terms, truncs, _ = env.step(step)
            steps += 1
            for i, name in enumerate(slots):
                rew_buf[t, i] = float(rewards.get(name, 0.0))
                if terms.get(name) or truncs.get(name):
                    end_buf[t, i] = 1.0
                    if truncs.get(name) and not terms.get(name) and name in observations:
                        final = torch.as_tensor(observations[name], dtype=torch.float32)
                        with torch.no_grad():  # bootstrap a truncated trajectory
                            boot_buf[t, i] = agent.value(final.flatten()).item()
            ego_return += float(rewards.get("ego_0", 0.0))
            if not env.agents:
                episodes += 1
                ego_returns.append(ego_return)
                ego_return = 0.0
                observations, _ = env.reset()

        # GAE per slot over its live steps.
        with torch.no_grad():
            x = torch.zeros(N, obs_dim)
            for i, name in enumerate(slots):
                if name in observations:
                    x[i] = torch.as_tensor(observations[name], dtype=torch.float32).flatten()
            next_value = agent.value(x)
        advantages = torch.zeros(T, N)
        last = torch.zeros(N)
        for t in reversed(range(T)):
            following = next_value if t == T - 1 else val_buf[t + 1]
            following = torch.where(end_buf[t] > 0, boot_buf[t], following)
            delta = rew_buf[t] + gamma * following - val_buf[t]
            last = delta + gamma * lam * (1.0 - end_buf[t]) * last
            last = last * live_buf[t]
            advantages[t] = last
        returns = advantages + val_buf

        mask = live_buf.flatten() > 0
        b_obs, b_act = obs_buf.reshape(-1, obs_dim)[mask], act_buf.flatten()[mask]
        b_logp, b_adv, b_ret = (
            logp_buf.flatten()[mask],
            advantages.flatten()[mask],
            returns.flatten()[mask],
        )
        for _ in range(epochs):
            _, logp, entropy, value = agent.act(b_obs, b_act)
            ratio = (logp - b_logp).exp()
            adv = (b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)
            pg = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
            loss = pg + 0.5 * ((value - b_ret) ** 2).mean() - 0.01 * entropy.mean()
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
            optimizer.step()
        mean = float(np.mean(ego_returns[-10:])) if ego_returns else float("nan")
        print(f"steps {steps} episodes {episodes} ego return (last 10) {mean:.2f}", flush=True)
    result = {"steps": float(steps), "episodes": float(episodes), "ego_return": mean}
    return result


if __name__ == "__main__":
    main()
