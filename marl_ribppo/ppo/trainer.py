"""PPO with GAE for the ego (Algorithm 1), the five variants, in one readable loop.

`train` follows CleanRL's ``ppo_atari.py``, top to bottom: set up, then for every update
collect ``num_steps`` steps from ``num_envs`` environments stepped in worker processes
(`collect_rollout`), bootstrap and compute GAE (`advantages`), run ``update_epochs`` epochs
of minibatch updates of the clipped surrogate with a clipped value loss, an entropy bonus
and gradient clipping (`update_policy`), and log (`log_update`); the learning rate is
annealed linearly. With the shield on (``ppo-s``, ``ribppo-s``) the env publishes the
shield's action mask in ``infos["action_mask"]`` and the policy samples only allowed
actions; the same masks are stored and reused in the update. The balanced-reward variants
train on the balanced reward; every variant also logs the raw return.

Checkpoints are written atomically every ``checkpoint_every`` updates and at the end;
Ctrl-C writes one and stops. ``resume`` continues the step counter, the optimiser state
and the learning-rate schedule from the last checkpoint (the environments restart from
fresh, seeded episodes). The environments are closed on every way out of `train`.
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marl_ribppo.config import deep_merge, to_mapping
from marl_ribppo.nets import ActorCritic
from marl_ribppo.ppo.agent import build_agent
from marl_ribppo.ppo.checkpoint import CHECKPOINT, CheckpointError, restore_training
from marl_ribppo.ppo.config import TrainConfig
from marl_ribppo.ppo.core import (
    PPOLoss,
    ReturnNormalizer,
    Rollout,
    adam,
    bootstrap_truncations,
    compute_gae,
    episode_records,
    ppo_update,
)
from marl_ribppo.ppo.envs import make_vector_env, vector_env_of
from marl_ribppo.ppo.logging import MetricsLogger, Progress
from marl_ribppo.ppo.loop import (
    Counters,
    begin,
    close_quietly,
    counters_of,
    reward_normalizer,
    run_updates,
    save_training,
    steps_per_second,
)
from marl_ribppo.ppo.results import TrainResult

EPISODE_WINDOW = 20  # episodes averaged in the progress line and charts


def action_masks(infos: dict[str, Any], num_envs: int, n_actions: int) -> torch.Tensor | None:
    """The shield's masks as a (num_envs, n_actions) bool tensor, or None without a shield."""
    if "action_mask" not in infos:
        return None
    mask = np.asarray(infos["action_mask"], dtype=bool).reshape(num_envs, n_actions)
    return torch.as_tensor(mask)


# --------------------------------------------------------------------------- state


@dataclass
class LoopState(Counters):
    """What carries over from one update to the next (beside the loop's counters)."""

    next_obs: torch.Tensor
    next_mask: torch.Tensor | None
    next_done: torch.Tensor
    recent: deque[dict[str, float]]
    """The last `EPISODE_WINDOW` finished episodes' records."""


@dataclass
class Learner:
    """The pieces `train` wires together."""

    config: TrainConfig
    run_dir: Path
    envs: Any
    agent: ActorCritic
    optimizer: torch.optim.Optimizer
    obs_shape: tuple[int, ...]
    n_actions: int
    logger: MetricsLogger | None = None
    normalizer: ReturnNormalizer | None = None
    """Scales the training rewards (``norm_reward``)."""

    def save(self, update: int, state: LoopState) -> None:
        """Write the checkpoint of the last whole update (atomically)."""
        save_training(
            self.run_dir / CHECKPOINT,
            self.config.algo,
            self.agent,
            self.optimizer,
            update,
            state,
            self.obs_shape,
            self.n_actions,
            to_mapping(self.agent.config),
            self.config.to_dict(),
            self.normalizer,
        )
        if self.logger is not None:
            self.logger.flush()


# --------------------------------------------------------------------------- the loop


