"""Run directories: start a training run, resume one, and the main job (train, evaluate,
report). The Python API behind ``marl-ribppo train`` and ``marl-ribppo run``.

A run directory holds ``config.toml`` (the resolved `TrainConfig`), the checkpoint
(``checkpoint.pt``, or ``sb3_model.zip`` for a baseline), ``metrics.csv`` and
``tensorboard/``; the main job adds ``eval.json``, ``curves.png`` and ``report.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.config import RUN_FORMAT, TrainConfig, dump_toml

"""The settings a resumed run may change."""
TRAINED_FILES = ("checkpoint.pt", "sb3_model.zip")


def holds_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` already holds a trained model."""
    return any((run_dir / name).exists() for name in TRAINED_FILES)


def default_run_dir(config: TrainConfig) -> Path:
    """CleanRL's run name: ``runs/{scenario}__{algo}__{seed}__{time}``."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{Path(config.scenario).stem}__{config.algo}__{config.seed}__{stamp}"


def resumed_config(
    run_dir: Path, changes: dict[str, Any], override: bool = False
) -> tuple[TrainConfig, dict[str, dict[str, Any]]]:
    """The saved config of ``run_dir`` with ``changes`` applied (only `config.RESUMABLE`
    keys, unless ``override``), and the settings it changes from what the checkpoint
    trained with (`resume_settings`).

    The saved ``config.toml`` must be what the checkpoint trained with (the copy the
    checkpoint holds), outside the resumable keys: a hand edit (a learning rate, the
    scenario) would otherwise be applied silently half-way through the run. With
    ``override`` it is applied, and `train_run` records it in ``provenance.json``."""
    from marl_ribppo.ppo.config import load_run_config
    from marl_ribppo.ppo.learners import learner_for

    saved = load_run_config(run_dir).to_dict()
    config, overrides = resume_settings(
        TrainConfig, run_dir, saved, changes, saved["algo"], "train", override
    )
    if overrides and not getattr(learner_for(config), "applies_overrides", True):
        raise ConfigError(
            f"--override: {config.algo} resumes with the settings its model file holds, so "
            f"{', '.join(overrides)} cannot change; train a new run with them"
        )
    return config, overrides


def resume_settings(
    cls: type[Any],
    run_dir: Path,
    saved: dict[str, Any],
    changes: dict[str, Any],
    algo: str,
    where: str,
    override: bool,
) -> tuple[Any, dict[str, dict[str, Any]]]:
    """A resume's config (``saved`` with ``changes``, `config.resumed`) and the settings it
    changes outside `config.RESUMABLE`: against the config the checkpoint of ``run_dir``
    trained with (an error naming them unless ``override``, `config.check_resumed_settings`),
    or, with no copy to compare with (before the first checkpoint, or a model file of its
    own), against ``saved``. Every learner's resume goes through it."""
    from marl_ribppo.config import changed_settings, check_resumed_settings, resumed
    from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint

    config = resumed(cls, saved, changes, where, override)
    trained = None
    if (run_dir / CHECKPOINT).is_file():
        trained = load_checkpoint(run_dir / CHECKPOINT, algo).get("config")
    if not isinstance(trained, dict):
        return config, changed_settings(saved, config.to_dict())
    file = run_dir / "config.toml"
    return config, check_resumed_settings(file, trained, config.to_dict(), override)


@dataclass
class RunOutcome:
    run_dir: Path
    config: TrainConfig
    global_step: int
    episodes: int
    resumed: bool


def train_run(
    config: TrainConfig,
    run_dir: Path,
    resume: bool = False,
    quiet: bool = False,
    env_fns: Any = None,
    overrides: dict[str, Any] | None = None,
) -> RunOutcome:
    """Train ``config`` into ``run_dir`` (resuming its checkpoint when ``resume``).

    A new run refuses a directory that already holds one. The scenario and the variant's
    overrides are validated before any worker starts. ``overrides`` (the settings a
    ``--resume --override`` changes, from `resumed_config`) are recorded in the run's
    ``provenance.json``.
    """
    from marl_ribppo.ppo.learners import learner_for
    from marl_ribppo.rundir import (
        EGO_RUN,
        check_out_kind,
        check_output_dir,
        locked,
        record_provenance,
    )
    from marl_ribppo.scenario import load_scenario

    check_output_dir(run_dir, "--out")
    check_out_kind(run_dir, EGO_RUN)
    if not resume and holds_run(run_dir):
        raise ConfigError(
            f"{run_dir} already holds a trained run; use --resume {run_dir} or another --out"
        )
    load_scenario(config.scenario, **config.env_overrides())
    if resume and _before_first_checkpoint(run_dir, config):
        # Interrupted before its first checkpoint (while its environments started):
        # nothing was trained, so the run starts from step 0 with its saved config.
        resume = False
        if not quiet:
            print(f"{run_dir}: no checkpoint yet (interrupted before the first); from step 0")
    if resume:
        done = completed_steps(run_dir, config)  # the checkpoint is readable and finite
        if config.total_steps < done:
            raise ConfigError(
                f"--total-steps: the run in {run_dir} has done {done} steps already; give at "
                f"least {done}"
            )
    with locked(run_dir, "training run"):
        record_provenance(run_dir, "train", overrides=overrides or None)
        (run_dir / "config.toml").write_text(dump_toml(RUN_FORMAT.stamp(config.to_dict())))
        if not quiet:
            verb = "resuming" if resume else "training"
            print(
                f"{verb} {config.algo} on {config.scenario} for {config.total_steps} steps "
                f"-> {run_dir}"
            )
        result = learner_for(config).train(config, run_dir, resume=resume, env_fns=env_fns)
    return RunOutcome(run_dir, config, result.global_step, result.episodes, resume)


