"""skrl's IPPO or MAPPO on the multi-agent highway: the ego and four HDVs learn together.

    pip install skrl supersuit
    python docs/examples/skrl_ippo.py [--algo ippo|mappo] [--timesteps 1000] [--scenario normal]

Every vehicle of `normal` is an agent (``hdv_policy="external"``; the ego keeps its shield
and MPC). skrl's PettingZoo wrapper needs a fixed set of agents, and ours leave the episode
when they crash; SuperSuit's ``black_death_v3`` keeps a departed agent in the episode with a
zero observation and reward until everyone is done, which skrl then steps through
(docs/interop.md, "skrl"). MAPPO's centralised critic reads the env's global state
(``state_space``, `TrafficState` flattened). Each agent has its own policy and value
networks, two small MLPs over its 36 kinematics features.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def build(algo: str, scenario: str, max_cycles: int, rollouts: int) -> tuple[Any, Any]:
    """The wrapped env and the skrl multi-agent of ``algo`` (``ippo`` or ``mappo``)."""
    import supersuit as ss
    import torch
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import CategoricalMixin, DeterministicMixin, Model

    from marl_ribppo import parallel_env

    env = wrap_env(
        ss.black_death_v3(
            parallel_env(scenario, hdv_policy="external", simulator="numpy", max_cycles=max_cycles)
        ),
        wrapper="pettingzoo",
    )

    class Policy(CategoricalMixin, Model):  # type: ignore[misc]
        def __init__(self, observation_space: Any, action_space: Any, device: Any) -> None:
            Model.__init__(
                self, observation_space=observation_space, action_space=action_space, device=device
            )
            CategoricalMixin.__init__(self, unnormalized_log_prob=True)
            n = observation_space.shape[0]
            self.net = torch.nn.Sequential(
                torch.nn.Linear(n, 64), torch.nn.Tanh(), torch.nn.Linear(64, action_space.n)
            )

        def compute(self, inputs: dict[str, Any], role: str = "") -> Any:
            return self.net(inputs["observations"]), {}

    class Value(DeterministicMixin, Model):  # type: ignore[misc]
        def __init__(self, space: Any, action_space: Any, device: Any, key: str) -> None:
            Model.__init__(self, observation_space=space, state_space=space, device=device)
            DeterministicMixin.__init__(self)
            self.key = key
            self.net = torch.nn.Sequential(
                torch.nn.Linear(space.shape[0], 64), torch.nn.Tanh(), torch.nn.Linear(64, 1)
            )

        def compute(self, inputs: dict[str, Any], role: str = "") -> Any:
            return self.net(inputs[self.key]), {}

    agents = env.possible_agents
    if algo == "ippo":
        from skrl.multi_agents.torch.ippo import IPPO as Agent
        from skrl.multi_agents.torch.ippo import IPPO_CFG as Cfg

        value_space, key = env.observation_spaces, "observations"
    else:
        from skrl.multi_agents.torch.mappo import MAPPO as Agent
        from skrl.multi_agents.torch.mappo import MAPPO_CFG as Cfg

        value_space, key = env.state_spaces, "states"
    models = {
        a: {
            "policy": Policy(env.observation_space(a), env.action_space(a), env.device),
            "value": Value(value_space[a], env.action_space(a), env.device, key),
        }
        for a in agents
    }
    memories = {a: RandomMemory(memory_size=rollouts, num_envs=env.num_envs) for a in agents}
    cfg = Cfg(rollouts=rollouts, learning_epochs=2, mini_batches=2)
    for name in (  # skrl 2.1 expands an empty dict default to no agent: give one per agent
        "learning_rate_scheduler_kwargs",
        "observation_preprocessor_kwargs",
        "state_preprocessor_kwargs",
        "value_preprocessor_kwargs",
    ):
        setattr(cfg, name, {a: {} for a in agents})
    cfg.experiment.write_interval = 0  # no TensorBoard files
    cfg.experiment.checkpoint_interval = 0
    agent = Agent(
        possible_agents=agents,
        models=models,
        memories=memories,
        observation_spaces=env.observation_spaces,
        state_spaces=env.state_spaces,
        action_spaces=env.action_spaces,
        device=env.device,
        cfg=cfg,
    )
    return env, agent


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=("ippo", "mappo"), default="ippo")
    parser.add_argument("--timesteps", type=int, default=1000)
    parser.add_argument("--scenario", default="normal")
    parser.add_argument("--max-cycles", type=int, default=80)
    parser.add_argument("--rollouts", type=int, default=64)
    args = parser.parse_args(argv)
    from skrl.trainers.torch import SequentialTrainer

    env, agent = build(args.algo, args.scenario, args.max_cycles, args.rollouts)
    trainer = SequentialTrainer(
        env=env, agents=agent, cfg={"timesteps": args.timesteps, "headless": True}
    )
    trainer.train()
    env.close()
    print(f"{args.algo}: trained {args.timesteps} steps on {args.scenario}")
    return {"algo": args.algo, "timesteps": args.timesteps, "agents": list(env.possible_agents)}


if __name__ == "__main__":
    main(sys.argv[1:])
