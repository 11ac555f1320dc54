"""Trained policies loaded from a run directory, for evaluation and as learned HDVs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from marl_ribppo.ppo.agent import build_agent
from marl_ribppo.ppo.checkpoint import (
    CHECKPOINT,
    LOAD_ERRORS,
    CheckpointError,
    load_checkpoint,
    misfit,
    non_finite_tensors,
)
from marl_ribppo.ppo.config import TrainConfig, load_run_config
from marl_ribppo.registry import Registry

SB3_MODEL = "sb3_model.zip"


EVAL_POLICIES = ("greedy", "sample")
"""How a trained policy picks its action: the most likely one (``greedy``), or a draw from
the policy's distribution (``sample``, the policy PPO trained), seeded per episode."""


class Policy(Protocol):
    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> Any: ...


def sb3_class(algo: str) -> Any:
    """The Stable-Baselines3 class of a baseline algorithm."""
    import stable_baselines3 as sb3

    return {"dqn": sb3.DQN, "a2c": sb3.A2C, "ddpg": sb3.DDPG, "sb3-ppo": sb3.PPO}[algo]


def restore_agent(path: Path, config: TrainConfig, data: dict[str, Any]) -> Any:
    """The network a loaded checkpoint (`load_checkpoint`) describes, with its weights; a
    `CheckpointError` naming ``path`` when the weights do not fit the run's network."""
    try:
        agent = build_agent(
            config,
            tuple(int(v) for v in data["obs_shape"]),
            int(data["n_actions"]),
            data.get("net"),
        )
        agent.load_state_dict(data["model"])
    except LOAD_ERRORS as exc:
        raise misfit(path, f"weights do not match the {config.algo} network", exc) from None
    return agent


TIE_MARGIN = 1e-3
"""Logit gap below which `TorchPolicy.act_batch` recomputes a row alone: a batched forward
pass rounds differently from a single one (by about 1e-6 here), which can only change the
greedy action when the two best logits are that close."""


class TorchPolicy:
    """Our PPO variants: the most likely action allowed by the shield's mask (if any), or,
    with ``mode="sample"``, a draw from the masked policy from a generator that `reset`
    seeds (the same episode seed, the same draws)."""

    def __init__(self, run_dir: Path, config: TrainConfig, mode: str = "greedy") -> None:
        _check_mode(mode)
        self.mode = mode
        self.generator = torch.Generator().manual_seed(0)
        data = load_checkpoint(run_dir / CHECKPOINT, config.algo)
        self.obs_shape = tuple(int(v) for v in data["obs_shape"])
        self.agent = restore_agent(run_dir / CHECKPOINT, config, data)
        self.agent.eval()
        self.global_step = int(data["global_step"])

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.generator.manual_seed(int(seed))

    def _logits(self, obs: list[np.ndarray], infos: list[dict[str, Any]]) -> torch.Tensor:
        for o in obs:
            if tuple(o.shape) != self.obs_shape:
                raise CheckpointError(
                    f"the checkpoint expects observations of shape {self.obs_shape}, the env gives {tuple(o.shape)}"
                )
        x = torch.as_tensor(np.stack(obs), dtype=torch.float32)
        masks = [info.get("action_mask") for info in infos]
        m = None
        if any(mask is not None for mask in masks):
            m = torch.as_tensor(np.stack([np.asarray(mask, dtype=bool) for mask in masks]))
        with torch.inference_mode():  # as no_grad, with less bookkeeping per op
            logits = self.agent.logits(x, mask=m)  # masked ones MASKED_LOGIT; no critic
        return logits

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        logits = self._logits([obs], [info])
        if self.mode == "sample":
            probs = torch.softmax(logits, dim=-1)
            return int(torch.multinomial(probs, 1, generator=self.generator).item())
        return int(torch.argmax(logits, dim=-1).item())

    def act_batch(self, obs: list[np.ndarray], infos: list[dict[str, Any]]) -> list[int]:
        """The greedy actions of several observations in one forward pass, each the one
        `act` gives alone: a row whose two best logits are closer than `TIE_MARGIN` (where
        the batch's rounding could decide) is recomputed alone."""
        if self.mode != "greedy":
            raise ValueError("act_batch is for the greedy policy (sampling draws in order)")
        logits = self._logits(obs, infos)
        top = torch.topk(logits, 2, dim=-1).values if logits.shape[1] > 1 else None
        actions = [int(a) for a in torch.argmax(logits, dim=-1)]
        for i in range(len(obs)):
            if top is not None and float(top[i, 0] - top[i, 1]) < TIE_MARGIN:
                actions[i] = self.act(obs[i], infos[i])
        return actions


