"""Adversary run directories: start one, resume one (``marl-ribppo adversary train``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from marl_ribppo.adversary.config import ADVERSARY_FORMAT, AdversaryConfig, load_adversary_config
from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.results import TrainResult


def resumed_adversary_config(
    run_dir: Path, changes: dict[str, Any], override: bool = False
) -> tuple[AdversaryConfig, dict[str, dict[str, Any]]]:
    """The saved config of ``run_dir`` with ``changes`` (only `config.RESUMABLE` keys, unless
    ``override``), and the settings it changes from what the checkpoint trained with (an
    error naming them unless ``override``; `marl_ribppo.ppo.runs.resume_settings`)."""
    from marl_ribppo.adversary.config import ADVERSARY_ALGO
    from marl_ribppo.ppo.runs import resume_settings

    saved = load_adversary_config(run_dir).to_dict()
    config: AdversaryConfig
    config, overrides = resume_settings(
        AdversaryConfig, run_dir, saved, changes, ADVERSARY_ALGO, "adversary", override
    )
    return config, overrides


def adversary_run(
    config: AdversaryConfig,
    out: Path,
    resume: bool = False,
    quiet: bool = False,
    overrides: dict[str, Any] | None = None,
) -> TrainResult:
    """Train (or resume) the adversary run ``out`` (the ``adversary`` learner of
    `marl_ribppo.ppo.learners`); every input is checked before anything
    is written, then the directory is locked while the run writes into it."""
    import tomli_w

    from marl_ribppo.adversary.env import adversary_scenario
    from marl_ribppo.ppo.checkpoint import CHECKPOINT
    from marl_ribppo.ppo.learners import LEARNERS
    from marl_ribppo.ppo.runs import check_nothing_logged, first_checkpoint_step
    from marl_ribppo.rundir import (
        ADVERSARY_RUN,
        check_out_kind,
        check_output_dir,
        locked,
        record_provenance,
        run_kind,
    )

    check_output_dir(out, "--out")
    check_out_kind(out, ADVERSARY_RUN)
    kind = run_kind(out)  # None or an adversary run, from here on
    if not resume and (out / CHECKPOINT).exists():
        held = "an adversary run" if kind == ADVERSARY_RUN else "a checkpoint"
        raise ConfigError(f"{out} already holds {held}; use --resume {out} or another --out")
    from marl_ribppo.scenario import load_scenario

    scene = load_scenario(config.scenario, **config.scenario_overrides())
    adversary_scenario(scene.to_dict(), config.hdvs, config.ego, config.shield)
    if resume and not (out / CHECKPOINT).exists() and kind == ADVERSARY_RUN:
        # Interrupted before its first checkpoint: nothing trained, from step 0.
        check_nothing_logged(out, first_checkpoint_step(load_adversary_config(out)))
        resume = False
        if not quiet:
            print(f"{out}: no checkpoint yet (interrupted before the first); from step 0")
    learner = LEARNERS.lookup("adversary")
    if resume:
        done = learner.completed_steps(out, config)  # readable, and fits the network
        if config.total_steps < done:
            raise ConfigError(
                f"--total-steps: the run in {out} has done {done} steps already; give at least {done}"
            )
    with locked(out, "adversary run"):
        record_provenance(out, "adversary", overrides=overrides or None)
        record = ADVERSARY_FORMAT.stamp(config.to_dict())
        (out / "config.toml").write_text(tomli_w.dumps(record), encoding="utf-8")
        if not quiet:
            verb = "resuming" if resume else "training"
            print(
                f"{verb} an adversary (HDVs {list(config.hdvs)} of {config.scenario}) against "
                f"ego {config.ego} for {config.total_steps} steps -> {out}"
            )
        return learner.train(config, out, resume=resume)
