"""One PPO minibatch of RIBPPO-S's network, timed eager and under ``torch.compile``
(docs/learner.md, "Where a RIBPPO-S run's time goes").

    python docs/learner/minibatch_timing.py [--minibatch 64] [--repeats 20] [--compile [--rounds 5]]

The network is the default run's (`TrainConfig()`: `ribppo-s`, 4 stacked frames of the
`normal` scenario's risk-attention image), built as training builds it, on one torch
thread. A minibatch is a forward pass of actor and critic over ``--minibatch`` random
observations, the PPO loss (`marl_ribppo.ppo.core.ppo_loss`, the run's coefficients, on
random old log-probabilities, values, advantages and returns), the backward pass, the
gradient clipping and an Adam step, as `ppo_update` does each minibatch; it prints
the mean of ``--repeats`` after 3 untimed ones, then the same for the forward pass alone
and for acting on 2 observations (the rollout's batch). ``--compile`` adds
``torch.compile(agent.get_action_and_value)`` (inductor): its compile time, then
``--rounds`` rounds that each time the eager and the compiled minibatch, one after the
other, and their medians. Nothing is written.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import torch


def timed(fn: Callable[[], Any], repeats: int) -> float:
    """Mean milliseconds of ``fn`` over ``repeats`` calls, after 3 untimed ones."""
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minibatch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--rounds", type=int, default=5, help="--compile: alternating rounds")
    args = parser.parse_args(argv)

    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.ppo.agent import build_agent
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.core import ppo_loss

    torch.set_num_threads(1)
    torch.manual_seed(0)
    config = TrainConfig()
    env = gym_env(config.scenario, simulator="numpy", **config.env_overrides())
    shape = tuple(int(n) for n in env.observation_space.shape)
    n_actions = int(env.action_space.n)
    env.close()
    agent = build_agent(config, shape, n_actions)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.learning_rate)
    obs = torch.rand((args.minibatch, *shape))
    actions = torch.randint(0, n_actions, (args.minibatch,))
    old_logprob, old_value, advantages, returns = torch.randn((4, args.minibatch))

    def minibatch(forward: Callable[..., Any]) -> None:
        _, logprob, entropy, value = forward(obs, actions)
        loss = ppo_loss(
            logprob,
            old_logprob,
            advantages,
            value.flatten(),
            old_value,
            returns,
            entropy,
            config.clip_coef,
            config.vf_coef,
            config.ent_coef,
            clip_vloss=config.clip_vloss,
            norm_adv=config.norm_adv,
        )
        optimizer.zero_grad()
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
        optimizer.step()

    params = sum(p.numel() for p in agent.parameters())
    print(f"network: {config.algo}, observation {shape}, {params} parameters, 1 thread")
    eager = timed(lambda: minibatch(agent.get_action_and_value), args.repeats)
    print(f"minibatch of {args.minibatch}, eager: {eager:.1f} ms")
    with torch.no_grad():
        fwd = timed(lambda: agent.get_action_and_value(obs, actions), args.repeats)
        two = obs[:2]
        act = timed(lambda: agent.logits(two, None), args.repeats)
    print(f"forward only: {fwd:.1f} ms; acting on 2 observations: {act:.2f} ms")
    if args.compile:
        compiled = torch.compile(agent.get_action_and_value)
        start = time.perf_counter()
        minibatch(compiled)
        print(f"torch.compile: first minibatch (compiling) {time.perf_counter() - start:.1f} s")
        # alternating rounds, so that a machine whose speed drifts weighs on both alike
        rounds: dict[str, list[float]] = {"eager": [], "compiled": []}
        for _ in range(args.rounds):
            rounds["eager"].append(
                timed(lambda: minibatch(agent.get_action_and_value), args.repeats)
            )
            rounds["compiled"].append(timed(lambda: minibatch(compiled), args.repeats))
        medians = {k: statistics.median(v) for k, v in rounds.items()}
        print(
            f"minibatch, median of {args.rounds} alternating rounds: eager "
            f"{medians['eager']:.1f} ms, compiled {medians['compiled']:.1f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