class SB3Policy:
    """A Stable-Baselines3 baseline (SB3's own zip format: load only files you trust).

    ``mode="sample"`` calls ``predict(deterministic=False)``, which draws from torch's
    global generator; `reset` seeds it with the episode's seed."""

    def __init__(self, run_dir: Path, config: TrainConfig, mode: str = "greedy") -> None:
        _check_mode(mode)
        self.mode = mode

        path = run_dir / SB3_MODEL
        if not path.is_file():
            raise CheckpointError(f"{path}: no Stable-Baselines3 model in the run directory")
        try:
            self.model = sb3_class(config.algo).load(path, device="cpu")
        except Exception as exc:
            raise CheckpointError(
                f"{path}: corrupt or unreadable Stable-Baselines3 model ({type(exc).__name__}: {exc})"
            ) from None
        bad = non_finite_tensors(self.model.policy.state_dict())
        if bad:
            raise CheckpointError(
                f"{path}: corrupt model: {', '.join(bad[:3])} hold NaN or infinite values"
            )

    def reset(self, seed: int | None = None) -> None:
        if seed is not None and self.mode == "sample":
            torch.manual_seed(int(seed))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> Any:
        action, _ = self.model.predict(obs, deterministic=self.mode == "greedy")
        return int(action) if np.ndim(action) == 0 else np.asarray(action, dtype=np.float32)


def _check_mode(mode: str) -> None:
    if mode not in EVAL_POLICIES:
        raise ValueError(f"policy mode must be one of {', '.join(EVAL_POLICIES)}, got {mode!r}")


POLICIES: Registry[Callable[[Path, TrainConfig, str], Policy]] = Registry(
    "learner", "learners", {"torch_ppo": TorchPolicy, "sb3": SB3Policy}
)
"""How each learner's runs load as a `Policy`, by `Variant.learner` (the inference side of
`marl_ribppo.ppo.learners.LEARNERS`, kept here so that loading never reaches training)."""


def load_policy(run_dir: Path, config: TrainConfig, mode: str = "greedy") -> Policy:
    """The run's policy, loaded as the learner that trained it saves it (`POLICIES`)."""
    return POLICIES.lookup(config.variant.learner)(run_dir, config, mode)


def sb3_steps(path: Path) -> int:
    """Environment steps a Stable-Baselines3 model file records (`CheckpointError` if it
    is missing or unreadable)."""
    import json
    import zipfile

    if not path.is_file():
        raise CheckpointError(f"{path}: no Stable-Baselines3 model to resume from")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        return int(data["num_timesteps"])
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as exc:
        raise CheckpointError(
            f"{path}: corrupt or unreadable Stable-Baselines3 model ({type(exc).__name__}: {exc})"
        ) from None


class ViewpointDriver:
    """A trained run's greedy policy acting for any vehicle, from that vehicle's seat."""

    def __init__(self, run: str | Path) -> None:
        from marl_ribppo.observations import KinematicsObservation
        from marl_ribppo.scenario import load_scenario

        run_dir = Path(run)
        self.config = load_run_config(run_dir)
        if self.config.variant.continuous:
            raise CheckpointError(
                f"{run_dir}: a continuous-action policy ({self.config.algo}) cannot drive an HDV with meta-actions"
            )
        self.policy = load_policy(run_dir, self.config)
        scenario = load_scenario(self.config.scenario, **self.config.env_overrides())
        self.observation = scenario.ego.observation
        self._scenario = scenario
        self._kinematics = KinematicsObservation(
            scenario.observation, scenario.lane_count, scenario.lane_width
        )
        self._stacks: dict[int, Any] = {}

    def reset(self, row: int) -> None:
        self._stacks.pop(row, None)

    def observe(self, state: Any, row: int) -> np.ndarray:
        from marl_ribppo.observations import ImageObservation

        view = state.viewed_from(row)
        cfg = self._scenario
        if self.observation == "kinematics":
            return self._kinematics.observe(view, 0)
        stack = self._stacks.get(row)
        if stack is None:
            stack = ImageObservation(cfg.ego_raster, cfg.risk, view.lane_count, view.lane_width)
            self._stacks[row] = stack
            return stack.reset(view)
        return stack.push(view)

    def act(self, state: Any, row: int) -> int:
        return int(self.policy.act(self.observe(state, row), {}))
