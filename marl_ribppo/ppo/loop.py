"""The on-policy loop that every PPO learner runs: start or resume, the updates under a
budget with the resumable learning-rate schedule, checkpoints, Ctrl-C, closing the envs.

What differs between learners is one update's work (collecting a rollout over their
streams, the advantages, `marl_ribppo.ppo.core.ppo_update`, logging), which each passes in
as a function; the ego's (`marl_ribppo.ppo.trainer`) and the adversaries'
(`marl_ribppo.adversary.trainer`) loops are this one. A fix to the budget, the schedule,
the checkpoint's contents or the interruption lands in both at once.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch

from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint, save_checkpoint
from marl_ribppo.ppo.core import PPOSettings, ReturnNormalizer, set_learning_rate
from marl_ribppo.ppo.results import TrainingInterrupted


class LoopSettings(PPOSettings, Protocol):
    """The settings the loop itself reads, beside PPO's."""

    @property
    def num_envs(self) -> int: ...

    @property
    def num_steps(self) -> int: ...

    @property
    def checkpoint_every(self) -> int: ...

    @property
    def torch_threads(self) -> int: ...

    @property
    def norm_reward(self) -> bool: ...

    @property
    def gamma(self) -> float: ...


def seed_everything(seed: int) -> None:
    """Seed Python's and torch's global generators (numpy draws use explicit Generators)."""
    random.seed(seed)
    torch.manual_seed(seed)


@dataclass
class Start:
    """Where a run begins: its checkpoint when resuming, the first update's number and the
    environments' seed (``seed * 10_007 + first update``: a resumed run's envs restart from
    fresh episodes that the uninterrupted run did not see)."""

    checkpoint: dict[str, Any] | None
    first_update: int
    env_seed: int


def begin(config: LoopSettings, run_dir: Path, algo: str, resume: bool) -> Start:
    """Set torch's threads, seed the global generators, read the checkpoint to resume."""
    torch.set_num_threads(config.torch_threads)  # no oversubscription beside the env workers
    seed_everything(config.seed)
    checkpoint = load_checkpoint(run_dir / CHECKPOINT, algo) if resume else None
    first = int(checkpoint["update"]) + 1 if checkpoint else 1
    return Start(checkpoint, first, config.seed * 10_007 + first)


@dataclass
class Counters:
    """What every learner's loop counts, saved in its checkpoint."""

    global_step: int
    """Environment steps so far (all envs together)."""
    update: int
    """Updates so far (the current one while it runs)."""
    episodes: int
    """Finished episodes so far."""


def counters_of(checkpoint: dict[str, Any] | None) -> dict[str, int]:
    """The `Counters` fields a run starts from (zero, or its checkpoint's)."""
    if not checkpoint:
        return {"global_step": 0, "update": 0, "episodes": 0}
    return {
        "global_step": int(checkpoint["global_step"]),
        "update": int(checkpoint["update"]),
        "episodes": int(checkpoint.get("episodes", 0)),
    }


def reward_normalizer(
    config: LoopSettings, streams: int, checkpoint: dict[str, Any] | None
) -> ReturnNormalizer | None:
    """The return normaliser of ``norm_reward`` over ``streams``, restored when resuming."""
    if not config.norm_reward:
        return None
    normalizer = ReturnNormalizer(streams, config.gamma)
    saved = checkpoint.get("reward_scale") if checkpoint else None
    if saved:
        normalizer.load_state_dict(saved)
    return normalizer


def save_training(
    path: Path,
    algo: str,
    agent: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    update: int,
    counters: Counters,
    obs_shape: tuple[int, ...],
    n_actions: int,
    net: dict[str, Any],
    config: dict[str, Any],
    normalizer: ReturnNormalizer | None,
) -> None:
    """Write the checkpoint of the last whole update ``update`` (atomically): what
    `marl_ribppo.ppo.checkpoint.restore_training` and the inference side read."""
    save_checkpoint(
        path,
        {
            "algo": algo,
            "model": agent.state_dict(),
            "optimizer": optimizer.state_dict(),
            "global_step": counters.global_step,
            "update": update,
            "episodes": counters.episodes,
            "obs_shape": list(obs_shape),
            "n_actions": n_actions,
            "net": net,
            "config": config,
            "torch_rng": torch.get_rng_state(),
            "reward_scale": None if normalizer is None else normalizer.state_dict(),
        },
    )


def run_updates(
    config: LoopSettings,
    counters: Counters,
    optimizer: torch.optim.Optimizer,
    one_update: Callable[[int, float, float], None],
    save: Callable[[int], None],
) -> None:
    """Updates until ``total_steps`` environment steps (a fresh run makes at least one).

    Each update sets its learning rate (`set_learning_rate`, from the step it starts at),
    then calls ``one_update(steps, learning_rate, started)``, which collects ``steps`` steps
    per env (fewer than ``num_steps`` when the budget ends inside the rollout, at least
    one), updates the policy, logs and advances ``counters``. ``save(update)`` writes the
    checkpoint every ``checkpoint_every`` updates and at the end. On Ctrl-C the interrupted
    update is dropped, the last whole one is saved, and `TrainingInterrupted` is raised: a
    resume restarts from that update.
    """
    completed, completed_step = counters.update, counters.global_step
    try:
        while counters.global_step < config.total_steps or counters.update == 0:
            counters.update += 1
            started = time.perf_counter()
            remaining = config.total_steps - counters.global_step
            steps = max(1, min(config.num_steps, math.ceil(remaining / config.num_envs)))
            lr = set_learning_rate(optimizer, config, counters.global_step)
            one_update(steps, lr, started)
            completed, completed_step = counters.update, counters.global_step
            due = counters.update % config.checkpoint_every == 0
            if due or counters.global_step >= config.total_steps:
                save(counters.update)
    except KeyboardInterrupt:
        counters.global_step = completed_step
        save(completed)
        raise TrainingInterrupted(completed_step) from None


def close_quietly(envs: Any, terminate: bool = False) -> None:
    """Close the envs; after an exception (a Ctrl-C in the middle of a step included) the
    worker pipes may hold half a message, so the workers are terminated instead of asked."""
    if envs is None:
        return
    try:
        envs.close(terminate=True) if terminate else envs.close()
    except Exception:  # workers may already have received the same Ctrl-C
        pass


def steps_per_second(transitions: int, started: float) -> float:
    """``charts/SPS`` of an update that began at ``started`` (`time.perf_counter`)."""
    return transitions / max(time.perf_counter() - started, 1e-9)


__all__ = [
    "Counters",
    "LoopSettings",
    "Start",
    "begin",
    "close_quietly",
    "counters_of",
    "reward_normalizer",
    "run_updates",
    "save_training",
    "seed_everything",
    "steps_per_second",
]
