"""PPO for the adversaries: one policy shared by the trained HDVs (parameter sharing).

The loop is the ego trainer's (`marl_ribppo.ppo.trainer`), over slots: ``num_envs``
`AdversaryEnv` copies stepped in worker processes, each with ``K`` adversary slots, give
``num_envs * K`` streams of transitions. A slot's stream ends when its adversary crashes
or the episode ends; while an adversary is gone its slot's transitions are masked out of
the update. An episode that ends because the ego terminated is terminal for every
adversary (no bootstrap); one that runs out of time is truncated, and each live adversary's
last reward gets ``gamma V(final observation)`` (`bootstrap_truncations`). GAE, the clipped
loss and the return normaliser are the ego trainer's.

Run directory: ``config.toml``, ``scenario.toml`` (the training scene, which the
``adversary`` HDV policy and the ``adversary`` falsification family read), ``checkpoint.pt``,
``metrics.csv`` (``charts/``, ``losses/``, ``adversary/`` per-term and per-rule series),
``provenance.json``.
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

from marl_ribppo.actions import N_ACTIONS
from marl_ribppo.adversary.config import ADVERSARY_ALGO, AdversaryConfig
from marl_ribppo.adversary.env import RULE_NAMES, AdversaryEnv
from marl_ribppo.config import ConfigError
from marl_ribppo.nets.mlp import MLPActorCritic, MLPConfig
from marl_ribppo.ppo.checkpoint import (
    CHECKPOINT,
    load_checkpoint,
    restore_training,
    save_checkpoint,
)
from marl_ribppo.ppo.core import (
    PPOLoss,
    ReturnNormalizer,
    Rollout,
    bootstrap_truncations,
    compute_gae,
    episode_records,
    ppo_update,
    set_learning_rate,
)
from marl_ribppo.ppo.logging import MetricsLogger, Progress
from marl_ribppo.ppo.results import TrainingInterrupted

SCENARIO_FILE = "scenario.toml"
WINDOW = 20


@dataclass
class AdversaryResult:
    run_dir: Path
    global_step: int
    episodes: int


def make_env_fn(config: AdversaryConfig, scenario: dict[str, Any], seed: int) -> Any:
    """A thunk building one `AdversaryEnv` (in a worker process when there are several)."""

    def thunk() -> AdversaryEnv:
        from marl_ribppo.rundir import die_with_parent

        die_with_parent()
        torch.set_num_threads(1)
        return AdversaryEnv(
            scenario,
            config.hdvs,
            config.ego,
            config.shield,
            config.reward,
            seed=seed,
            max_cycles=config.max_cycles or None,
        )

    return thunk


def _step_values(infos: dict[str, Any], ended: np.ndarray, key: str) -> np.ndarray:
    """The step's own ``info[key]`` per env: ended envs report theirs in ``final_info``
    (same-step autoreset puts the reset's info at the top level)."""
    if not ended.any():
        return np.asarray(infos[key])
    final = np.asarray(infos["final_info"][key])
    if key not in infos:  # every env ended: the top level holds only the resets' infos
        return final
    out = np.asarray(infos[key]).copy()
    out[ended] = final[ended]
    return out


def train_adversary(
    config: AdversaryConfig, run_dir: Path, resume: bool = False
) -> AdversaryResult:
    """Train the shared adversary policy into ``run_dir`` (see the module docstring)."""
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    torch.set_num_threads(config.torch_threads)
    random.seed(config.seed)
    torch.manual_seed(config.seed)
    checkpoint = load_checkpoint(run_dir / CHECKPOINT, ADVERSARY_ALGO) if resume else None
    start_update = int(checkpoint["update"]) + 1 if checkpoint else 1
    scenario = _training_scenario(config, run_dir)
    seed = config.seed * 10_007 + start_update
    fns = [make_env_fn(config, scenario, seed + i) for i in range(config.num_envs)]
    vector = SyncVectorEnv if config.num_envs == 1 else AsyncVectorEnv
    envs = vector(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    progress: Progress | None = None
    logger: MetricsLogger | None = None
    try:
        n, k = config.num_envs, len(config.hdvs)
        obs_dim = int((envs.single_observation_space.shape or (0,))[-1])
        agent = MLPActorCritic(obs_dim, N_ACTIONS, MLPConfig(config.hidden))
        optimizer = torch.optim.Adam(agent.parameters(), lr=config.learning_rate, eps=1e-5)
        normalizer = ReturnNormalizer(n * k, config.gamma) if config.norm_reward else None
        global_step, episodes = 0, 0
        if checkpoint:
            if list(checkpoint["obs_shape"]) != [obs_dim]:
                raise ConfigError(
                    f"{run_dir}: the checkpoint reads observations of {checkpoint['obs_shape']}, "
                    f"the scenario gives [{obs_dim}]"
                )
            restore_training(run_dir / CHECKPOINT, "adversary", agent, optimizer, checkpoint)
            global_step, episodes = int(checkpoint["global_step"]), int(checkpoint["episodes"])
            if normalizer is not None and checkpoint.get("reward_scale"):
                normalizer.load_state_dict(checkpoint["reward_scale"])
        logger = MetricsLogger(run_dir)
        progress = Progress(config.total_steps, start=global_step)
        t_max = config.num_steps
        # one stream per (env, slot); a crashed adversary's slot is invalid until the reset
        rollout = Rollout.allocate(t_max, n * k, (obs_dim,), N_ACTIONS)
        recent: deque[dict[str, float]] = deque(maxlen=WINDOW)

        def save(update: int, step: int) -> None:
            save_checkpoint(
                run_dir / CHECKPOINT,
                {
                    "algo": ADVERSARY_ALGO,
                    "model": agent.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "global_step": step,
                    "update": update,
                    "episodes": episodes,
                    "obs_shape": [obs_dim],
                    "n_actions": N_ACTIONS,
                    "net": {"hidden": config.hidden},
                    "config": config.to_dict(),
                    "torch_rng": torch.get_rng_state(),
                    "reward_scale": None if normalizer is None else normalizer.state_dict(),
                },
            )
            assert logger is not None
            logger.flush()

        obs_np, infos = envs.reset(seed=seed)
        next_obs = torch.as_tensor(obs_np, dtype=torch.float32)
        next_alive = torch.ones((n, k), dtype=torch.bool)
        next_start = torch.ones((n, k))
        update = start_update - 1
        completed = (update, global_step)
        try:
            while global_step < config.total_steps or update == 0:
                update += 1
                started = time.perf_counter()
                steps = max(1, min(t_max, math.ceil((config.total_steps - global_step) / n)))
                lr = set_learning_rate(optimizer, config, global_step)
                # ---- rollout
                for t in range(steps):
                    global_step += n
                    rollout.obs[t] = next_obs.reshape(n * k, -1)
                    rollout.valid[t] = next_alive.reshape(-1)
                    rollout.starts[t] = next_start.reshape(-1)
                    with torch.no_grad():
                        action, logp, _, value = agent.get_action_and_value(rollout.obs[t])
                    rollout.actions[t] = action
                    rollout.logprobs[t] = logp
                    rollout.values[t] = value
                    obs_np, _, terminated, truncated, infos = envs.step(
                        rollout.actions[t].reshape(n, k).numpy()
                    )
                    ended = np.logical_or(terminated, truncated)
                    rewards = _step_values(infos, ended, "adversary_rewards").astype(np.float64)
                    slot_done = _step_values(infos, ended, "slot_done").astype(bool)
                    if normalizer is not None:
                        flat = normalizer(rewards.reshape(-1), slot_done.reshape(-1))
                        rewards = np.asarray(flat).reshape(n, k)
                    rew_t = torch.as_tensor(rewards, dtype=torch.float32)
                    cut = np.logical_and(truncated, np.logical_not(terminated))
                    if cut.any():
                        alive = rollout.valid[t].reshape(n, k)
                        rew_t = _bootstrap(agent, rew_t, cut, infos, alive, config.gamma)
                    rollout.rewards[t] = rew_t.reshape(-1)
                    next_obs = torch.as_tensor(obs_np, dtype=torch.float32)
                    next_alive = torch.as_tensor(np.asarray(infos["alive_next"], dtype=bool))
                    next_start = torch.as_tensor(slot_done, dtype=torch.float32)
                    for record in episode_records(infos):
                        episodes += 1
                        recent.append(record)
                        _log_episode(logger, global_step, record)
                # ---- advantages (per stream)
                with torch.no_grad():
                    next_value = agent.get_value(next_obs.reshape(n * k, -1))
                    adv, ret = compute_gae(
                        rollout.rewards[:steps],
                        rollout.values[:steps],
                        rollout.starts[:steps],
                        next_value,
                        next_start.reshape(n * k),
                        config.gamma,
                        config.gae_lambda,
                    )
                # ---- update, on the live slots' transitions only
                batch = rollout.batch(steps, adv, ret, masked=False)
                losses = _loss_values(ppo_update(agent, optimizer, batch, config, update))
                _log_update(logger, global_step, losses, lr, steps * n, started, recent)
                progress.update(global_step, *_window(recent))
                completed = (update, global_step)
                if update % config.checkpoint_every == 0 or global_step >= config.total_steps:
                    save(update, global_step)
        except KeyboardInterrupt:
            save(*completed)
            raise TrainingInterrupted(completed[1]) from None
        return AdversaryResult(run_dir, global_step, episodes)
    finally:
        if progress is not None:
            progress.close()
        if logger is not None:
            logger.close()
        try:
            envs.close()
        except Exception:  # workers may already have received the same Ctrl-C
            pass


def _training_scenario(config: AdversaryConfig, run_dir: Path) -> dict[str, Any]:
    """The scene the adversaries train in, resolved and written to ``scenario.toml`` (the
    HDVs keep the policies the scenario gives them; ``hdvs`` become agents in the env)."""
    import tomli_w

    from marl_ribppo.scenario import load_scenario

    scenario = load_scenario(config.scenario, **config.scenario_overrides()).to_dict()
    path = run_dir / SCENARIO_FILE
    path.write_text(tomli_w.dumps(scenario), encoding="utf-8")
    return scenario


def _bootstrap(
    agent: MLPActorCritic,
    rewards: torch.Tensor,
    cut: np.ndarray,
    infos: dict[str, Any],
    alive: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """gamma V(final observation) added to the live slots of the truncated envs."""
    n, k = rewards.shape
    values = torch.zeros((n, k))
    mask = torch.zeros((n, k), dtype=torch.bool)
    for i in np.flatnonzero(cut):
        final = torch.as_tensor(np.asarray(infos["final_obs"][i]), dtype=torch.float32)
        with torch.no_grad():
            values[i] = agent.get_value(final.reshape(k, -1))
        mask[i] = alive[i]
    flat = bootstrap_truncations(rewards.reshape(-1), mask.reshape(-1), values.reshape(-1), gamma)
    return flat.reshape(n, k)


def _loss_values(result: tuple[PPOLoss, float] | None) -> dict[str, float]:
    """The logged losses of an update (none when every slot's transitions were invalid)."""
    if result is None:
        return {}
    loss, clipfrac = result
    return {
        "losses/policy_loss": loss.policy.item(),
        "losses/value_loss": loss.value.item(),
        "losses/entropy": loss.entropy.item(),
        "losses/approx_kl": float(loss.approx_kl),
        "losses/clipfrac": clipfrac,
    }


def _window(recent: deque[dict[str, float]]) -> tuple[float | None, float | None]:
    if not recent:
        return None, None
    return (
        float(np.mean([r["return"] for r in recent])),
        float(np.mean([r["ego_at_fault"] for r in recent])),
    )


def _log_episode(logger: MetricsLogger, step: int, record: dict[str, float]) -> None:
    values = {
        "charts/episodic_return": record["return"],
        "charts/episodic_length": record["length"],
        "adversary/ego_collision": record["ego_collision"],
        "adversary/ego_at_fault": record["ego_at_fault"],
        "adversary/adversary_fault": record["adversary_fault"],
        "adversary/shared_fault": record["shared_fault"],
        "adversary/adversary_crashed": record["adversary_crashed"],
        "adversary/ego_mean_speed": record["ego_mean_speed"],
    }
    if record["rule"] >= 0:
        values[f"adversary/rule/{RULE_NAMES[int(record['rule'])]}"] = 1.0
    for key, value in record.items():
        if key.startswith("term/"):
            values[f"adversary/{key}"] = value
    logger.log_many(step, values)


def _log_update(
    logger: MetricsLogger,
    step: int,
    losses: dict[str, float],
    lr: float,
    transitions: int,
    started: float,
    recent: deque[dict[str, float]],
) -> None:
    values = dict(losses)
    values["charts/learning_rate"] = lr
    values["charts/SPS"] = transitions / max(time.perf_counter() - started, 1e-9)
    if recent:
        values["adversary/ego_at_fault_rate"] = float(np.mean([r["ego_at_fault"] for r in recent]))
    logger.log_many(step, values)


__all__ = ["AdversaryResult", "train_adversary"]