def train(
    config: TrainConfig,
    run_dir: Path,
    resume: bool = False,
    extra_overrides: dict[str, Any] | None = None,
    env_fns: Sequence[Callable[[], Any]] | None = None,
) -> TrainResult:
    """Train ``config.algo`` into ``run_dir`` (see the module docstring).

    ``extra_overrides`` are scenario overrides merged over the variant's (tables merged
    key by key), for experiments such as a larger image. ``env_fns`` replace the
    environments (one thunk per env, each building an `EpisodeMetrics`-wrapped ego env with
    the variant's observation), for training on a mixture of scenes (robust training).
    """
    start = begin(config, run_dir, config.algo, resume)
    checkpoint, env_seed = start.checkpoint, start.env_seed
    if env_fns is not None:
        envs = vector_env_of(list(env_fns))
    else:
        envs = make_vector_env(
            config.scenario,
            deep_merge(config.env_overrides(), extra_overrides or {}),
            balanced=config.variant.balanced,
            num_envs=config.num_envs,
            seed=env_seed,
            max_cycles=config.max_cycles or None,
        )
    progress: Progress | None = None
    learner: Learner | None = None
    try:
        learner = _build_learner(config, run_dir, envs, checkpoint)
        learner.logger = MetricsLogger(run_dir)
        state = _start(learner, checkpoint, env_seed)
        progress = Progress(config.total_steps, start=state.global_step)
        rollout = Rollout.allocate(
            config.num_steps, config.num_envs, learner.obs_shape, learner.n_actions
        )

        def one_update(steps: int, lr: float, started: float) -> None:
            assert learner is not None and progress is not None
            collect_rollout(learner, rollout, state, steps)
            adv, returns = advantages(learner, rollout, state, steps)
            loss, clipfrac = update_policy(learner, rollout, adv, returns, steps, state.update)
            log_update(learner, rollout, returns, state, loss, clipfrac, lr, steps, started)
            progress.update(state.global_step, *_window(state))

        run_updates(config, state, learner.optimizer, one_update, lambda u: learner.save(u, state))
        return TrainResult(run_dir, state.global_step, state.update, state.episodes)
    finally:
        if progress is not None:
            progress.close()
        if learner is not None and learner.logger is not None:
            learner.logger.close()
        close_quietly(envs, terminate=sys.exc_info()[0] is not None)


def _build_learner(
    config: TrainConfig, run_dir: Path, envs: Any, checkpoint: dict[str, Any] | None
) -> Learner:
    """The agent and optimiser, restored from ``checkpoint`` when resuming."""
    obs_shape = tuple(envs.single_observation_space.shape or ())
    n_actions = int(envs.single_action_space.n)
    net = checkpoint.get("net") if checkpoint else None
    agent = build_agent(config, obs_shape, n_actions, net)
    optimizer = adam(agent.parameters(), config.learning_rate)
    if checkpoint:
        if (
            list(checkpoint["obs_shape"]) != list(obs_shape)
            or int(checkpoint["n_actions"]) != n_actions
        ):
            raise CheckpointError(
                f"{run_dir / CHECKPOINT}: checkpoint was built for observations "
                f"{checkpoint['obs_shape']} and {checkpoint['n_actions']} actions, the "
                f"environment gives {list(obs_shape)} and {n_actions}"
            )
        restore_training(run_dir / CHECKPOINT, config.algo, agent, optimizer, checkpoint)
    learner = Learner(config, run_dir, envs, agent, optimizer, obs_shape, n_actions)
    learner.normalizer = reward_normalizer(config, config.num_envs, checkpoint)
    return learner


def _start(learner: Learner, checkpoint: dict[str, Any] | None, env_seed: int) -> LoopState:
    """The loop's state at the first update: the counters, and the envs' first observation."""
    obs, infos = learner.envs.reset(seed=env_seed)
    return LoopState(
        **counters_of(checkpoint),
        next_obs=torch.as_tensor(obs, dtype=torch.float32),
        next_mask=action_masks(infos, learner.config.num_envs, learner.n_actions),
        next_done=torch.zeros(learner.config.num_envs),
        recent=deque(maxlen=EPISODE_WINDOW),
    )


def collect_rollout(learner: Learner, rollout: Rollout, state: LoopState, steps: int) -> None:
    """Step the envs ``steps`` times with the current policy, filling ``rollout``."""
    n = learner.config.num_envs
    for step in range(steps):
        state.global_step += n
        rollout.obs[step] = state.next_obs
        rollout.starts[step] = state.next_done
        if state.next_mask is not None:
            rollout.masks[step] = state.next_mask
        with torch.inference_mode():  # as no_grad, with less bookkeeping per op
            action, logprob, _, value = learner.agent.get_action_and_value(
                state.next_obs, mask=state.next_mask
            )
        rollout.actions[step] = action
        rollout.logprobs[step] = logprob
        rollout.values[step] = value.flatten()
        obs, reward, terminated, truncated, infos = learner.envs.step(action.numpy())
        done = np.logical_or(terminated, truncated)
        state.next_obs = torch.as_tensor(obs, dtype=torch.float32)
        state.next_done = torch.as_tensor(done, dtype=torch.float32)
        if learner.normalizer is not None:
            reward = learner.normalizer(reward, done)
        rollout.rewards[step] = _bootstrapped(learner, reward, terminated, truncated, infos)
        state.next_mask = action_masks(infos, n, learner.n_actions)
        for record in episode_records(infos):
            state.episodes += 1
            state.recent.append(record)
            assert learner.logger is not None
            learner.logger.log_episode(state.global_step, record)


