"""TorchRL MAPPO on the highway: the four HDVs learn as one group with a shared actor and a
centralised critic (each HDV's value reads every HDV's observation), beside an ego that
keeps its lane and speed (IDLE, through its MPC and shield).

The wrapper's default group map puts ``ego_0`` in group ``ego`` and ``hdv_0 .. hdv_3`` in
group ``hdv``; this example trains the ``hdv`` group only, and the collector's policy is the
ego's fixed module followed by the HDVs' actor. (Every agent's info has the same keys, so
``group_map=MarlGroupMapType.ALL_IN_ONE_GROUP`` works as well, for a policy shared by all.)

``PettingZooWrapper(..., done_on_any=False)``: with TorchRL's default (True) any crash
between two HDVs would end the whole episode. ``use_mask=True`` marks the agents still in
the episode (``("agents", "mask")``); an HDV that has crashed has left, its observation is
zeros, and the loss here still averages over every slot (a known simplification).

    python docs/examples/torchrl_mappo.py --total-frames 20000 --seed 0
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.modules import MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import marl_ribppo

GROUP = "hdv"
IDLE = 1


def make_env(scenario: str, seed: int) -> TransformedEnv:
    env = PettingZooWrapper(
        env=marl_ribppo.parallel_env(scenario, hdv_policy="external", max_cycles=80),
        use_mask=True,
        categorical_actions=True,
        done_on_any=False,
        seed=seed,
    )
    return TransformedEnv(
        env, RewardSum(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "episode_reward")])
    )


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-frames", type=int, default=20_000)
    parser.add_argument("--frames-per-batch", type=int, default=1_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="normal")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)

    env = make_env(args.scenario, args.seed)
    spec = env.observation_spec[GROUP, "observation"]
    n_agents, obs_dim = spec.shape[0], spec.shape[-1]
    n_actions = env.full_action_spec[GROUP, "action"].space.n

    actor_net = MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=n_actions,
        n_agents=n_agents,
        centralised=False,
        share_params=True,
        depth=2,
        num_cells=64,
        activation_class=nn.Tanh,
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, [(GROUP, "observation")], [(GROUP, "logits")]),
        in_keys=[(GROUP, "logits")],
        out_keys=[(GROUP, "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(GROUP, "sample_log_prob"),
    )
    critic_net = MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=1,
        n_agents=n_agents,
        centralised=True,  # MAPPO: the value of each agent sees every observation
        share_params=True,
        depth=2,
        num_cells=64,
        activation_class=nn.Tanh,
    )
    critic = TensorDictModule(critic_net, [(GROUP, "observation")], [(GROUP, "state_value")])

    ego = TensorDictModule(
        lambda obs: torch.full(obs.shape[:-1], IDLE, dtype=torch.long),
        [("ego", "observation")],
        [("ego", "action")],
    )
    collector = Collector(
        env,
        TensorDictSequential(ego, actor),
        frames_per_batch=args.frames_per_batch,
        total_frames=args.total_frames,
        device="cpu",
        auto_register_policy_transforms=False,  # no recurrent state: no InitTracker needed
    )
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, entropy_coeff=0.01)
    loss.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        sample_log_prob=(GROUP, "sample_log_prob"),
        value=(GROUP, "state_value"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)

    frames, episode_reward = 0, float("nan")
    for batch in collector:
        frames += batch.numel()
        with torch.no_grad():
            loss.value_estimator(
                batch,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        flat = batch.reshape(-1)
        for _ in range(4):
            losses = loss(flat)
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optimizer.zero_grad()
            total.backward()
            nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optimizer.step()
        collector.update_policy_weights_()
        done = batch["next", GROUP, "done"].squeeze(-1)
        if done.any():
            episode_reward = float(batch["next", GROUP, "episode_reward"].squeeze(-1)[done].mean())
        print(f"frames {frames} mean episode reward per agent {episode_reward:.2f}", flush=True)
    collector.shutdown()
    env.close()
    return {"frames": float(frames), "episode_reward": episode_reward}


if __name__ == "__main__":
    main()
