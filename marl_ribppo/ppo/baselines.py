"""The paper's baselines through Stable-Baselines3 on the ego's Gymnasium view.

``dqn``, ``a2c``, ``sb3-ppo`` (discrete meta-actions) and ``ddpg`` (continuous ego action)
train SB3's ``MlpPolicy`` on the kinematics observation, with no shield and the MPC's
front-gap constraint off, like the other ablations without a safety layer. They share our
run directory layout, metric names (``metrics.csv``, TensorBoard), progress line,
checkpointing cadence, ``--resume`` and ``evaluate``. Their model is SB3's own zip
(``sb3_model.zip``), which unpickles Python objects: load only files you trust.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.ppo.config import TrainConfig
from marl_ribppo.ppo.logging import MetricsLogger, Progress
from marl_ribppo.ppo.policy import sb3_class


def quiet_sb3_logger() -> Any:
    """An SB3 logger that writes nowhere: our metrics go through `MetricsLogger`. Without
    it, each ``learn`` makes an empty ``SB3-<date>`` folder in the system's temporary
    directory, one per run and never removed."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def _model_kwargs(config: TrainConfig, env: Any) -> dict[str, Any]:
    common: dict[str, Any] = {
        "seed": config.seed,
        "device": "cpu",
        "verbose": 0,
        "gamma": config.gamma,
    }
    if config.algo == "sb3-ppo":
        batch = config.num_steps * config.num_envs
        return common | {
            "n_steps": config.num_steps,
            "batch_size": max(2, batch // config.num_minibatches),
            "n_epochs": config.update_epochs,
            "learning_rate": config.learning_rate,
            "gae_lambda": config.gae_lambda,
            "clip_range": config.clip_coef,
            "ent_coef": config.ent_coef,
            "vf_coef": config.vf_coef,
            "max_grad_norm": config.max_grad_norm,
        }
    if config.algo == "a2c":
        return common | {"n_steps": min(config.num_steps, 16), "ent_coef": config.ent_coef}
    if config.algo == "dqn":
        return common | {
            "learning_starts": min(200, max(1, config.total_steps // 4)),
            "buffer_size": 50_000,
            "train_freq": 4,
            "target_update_interval": 500,
            "exploration_fraction": 0.3,
        }
    from stable_baselines3.common.noise import NormalActionNoise

    n = int(np.prod(env.action_space.shape))
    return common | {
        "learning_starts": min(200, max(1, config.total_steps // 4)),
        "buffer_size": 50_000,
        "action_noise": NormalActionNoise(np.zeros(n), 0.2 * np.ones(n)),
    }


def save_model_atomically(model: Any, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".sb3-", suffix=".zip", dir=path.parent)
    os.close(fd)
    try:
        model.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def train_sb3(config: TrainConfig, run_dir: Path, resume: bool = False) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from marl_ribppo.ppo.checkpoint import CheckpointError
    from marl_ribppo.ppo.envs import make_env_fn
    from marl_ribppo.ppo.policy import SB3_MODEL
    from marl_ribppo.ppo.results import TrainingInterrupted, TrainResult

    fns = [
        make_env_fn(
            config.scenario,
            config.env_overrides(),
            False,
            config.max_cycles or None,
            config.seed * 10_007 + i,
        )
        for i in range(config.num_envs)
    ]
    env = DummyVecEnv(fns) if config.num_envs == 1 else SubprocVecEnv(fns)
    cls = sb3_class(config.algo)
    path = run_dir / SB3_MODEL
    if resume:
        if not path.is_file():
            env.close()
            raise CheckpointError(f"{path}: no Stable-Baselines3 model to resume from")
        try:
            model = cls.load(path, env=env, device="cpu")
        except Exception as exc:
            env.close()
            raise CheckpointError(
                f"{path}: corrupt or unreadable Stable-Baselines3 model ({exc})"
            ) from None
    else:
        model = cls("MlpPolicy", env, **_model_kwargs(config, env))
    model.set_logger(quiet_sb3_logger())
    start = int(model.num_timesteps)
    logger = MetricsLogger(run_dir)
    progress = Progress(config.total_steps, start=start)
    every = max(config.checkpoint_every * config.batch_size, 1)
    state = {"episodes": 0}

    class Monitor(BaseCallback):
        """Our metric names, progress line and periodic atomic checkpoints."""

        def __init__(self) -> None:
            super().__init__()
            self.recent: deque[dict[str, float]] = deque(maxlen=20)
            self.last_save = start
            self.last_print = start

        def _on_step(self) -> bool:
            step = int(self.num_timesteps)
            for info in self.locals.get("infos", []):
                record = info.get("episode_metrics")
                if isinstance(record, dict) and "return_raw" in record:
                    state["episodes"] += 1
                    self.recent.append(record)
                    logger.log_episode(step, record)
            if step - self.last_print >= config.batch_size:
                self.last_print = step
                rets = [r["return_raw"] for r in self.recent]
                cols = [r["collision"] for r in self.recent]
                progress.update(
                    step,
                    float(np.mean(rets)) if rets else None,
                    float(np.mean(cols)) if cols else None,
                )
                if cols:
                    logger.log(step, "safety/collision_rate", float(np.mean(cols)))
            if step - self.last_save >= every:
                self.last_save = step
                save_model_atomically(self.model, path)
                logger.flush()
            return True

    remaining = max(1, config.total_steps - start)
    try:
        model.learn(
            total_timesteps=remaining,
            callback=Monitor(),
            reset_num_timesteps=not resume,
            progress_bar=False,
        )
    except KeyboardInterrupt:
        save_model_atomically(model, path)
        progress.close()
        logger.close()
        env.close()
        raise TrainingInterrupted(int(model.num_timesteps)) from None
    save_model_atomically(model, path)
    progress.close()
    logger.close()
    env.close()
    steps = int(model.num_timesteps)
    return TrainResult(
        run_dir, steps, math.ceil(steps / max(config.batch_size, 1)), state["episodes"]
    )