def _before_first_checkpoint(run_dir: Path, config: TrainConfig) -> bool:
    """Whether ``run_dir`` holds a run's config but nothing its learner can resume from:
    no model file at all (a corrupt one is an error, never overwritten), and no sign that
    one was written and removed since (`check_nothing_logged`)."""
    from marl_ribppo.ppo.checkpoint import CheckpointError

    if holds_run(run_dir) or not (run_dir / "config.toml").is_file():
        return False
    try:
        completed_steps(run_dir, config)
    except (CheckpointError, FileNotFoundError):
        from marl_ribppo.ppo.config import load_run_config

        # the step of the first checkpoint of the run as it was started (its saved config:
        # a resume may raise total_steps)
        check_nothing_logged(run_dir, first_checkpoint_step(load_run_config(run_dir)))
        return True
    return False  # a learner that keeps its state elsewhere has something to resume


def first_checkpoint_step(config: Any) -> int:
    """The environment step of a run's first checkpoint: after ``checkpoint_every``
    updates of ``num_envs * num_steps`` steps, or at the end of a shorter budget."""
    per_update = config.num_envs * config.num_steps
    return int(min(config.checkpoint_every * per_update, config.total_steps))


def check_nothing_logged(run_dir: Path, first_checkpoint: int) -> None:
    """Refuse a run directory without a checkpoint whose ``metrics.csv`` logs training at
    or beyond ``first_checkpoint`` (the step its first checkpoint was written at): the
    checkpoint was removed, and restarting from step 0 would write over the logged run.
    A run that stopped before that step (killed, or failed) had none: it starts again."""
    from marl_ribppo.ppo.logging import last_logged_step

    last = last_logged_step(run_dir / "metrics.csv")
    if last is not None and last >= first_checkpoint:
        raise ConfigError(
            f"{run_dir}: checkpoint.pt is missing, though metrics.csv logs training to step "
            f"{last}, past the first checkpoint (step {first_checkpoint}); restore the "
            "checkpoint, or train a new run in another directory"
        )


def completed_steps(run_dir: Path, config: TrainConfig) -> int:
    """Environment steps the run's checkpoint holds (a `CheckpointError` if it is unusable)."""
    from marl_ribppo.ppo.learners import learner_for

    return learner_for(config).completed_steps(run_dir, config)


def main_job(
    algo: str = "ribppo-s",
    scenario: str = "normal",
    total_steps: int = 48_000,
    seed: int = 0,
    episodes: int = 20,
    out: Path = Path("runs/main"),
) -> tuple[RunOutcome, dict[str, Any], Path]:
    """Train (or resume ``out`` up to ``total_steps``), evaluate, and write ``report.md``.

    Returns the training outcome, the evaluation report and the report's path.
    """
    from marl_ribppo.config import from_mapping
    from marl_ribppo.ppo.evaluate import evaluate, format_report, write_json
    from marl_ribppo.ppo.report import write_report
    from marl_ribppo.rundir import EGO_RUN, check_out_kind, check_output_dir, locked
    from marl_ribppo.scenario import load_scenario

    check_output_dir(out, "--out")
    check_out_kind(out, EGO_RUN)
    if holds_run(out):
        print(f"{out} holds a run: resuming it up to {total_steps} steps")
        config, _ = resumed_config(out, {"total_steps": total_steps})
    else:
        config = from_mapping(
            TrainConfig,
            {"algo": algo, "scenario": scenario, "total_steps": total_steps, "seed": seed},
            "train",
        )
    load_scenario(config.scenario, **config.env_overrides())  # before the lock makes `out`
    resume = holds_run(out)
    with locked(out, "run"):  # train_run takes it again (re-entrant): one holder throughout
        outcome = train_run(config, out, resume=resume)
        print(
            f"done: {outcome.global_step} steps, {outcome.episodes} episodes, checkpoint in {out}"
        )
        report = evaluate(out, episodes, seed=10_000 + seed)
        print(format_report(report))
        write_json(report, out / "eval.json")
        return outcome, report, write_report(out, report)
