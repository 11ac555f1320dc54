"""PPO with GAE for the ego (Algorithm 1), the five variants, in one readable loop.

The loop follows CleanRL's ``ppo_atari.py``: collect ``num_steps`` steps from ``num_envs``
environments stepped in worker processes, bootstrap, compute GAE, then ``update_epochs``
epochs of minibatch updates of the clipped surrogate with a clipped value loss, an entropy
bonus and gradient clipping, the learning rate annealed linearly. With the shield on
(``ppo-s``, ``ribppo-s``) the env publishes the shield's action mask in
``infos["action_mask"]`` and the policy samples only allowed actions; the same masks are
stored and reused in the update. The balanced-reward variants train on the balanced
reward; every variant also logs the raw return.

Checkpoints are written atomically every ``checkpoint_every`` updates and at the end;
Ctrl-C writes one and stops. ``resume`` continues the step counter, the optimiser state
and the learning-rate schedule from the last checkpoint (the environments restart from
fresh, seeded episodes).
"""

from __future__ import annotations

import math
import random
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marl_ribppo.config import to_mapping
from marl_ribppo.nets import ActorCritic
from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint, save_checkpoint
from marl_ribppo.ppo.config import TrainConfig
from marl_ribppo.ppo.core import compute_gae, ppo_loss
from marl_ribppo.ppo.envs import make_vector_env
from marl_ribppo.ppo.logging import MetricsLogger, Progress

EPISODE_WINDOW = 20  # episodes averaged in the progress line and charts


class TrainingInterrupted(Exception):
    """Raised after Ctrl-C once the checkpoint has been written."""

    def __init__(self, global_step: int) -> None:
        super().__init__(f"interrupted at step {global_step}; checkpoint saved")
        self.global_step = global_step


@dataclass
class TrainResult:
    run_dir: Path
    global_step: int
    updates: int
    episodes: int


def seed_everything(seed: int) -> None:
    """Seed Python's and torch's global generators (numpy draws use explicit Generators)."""
    random.seed(seed)
    torch.manual_seed(seed)


def episode_records(infos: dict[str, Any]) -> list[dict[str, float]]:
    """The ``info["episode_metrics"]`` dicts of the environments whose episode just ended."""
    final = infos.get("final_info")
    if not final or "episode_metrics" not in final:
        return []
    episode, present = final["episode_metrics"], final["_episode_metrics"]
    keys = [k for k in episode if not k.startswith("_")]
    return [{k: float(episode[k][i]) for k in keys} for i in np.flatnonzero(present)]


def action_masks(infos: dict[str, Any], num_envs: int, n_actions: int) -> torch.Tensor | None:
    """The shield's masks as a (num_envs, n_actions) bool tensor, or None without a shield."""
    if "action_mask" not in infos:
        return None
    mask = np.asarray(infos["action_mask"], dtype=bool).reshape(num_envs, n_actions)
    return torch.as_tensor(mask)


def build_agent(
    config: TrainConfig,
    obs_shape: tuple[int, ...],
    n_actions: int,
    net: dict[str, Any] | None = None,
) -> ActorCritic:
    """The variant's actor-critic; ``net`` is a saved `NetConfig` mapping (default sizes if None)."""
    from marl_ribppo.config import from_mapping
    from marl_ribppo.nets import DEFAULT_NET, NetConfig, build_actor_critic

    sizes = DEFAULT_NET if net is None else from_mapping(NetConfig, net, "net")
    channels_per_frame = obs_shape[0] // config.frame_stack
    return build_actor_critic(
        config.variant.network, obs_shape, n_actions, channels_per_frame, sizes
    )