def _bootstrapped(
    learner: Learner, reward: Any, terminated: Any, truncated: Any, infos: dict[str, Any]
) -> torch.Tensor:
    """This step's rewards, with gamma V(final observation) added at truncations."""
    rewards = torch.as_tensor(np.asarray(reward), dtype=torch.float32)
    cut = np.logical_and(truncated, np.logical_not(terminated))
    if not cut.any():
        return rewards
    rows = np.flatnonzero(cut)
    final = torch.as_tensor(np.stack([infos["final_obs"][i] for i in rows]), dtype=torch.float32)
    mask = None
    final_info = infos.get("final_info", {})
    if "action_mask" in final_info:
        mask = torch.as_tensor(np.asarray(final_info["action_mask"], dtype=bool)[rows])
    values = torch.zeros_like(rewards)
    with torch.no_grad():
        values[rows] = learner.agent.get_value(final, mask=mask).flatten()
    truncations = torch.as_tensor(cut)
    return bootstrap_truncations(rewards, truncations, values, learner.config.gamma)


def advantages(
    learner: Learner, rollout: Rollout, state: LoopState, steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE advantages and returns of the rollout, bootstrapped from the next observation."""
    config = learner.config
    with torch.no_grad():
        next_value = learner.agent.get_value(state.next_obs, mask=state.next_mask).flatten()
        return compute_gae(
            rollout.rewards[:steps],
            rollout.values[:steps],
            rollout.starts[:steps],
            next_value,
            state.next_done,
            config.gamma,
            config.gae_lambda,
        )


def update_policy(
    learner: Learner,
    rollout: Rollout,
    adv: torch.Tensor,
    returns: torch.Tensor,
    steps: int,
    update: int,
) -> tuple[PPOLoss, float]:
    """``update_epochs`` epochs of minibatch PPO updates (`ppo_update`); the last loss and
    the clip fraction."""
    agent = learner.agent
    frames = agent.frames if agent.per_frame else 0  # each distinct frame's trunk run once
    batch = rollout.batch(steps, adv, returns, masked=learner.config.variant.shield, frames=frames)
    result = ppo_update(agent, learner.optimizer, batch, learner.config, update)
    assert result is not None  # the ego's streams are never masked out
    return result


def log_update(
    learner: Learner,
    rollout: Rollout,
    returns: torch.Tensor,
    state: LoopState,
    loss: PPOLoss,
    clipfrac: float,
    lr: float,
    steps: int,
    started: float,
) -> None:
    """CleanRL's charts and losses of one update."""
    y_pred = rollout.values[:steps].reshape(-1).numpy()
    y_true = returns.reshape(-1).numpy()
    var_y = float(np.var(y_true))
    explained = math.nan if var_y == 0 else 1.0 - float(np.var(y_true - y_pred)) / var_y
    _, collision_rate = _window(state)
    values = {
        "charts/learning_rate": lr,
        "charts/SPS": steps_per_second(steps * learner.config.num_envs, started),
        "losses/policy_loss": loss.policy.item(),
        "losses/value_loss": loss.value.item(),
        "losses/entropy": loss.entropy.item(),
        "losses/approx_kl": float(loss.approx_kl),
        "losses/clipfrac": clipfrac,
    }
    if not math.isnan(explained):
        values["losses/explained_variance"] = explained
    if collision_rate is not None:
        values["safety/collision_rate"] = collision_rate
    assert learner.logger is not None
    learner.logger.log_many(state.global_step, values)


def _window(state: LoopState) -> tuple[float | None, float | None]:
    """Mean raw return and collision rate of the recent episodes (None before the first)."""
    if not state.recent:
        return None, None
    returns = [r["return_raw"] for r in state.recent]
    collisions = [r["collision"] for r in state.recent]
    return float(np.mean(returns)), float(np.mean(collisions))
