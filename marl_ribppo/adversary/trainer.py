"""PPO for the adversaries: one policy shared by the trained HDVs (parameter sharing).

Registered as the ``adversary`` learner (`marl_ribppo.ppo.learners`). The loop is the one
of `marl_ribppo.ppo.loop` that the ego's PPO runs too; an update runs over slots: ``num_envs``
`AdversaryEnv` copies (on the numpy simulator one batch in this process, on highway-env in
worker processes; `adversary_vector_env`), each with ``K`` adversary slots, give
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
from marl_ribppo.ppo.checkpoint import CHECKPOINT, restore_training
from marl_ribppo.ppo.core import (
    PPOLoss,
    Rollout,
    adam,
    bootstrap_truncations,
    compute_gae,
    episode_records,
    ppo_update,
)
from marl_ribppo.ppo.envs import vector_env_for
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

SCENARIO_FILE = "scenario.toml"
WINDOW = 20


@dataclass
class SlotState(Counters):
    """What carries over from one update to the next: the counters, and per (env, slot)
    stream the next observation, whether its adversary is alive, whether a life starts."""

    next_obs: torch.Tensor
    next_alive: torch.Tensor
    next_start: torch.Tensor
    recent: deque[dict[str, float]]


def adversary_vector_env(config: AdversaryConfig, scenario: dict[str, Any], seed: int) -> Any:
    """``config.num_envs`` `AdversaryEnv` of ``scenario``, env ``i`` seeded ``seed + i``: on
    the numpy simulator one batch in this process, on highway-env in worker processes when
    there are several (`marl_ribppo.ppo.envs.vector_env_for`)."""
    from marl_ribppo.scenario import load_scenario

    simulator = load_scenario(scenario).simulator
    in_workers = simulator != "numpy" and config.num_envs > 1
    fns = [make_env_fn(config, scenario, seed + i, in_workers) for i in range(config.num_envs)]
    threads = torch.get_num_threads()
    try:
        return vector_env_for(fns, simulator)
    finally:  # a trained ego loaded here sets its own (`marl_ribppo.egos`); the learner's stay
        torch.set_num_threads(threads)


def make_env_fn(
    config: AdversaryConfig, scenario: dict[str, Any], seed: int, in_worker: bool = True
) -> Any:
    """A thunk building one `AdversaryEnv`; ``in_worker``: for a worker process (one torch
    thread for the frozen ego, ended with the trainer)."""

    def thunk() -> AdversaryEnv:
        from marl_ribppo.rundir import die_with_parent

        if in_worker:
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


def train_adversary(config: AdversaryConfig, run_dir: Path, resume: bool = False) -> TrainResult:
    """Train the shared adversary policy into ``run_dir`` (see the module docstring)."""
    start = begin(config, run_dir, ADVERSARY_ALGO, resume)
    checkpoint = start.checkpoint
    scenario = _training_scenario(config, run_dir)
    envs = adversary_vector_env(config, scenario, start.env_seed)
    progress: Progress | None = None
    logger: MetricsLogger | None = None
    try:
        n, k = config.num_envs, len(config.hdvs)
        obs_dim = int((envs.single_observation_space.shape or (0,))[-1])
        agent, optimizer = _build(config, run_dir, obs_dim, checkpoint)
        normalizer = reward_normalizer(config, n * k, checkpoint)
        logger = MetricsLogger(run_dir)
        obs_np, _ = envs.reset(seed=start.env_seed)
        state = SlotState(
            **counters_of(checkpoint),
            next_obs=torch.as_tensor(obs_np, dtype=torch.float32),
            next_alive=torch.ones((n, k), dtype=torch.bool),
            next_start=torch.ones((n, k)),
            recent=deque(maxlen=WINDOW),
        )
        progress = Progress(config.total_steps, start=state.global_step)
        # one stream per (env, slot); a crashed adversary's slot is invalid until the reset
        rollout = Rollout.allocate(config.num_steps, n * k, (obs_dim,), N_ACTIONS)

        def save(update: int) -> None:
            save_training(
                run_dir / CHECKPOINT,
                ADVERSARY_ALGO,
                agent,
                optimizer,
                update,
                state,
                (obs_dim,),
                N_ACTIONS,
                {"hidden": config.hidden},
                config.to_dict(),
                normalizer,
            )
            assert logger is not None
            logger.flush()

        def one_update(steps: int, lr: float, started: float) -> None:
            assert logger is not None and progress is not None
            for t in range(steps):
                _slot_step(config, envs, agent, rollout, state, t, normalizer, logger)
            # ---- advantages (per stream)
            with torch.no_grad():
                next_value = agent.get_value(state.next_obs.reshape(n * k, -1))
                adv, ret = compute_gae(
                    rollout.rewards[:steps],
                    rollout.values[:steps],
                    rollout.starts[:steps],
                    next_value,
                    state.next_start.reshape(n * k),
                    config.gamma,
                    config.gae_lambda,
                )
            # ---- update, on the live slots' transitions only
            batch = rollout.batch(steps, adv, ret, masked=False)
            losses = _loss_values(ppo_update(agent, optimizer, batch, config, state.update))
            _log_update(logger, state.global_step, losses, lr, steps * n, started, state.recent)
            progress.update(state.global_step, *_window(state.recent))

        run_updates(config, state, optimizer, one_update, save)
        return TrainResult(run_dir, state.global_step, state.update, state.episodes)
    finally:
        if progress is not None:
            progress.close()
        if logger is not None:
            logger.close()
        close_quietly(envs)


def _build(
    config: AdversaryConfig, run_dir: Path, obs_dim: int, checkpoint: dict[str, Any] | None
) -> tuple[MLPActorCritic, torch.optim.Optimizer]:
    """The shared policy and its optimiser, restored from ``checkpoint`` when resuming."""
    agent = MLPActorCritic(obs_dim, N_ACTIONS, MLPConfig(config.hidden))
    optimizer = adam(agent.parameters(), config.learning_rate)
    if checkpoint:
        if list(checkpoint["obs_shape"]) != [obs_dim]:
            raise ConfigError(
                f"{run_dir}: the checkpoint reads observations of {checkpoint['obs_shape']}, "
                f"the scenario gives [{obs_dim}]"
            )
        restore_training(run_dir / CHECKPOINT, ADVERSARY_ALGO, agent, optimizer, checkpoint)
    return agent, optimizer


def _slot_step(
    config: AdversaryConfig,
    envs: Any,
    agent: MLPActorCritic,
    rollout: Rollout,
    state: SlotState,
    t: int,
    normalizer: Any,
    logger: MetricsLogger,
) -> None:
    """Step the envs once with the shared policy on every slot, filling ``rollout[t]``."""
    n, k = state.next_alive.shape
    state.global_step += n
    rollout.obs[t] = state.next_obs.reshape(n * k, -1)
    rollout.valid[t] = state.next_alive.reshape(-1)
    rollout.starts[t] = state.next_start.reshape(-1)
    with torch.no_grad():
        action, logp, _, value = agent.get_action_and_value(rollout.obs[t])
    rollout.actions[t] = action
    rollout.logprobs[t] = logp
    rollout.values[t] = value
    obs_np, _, terminated, truncated, infos = envs.step(rollout.actions[t].reshape(n, k).numpy())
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
    state.next_obs = torch.as_tensor(obs_np, dtype=torch.float32)
    state.next_alive = torch.as_tensor(np.asarray(infos["alive_next"], dtype=bool))
    state.next_start = torch.as_tensor(slot_done, dtype=torch.float32)
    for record in episode_records(infos):
        state.episodes += 1
        state.recent.append(record)
        _log_episode(logger, state.global_step, record)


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
    values["charts/SPS"] = steps_per_second(transitions, started)
    if recent:
        values["adversary/ego_at_fault_rate"] = float(np.mean([r["ego_at_fault"] for r in recent]))
    logger.log_many(step, values)


__all__ = ["SlotState", "train_adversary"]