def train(
    config: TrainConfig,
    run_dir: Path,
    resume: bool = False,
    extra_overrides: dict[str, Any] | None = None,
) -> TrainResult:
    """Train ``config.algo`` into ``run_dir`` (see the module docstring).

    ``extra_overrides`` are scenario overrides merged over the variant's (tables merged
    key by key), for experiments such as a larger image.
    """
    if config.variant.network == "sb3":
        from marl_ribppo.ppo.baselines import train_sb3

        return train_sb3(config, run_dir, resume=resume)

    torch.set_num_threads(config.torch_threads)
    seed_everything(config.seed)
    checkpoint = load_checkpoint(run_dir / CHECKPOINT, config.algo) if resume else None
    start_update = int(checkpoint["update"]) + 1 if checkpoint else 1
    global_step = int(checkpoint["global_step"]) if checkpoint else 0

    overrides = config.env_overrides()
    for key, value in (extra_overrides or {}).items():
        overrides[key] = {**overrides.get(key, {}), **value} if isinstance(value, dict) else value
    envs = make_vector_env(
        config.scenario,
        overrides,
        balanced=config.variant.balanced,
        num_envs=config.num_envs,
        seed=config.seed * 10_007 + start_update,
        max_cycles=config.max_cycles or None,
    )
    obs_shape = tuple(envs.single_observation_space.shape or ())
    n_actions = int(envs.single_action_space.n)  # type: ignore[attr-defined]
    agent = build_agent(config, obs_shape, n_actions, checkpoint.get("net") if checkpoint else None)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.learning_rate, eps=1e-5)
    if checkpoint:
        if (
            list(checkpoint["obs_shape"]) != list(obs_shape)
            or int(checkpoint["n_actions"]) != n_actions
        ):
            envs.close()
            from marl_ribppo.ppo.checkpoint import CheckpointError

            raise CheckpointError(
                f"{run_dir / CHECKPOINT}: checkpoint was built for observations {checkpoint['obs_shape']} "
                f"and {checkpoint['n_actions']} actions, the environment gives {list(obs_shape)} and {n_actions}"
            )
        agent.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        torch.set_rng_state(checkpoint["torch_rng"])

    logger = MetricsLogger(run_dir)
    progress = Progress(config.total_steps, start=global_step)
    recent: deque[dict[str, float]] = deque(maxlen=EPISODE_WINDOW)
    episodes = int(checkpoint.get("episodes", 0)) if checkpoint else 0
    n, t_max = config.num_envs, config.num_steps

    obs = torch.zeros((t_max, n, *obs_shape))
    actions = torch.zeros((t_max, n), dtype=torch.long)
    logprobs = torch.zeros((t_max, n))
    rewards = torch.zeros((t_max, n))
    dones = torch.zeros((t_max, n))
    values = torch.zeros((t_max, n))
    masks = torch.ones((t_max, n, n_actions), dtype=torch.bool)

    def save(update: int, step: int) -> None:
        save_checkpoint(
            run_dir / CHECKPOINT,
            {
                "algo": config.algo,
                "model": agent.state_dict(),
                "optimizer": optimizer.state_dict(),
                "global_step": step,
                "update": update,
                "episodes": episodes,
                "obs_shape": list(obs_shape),
                "n_actions": n_actions,
                "net": to_mapping(agent.config),
                "config": config.to_dict(),
                "torch_rng": torch.get_rng_state(),
            },
        )
        logger.flush()

    next_obs_np, infos = envs.reset(seed=config.seed * 10_007 + start_update)
    next_obs = torch.as_tensor(next_obs_np, dtype=torch.float32)
    next_mask = action_masks(infos, n, n_actions)
    next_done = torch.zeros(n)
    completed_update, completed_step = start_update - 1, global_step
    try:
        update = start_update - 1
        # Until the budget is spent; a fresh run always makes at least one update.
        while global_step < config.total_steps or update == 0:
            update += 1
            started = time.perf_counter()
            # A budget that ends inside this rollout shortens it (at least one step).
            steps = max(1, min(t_max, math.ceil((config.total_steps - global_step) / n)))
            # Annealed by the share of the budget spent, so a resumed run with a larger
            # --total-steps continues the schedule smoothly.
            lr = (
                config.learning_rate * (1.0 - global_step / config.total_steps)
                if config.anneal_lr
                else config.learning_rate
            )
            for group in optimizer.param_groups:
                group["lr"] = lr

            # ---- rollout
            for step in range(steps):
                global_step += n
                obs[step] = next_obs
                dones[step] = next_done
                if next_mask is not None:
                    masks[step] = next_mask
                with torch.no_grad():
                    action, logprob, _, value = agent.get_action_and_value(next_obs, mask=next_mask)
                actions[step] = action
                logprobs[step] = logprob
                values[step] = value.flatten()
                next_obs_np, reward, terminated, truncated, infos = envs.step(action.numpy())
                next_obs = torch.as_tensor(next_obs_np, dtype=torch.float32)
                next_done = torch.as_tensor(
                    np.logical_or(terminated, truncated), dtype=torch.float32
                )
                rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
                next_mask = action_masks(infos, n, n_actions)
                for record in episode_records(infos):
                    episodes += 1
                    recent.append(record)
                    logger.log_episode(global_step, record)

            # ---- advantages
            with torch.no_grad():
                next_value = agent.get_value(next_obs, mask=next_mask).flatten()
                advantages, returns = compute_gae(
                    rewards[:steps],
                    values[:steps],
                    dones[:steps],
                    next_value,
                    next_done,
                    config.gamma,
                    config.gae_lambda,
                )

            # ---- update
            b_obs = obs[:steps].reshape((-1, *obs_shape))
            b_actions = actions[:steps].reshape(-1)
            b_logprobs = logprobs[:steps].reshape(-1)
            b_advantages = advantages.reshape(-1)
            b_returns = returns.reshape(-1)
            b_values = values[:steps].reshape(-1)
            b_masks = masks[:steps].reshape(-1, n_actions) if next_mask is not None else None
            batch = b_obs.shape[0]
            minibatch = max(1, batch // config.num_minibatches)
            order = np.arange(batch)
            clipfracs: list[float] = []
            # Minibatch order from a generator keyed by (seed, update): resumable as it is.
            shuffler = np.random.default_rng([config.seed, update])
            for _epoch in range(config.update_epochs):
                shuffler.shuffle(order)
                for start in range(0, batch, minibatch):
                    idx = torch.as_tensor(order[start : start + minibatch])
                    mb_mask = b_masks[idx] if b_masks is not None else None
                    _, new_logprob, entropy, new_value = agent.get_action_and_value(
                        b_obs[idx], b_actions[idx], mask=mb_mask
                    )
                    loss = ppo_loss(
                        new_logprob,
                        b_logprobs[idx],
                        b_advantages[idx],
                        new_value.flatten(),
                        b_values[idx],
                        b_returns[idx],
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
                    clipfracs.append(float(loss.clipfrac))
                if config.target_kl > 0 and float(loss.approx_kl) > config.target_kl:
                    break

            y_pred, y_true = b_values.numpy(), b_returns.numpy()
            var_y = float(np.var(y_true))
            explained = float("nan") if var_y == 0 else 1.0 - float(np.var(y_true - y_pred)) / var_y
            window_collisions = [r["collision"] for r in recent]
            logger.log_many(
                global_step,
                {
                    "charts/learning_rate": lr,
                    "charts/SPS": steps * n / max(time.perf_counter() - started, 1e-9),
                    "losses/policy_loss": loss.policy.item(),
                    "losses/value_loss": loss.value.item(),
                    "losses/entropy": loss.entropy.item(),
                    "losses/approx_kl": float(loss.approx_kl),
                    "losses/clipfrac": float(np.mean(clipfracs)),
                    **({} if math.isnan(explained) else {"losses/explained_variance": explained}),
                    **(
                        {"safety/collision_rate": float(np.mean(window_collisions))}
                        if recent
                        else {}
                    ),
                },
            )
            progress.update(
                global_step,
                float(np.mean([r["return_raw"] for r in recent])) if recent else None,
                float(np.mean(window_collisions)) if recent else None,
            )
            completed_update, completed_step = update, global_step
            if update % config.checkpoint_every == 0 or global_step >= config.total_steps:
                save(update, global_step)
    except KeyboardInterrupt:
        # The interrupted rollout is dropped: resume restarts from the last whole update.
        save(completed_update, completed_step)
        progress.close()
        logger.close()
        try:
            envs.close()
        except Exception:  # workers may already have received the same Ctrl-C
            pass
        raise TrainingInterrupted(completed_step) from None
    progress.close()
    logger.close()
    envs.close()
    return TrainResult(run_dir, global_step, completed_update, episodes)
