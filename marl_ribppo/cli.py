"""The ``marl-ribppo`` command.

Heavy modules (highway-env, torch, cvxpy) are imported inside the command that needs them,
so ``marl-ribppo --help`` and argument errors are instant.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from marl_ribppo.exit_codes import EXIT_INTERRUPTED, EXIT_NEGATIVE, EXIT_USAGE


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit code 2), like every other bad input."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_simulator_argument(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--simulator {highway,numpy}``, applied as the scenario override ``simulator``
    (None, the default: as the scenario says, or as ``default`` describes)."""
    from marl_ribppo.scenario import SIMULATORS

    parser.add_argument(
        "--simulator",
        choices=SIMULATORS,
        default=None,
        help="what steps the road: highway (highway-env, the reference) or numpy "
        f"(marl_ribppo.sim, the same trajectories) (default: {default or 'as the scenario says'})",
    )


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="run scripted episodes and print per-episode metrics",
        description="Run episodes with a scripted ego and the scenario's HDV policies; print "
        "distance, mean speed, collisions and lane changes per episode.",
    )
    p.add_argument(
        "--scenario", default="normal", help="shipped scenario name or TOML path (default: normal)"
    )
    p.add_argument("--episodes", type=int, default=3, help="number of episodes (default: 3)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the first episode; episode k uses seed+k (default: 0)",
    )
    p.add_argument(
        "--ego",
        default="idle",
        choices=("idle", "random"),
        help="scripted ego: 'idle' keeps its lane at the MPC's desired speed, 'random' draws meta-actions",
    )
    p.add_argument(
        "--hdv-policy", default=None, help="override every HDV's policy (e.g. idm, cut_in)"
    )
    p.add_argument(
        "--max-cycles",
        type=int,
        default=None,
        help="truncate episodes after this many policy steps",
    )
    p.add_argument(
        "--shield",
        choices=("off", "replace", "mask"),
        default=None,
        help="the ego's safety shield (default: the scenario's); on also turns the MPC gap "
        "constraint on, off turns it off",
    )
    add_simulator_argument(p)
    p.add_argument(
        "--gif", type=Path, default=None, help="write the first episode as an animated GIF"
    )
    p.add_argument("--json", type=Path, default=None, help="also write the metrics as JSON")
    p.set_defaults(func=cmd_simulate)


def _positive(name: str, value: int) -> None:
    from marl_ribppo.config import ConfigError

    if value < 1:
        raise ConfigError(f"{name} must be >= 1, got {value}")


def _non_negative(name: str, value: int) -> None:
    from marl_ribppo.config import ConfigError

    if value < 0:
        raise ConfigError(f"{name} must be >= 0, got {value}")


def _usage(message: str) -> None:
    from marl_ribppo.config import ConfigError

    raise ConfigError(message)


def cmd_simulate(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import check_output_file

    _positive("--episodes", args.episodes)
    _non_negative("--seed", args.seed)
    if args.max_cycles is not None:
        _positive("--max-cycles", args.max_cycles)
    check_output_file(args.gif, "--gif", ".gif")
    check_output_file(args.json, "--json")
    from marl_ribppo.simulate import format_simulate_table, simulate, write_outputs

    result = simulate(
        args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        ego=args.ego,
        hdv_policy=args.hdv_policy,
        max_cycles=args.max_cycles,
        shield=args.shield,
        record=args.gif is not None,
        simulator=args.simulator,
    )
    print(format_simulate_table(result))
    for path in write_outputs(result, args.gif, args.json):
        extra = f" ({len(result.frames)} frames)" if path == args.gif else ""
        print(f"wrote {path}{extra}")
    return 0


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenarios",
        help="list the shipped scenarios, or validate a scenario file",
        description="Without arguments, list the shipped scenarios. 'validate FILE' checks a file.",
    )
    p.add_argument("action", nargs="?", choices=("list", "validate"), default="list")
    p.add_argument("file", nargs="?", type=Path, help="scenario file for 'validate'")
    p.set_defaults(func=cmd_scenarios)


def cmd_scenarios(args: argparse.Namespace) -> int:
    from marl_ribppo.scenario import ScenarioError, list_scenarios, load_scenario

    if args.action == "validate":
        if args.file is None:
            print("marl-ribppo: error: 'scenarios validate' needs a FILE", file=sys.stderr)
            return 2
        text = str(args.file)  # a path as given; a bare name is a file here, not a shipped one
        if not text.endswith(".toml") and "/" not in text and os.sep not in text:
            text = f"./{text}"
        try:
            config = load_scenario(text)
        except ScenarioError as exc:
            print(f"invalid: {exc}", file=sys.stderr)
            return 1
        agents = 1 + len(config.external_hdvs)
        print(
            f"ok: {args.file}: scenario {config.name!r}, {config.lane_count} lanes, {len(config.hdv)} HDVs, {agents} agent(s)"
        )
        return 0
    for name, path in list_scenarios().items():
        config = load_scenario(path.as_posix())
        policies = ",".join(sorted({h.policy for h in config.hdv})) or "-"
        print(f"{name:<12} {len(config.hdv)} HDVs  [{policies}]  {config.description}")
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure speed against reference implementations in the same run",
        description="Benchmarks print ratios against a reference measured in the same run.",
    )
    p.add_argument(
        "target",
        choices=("env", "risk", "shield", "mpc", "train", "falsify"),
        help="what to benchmark",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="env, risk, train: policy steps (calls) per measurement; shield, mpc: checks "
        "(solves) (default: 400)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="env, risk, train: scenario whose road and traffic are measured (default: normal)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="env, risk: repeat each measurement, report the best (default: 3)",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    p.add_argument(
        "--families",
        default=None,
        metavar="F1,F2",
        help="falsify: manoeuvre families to measure, comma-separated, or 'all' (default: all)",
    )
    p.set_defaults(func=cmd_bench)


BENCH_FLAGS = {
    "env": ("steps", "scenario", "repeats"),
    "risk": ("steps", "scenario", "repeats"),
    "train": ("steps", "scenario"),
    "shield": ("steps",),
    "mpc": ("steps",),
    "falsify": ("families",),
}
"""The flags each ``bench`` target reads; any other given is an error."""
BENCH_DEFAULTS = {"steps": 400, "scenario": "normal", "repeats": 3}


def cmd_bench(args: argparse.Namespace) -> int:
    from marl_ribppo.config import ConfigError
    from marl_ribppo.rundir import check_output_file

    used = BENCH_FLAGS[args.target]
    for flag in ("steps", "scenario", "repeats", "families"):
        if getattr(args, flag) is not None and flag not in used:
            takers = [t for t, flags in BENCH_FLAGS.items() if flag in flags]
            raise ConfigError(
                f"--{flag}: 'bench {args.target}' does not read it (only {', '.join(takers)})"
            )
    for flag, default in BENCH_DEFAULTS.items():
        if getattr(args, flag) is None:
            setattr(args, flag, default)
    _positive("--steps", args.steps)
    _positive("--repeats", args.repeats)
    check_output_file(args.json, "--json")
    from marl_ribppo import bench

    if args.target == "env":
        table = bench.bench_env(args.scenario, steps=args.steps, repeats=args.repeats)
        print(bench.format_table(table))
    elif args.target == "falsify":
        table = plugin("marl_ribppo.bench", "falsify")(args)
    elif args.target == "shield":
        from marl_ribppo.shield.benchmark import bench_shield, format_shield_table

        table = bench_shield(repeats=max(args.steps, 100))
        print(format_shield_table(table))
    elif args.target == "mpc":
        from marl_ribppo.mpc.benchmark import bench_mpc, format_mpc_table

        table = bench_mpc(solves=args.steps)
        print(format_mpc_table(table))
    elif args.target == "risk":
        table = bench.bench_risk(args.scenario, calls=args.steps, repeats=args.repeats)
        print(bench.format_risk_table(table))
    else:
        table = bench.bench_train(args.scenario, steps=args.steps)
        print(bench.format_train_table(table))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(table, indent=2))
    return 0


def _add_plot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot",
        help="draw the project's figures",
        description="risk-field: the static, dynamic and hybrid fields of the paper's Fig. 3 "
        "scene. shield: the Fig. 7 lane-change check (risk surface, trajectory, cumulative risk "
        "against R_safe). curves RUN_DIR...: return, speed and collision rate over training "
        "(Fig. 8). study DIR: Figs. 8-13 of an experiment directory (into --out, default "
        "DIR/figures).",
    )
    p.add_argument(
        "figure", choices=("risk-field", "shield", "curves", "study"), help="which figure"
    )
    p.add_argument(
        "runs", nargs="*", type=Path, help="run directories ('curves'), a study directory ('study')"
    )
    p.add_argument("--out", type=Path, default=None, help="output PNG (default: <figure>.png)")
    p.add_argument(
        "--rollout",
        type=Path,
        default=None,
        help="'study' only: the run that drives Figs. 12-13 (default: the study's "
        "normal/ribppo-s/seed_0; it needs its checkpoint)",
    )
    p.add_argument(
        "--example-seeds",
        type=int,
        default=None,
        metavar="N",
        help="'study' only: Figs. 12-13 each show the first of reset seeds 0..N-1 (not "
        "shown before) whose ego changes lane within 3 s (default: 20; at least 2)",
    )
    p.set_defaults(func=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import FIGURE_SUFFIXES, check_output_file

    if args.figure == "study":
        return _plot_study(args)
    if args.rollout is not None or args.example_seeds is not None:
        _usage("--rollout and --example-seeds are for 'plot study' only")
    out = args.out or Path(f"{args.figure.replace('-', '_')}.png")
    check_output_file(out, "--out", FIGURE_SUFFIXES)
    if args.figure == "curves" and not args.runs:
        _usage("'plot curves' needs one or more run directories")
    if args.figure != "curves" and args.runs:
        _usage(f"'plot {args.figure}' takes no run directories")
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.figure == "curves":
        from marl_ribppo.ppo.plots import plot_curves

        path = plot_curves(args.runs, out)
    elif args.figure == "shield":
        from marl_ribppo.shield.plot import plot_shield

        path = plot_shield(out)
    else:
        from marl_ribppo.risk.plot import plot_risk_field

        path = plot_risk_field(out)
    print(f"wrote {path}")
    return 0


def _plot_study(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import check_output_dir
    from marl_ribppo.study.plots import EXAMPLE_SEEDS, ROLLOUTS, plot_study

    if len(args.runs) != 1 or not args.runs[0].is_dir():
        _usage("'plot study' needs one study directory (marl-ribppo experiment --out DIR)")
    check_output_dir(args.out, "--out")
    if args.rollout is not None and not (args.rollout / "config.toml").is_file():
        _usage(f"--rollout {args.rollout}: not a run directory (no config.toml)")
    seeds = EXAMPLE_SEEDS if args.example_seeds is None else args.example_seeds
    if seeds < len(ROLLOUTS):  # one seed of its own for each rollout figure
        _usage(f"--example-seeds: must be at least {len(ROLLOUTS)}, got {seeds}")
    written, skipped, notes = plot_study(
        args.runs[0], args.out, rollout=args.rollout, example_seeds=seeds
    )
    for path in written:
        print(f"wrote {path}")
    for reason in skipped:
        print(f"skipped {reason}")
    for note in notes:
        print(note)
    return 0


def _add_experiment(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment",
        help="run a study: algorithms x scenarios x seeds, resumable, with an aggregate",
        description="Train and evaluate every run of SPEC (a TOML file, or a shipped spec: "
        "paper) into DIR/runs/<scenario>/<algo>/seed_<k>/, then write DIR/results.json and "
        "DIR/results.md. Run it again to resume: finished runs are skipped, a killed run "
        "resumes from its checkpoint, a failed one (DIR/.../error.txt) is retried. Exits 1 "
        "when a run failed.",
    )
    p.add_argument("spec", help="study spec: a TOML file or a shipped name (paper)")
    p.add_argument("--out", type=Path, required=True, help="study directory")
    p.add_argument("--workers", type=int, default=1, help="runs at a time (default: 1; at most 64)")
    p.add_argument(
        "--backend", default="process", help="process (default) or ray: how runs are spread"
    )
    p.add_argument("--address", default=None, help="with --backend ray: the Ray cluster")
    add_simulator_argument(
        p, "as the spec's scenarios say; given, it joins the spec's [env_overrides]"
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: rewrite results.json and results.md from the finished runs",
    )
    p.set_defaults(func=cmd_experiment)


def _with_simulator(spec: Any, simulator: str | None) -> Any:
    """The study spec with ``simulator`` as a study-wide scenario override (a key of its
    ``[env_overrides]``, so part of the study's identity), unless every scenario of the
    spec runs on it already."""
    import dataclasses

    from marl_ribppo.config import deep_merge
    from marl_ribppo.scenario import load_scenario, simulator_overrides

    extra = simulator_overrides(simulator)
    if not extra:
        return spec
    if all(load_scenario(s, **spec.env_overrides).simulator == simulator for s in spec.scenarios):
        return spec
    return dataclasses.replace(spec, env_overrides=deep_merge(spec.env_overrides, extra))


def cmd_experiment(args: argparse.Namespace) -> int:
    from marl_ribppo.study.runner import run_study
    from marl_ribppo.study.spec import load_spec

    _positive("--workers", args.workers)
    spec = _with_simulator(load_spec(args.spec), args.simulator)
    if args.report_only:
        from marl_ribppo.study.runner import report_study

        result = report_study(spec, args.out)
    else:
        result = run_study(
            spec, args.out, workers=args.workers, backend=args.backend, address=args.address
        )
    print(
        f"experiment {spec.name}: {result.done}/{result.runs} runs done, "
        f"{len(result.failed)} failed, results in {result.results}"
    )
    for name in result.failed:
        print(f"failed: {name} (see {args.out / 'runs' / name / 'error.txt'})")
    return EXIT_NEGATIVE if result.failed else 0


def _add_adversary(sub: argparse._SubParsersAction) -> None:
    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.ppo.config import add_arguments

    p = sub.add_parser(
        "adversary",
        help="train learned adversarial HDVs, or evaluate one",
        description="train: PPO for the named HDV rows of a scenario (one shared policy), "
        "the ego frozen behind its shield and MPC, with a responsibility-aware reward. "
        "evaluate RUN: how often the adversary provokes ego-at-fault collisions.",
    )
    inner = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    train = inner.add_parser("train", help="train an adversary into --out DIR")
    train.add_argument("--out", type=Path, default=None, help="run directory")
    train.add_argument(
        "--config", type=Path, default=None, help="TOML file of AdversaryConfig values (flags win)"
    )
    train.add_argument("--resume", type=Path, default=None, metavar="DIR", help="continue DIR")
    _add_override(train)
    add_arguments(train, AdversaryConfig, skip=("reward", "simulator"))
    add_simulator_argument(train, "as the scenario says; with --resume, as the run was trained")
    train.set_defaults(func=cmd_adversary_train)
    evaluate = inner.add_parser("evaluate", help="evaluate a trained adversary")
    evaluate.add_argument("run", type=Path, help="adversary run directory")
    evaluate.add_argument("--episodes", type=int, default=100)
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    evaluate.add_argument("--ego", default=None, help="another frozen ego (default: its own)")
    evaluate.add_argument(
        "--scenario",
        default=None,
        help="evaluate in another scene (name or TOML path; default: the run's own)",
    )
    evaluate.add_argument("--json", type=Path, default=None, help="also write the report")
    evaluate.set_defaults(func=cmd_adversary_evaluate)


def cmd_adversary_train(args: argparse.Namespace) -> int:

    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.adversary.runs import adversary_run, resumed_adversary_config
    from marl_ribppo.ppo.config import resolve
    from marl_ribppo.ppo.results import TrainingInterrupted

    if args.resume is not None:
        _nothing_new_with_resume(args)
        out: Path = args.resume
        if not out.is_dir():
            _usage(f"--resume: {out} is not an adversary run directory")
        given = {k: v for k, v in vars(args).items() if v is not None}
        changes = {k: given[k] for k in AdversaryConfig.__dataclass_fields__ if k in given}
        config, overrides = resumed_adversary_config(out, changes, args.override)
    else:
        _no_override_without_resume(args)
        overrides = {}
        if args.out is None:
            _usage("adversary train needs --out DIR")
        out = args.out
        base = {}
        if args.config is not None:
            from marl_ribppo.config import read_toml

            base = read_toml(args.config, "--config")
        config = resolve(args, base, AdversaryConfig, "adversary")
    try:
        result = adversary_run(config, out, args.resume is not None, overrides=overrides)
    except TrainingInterrupted as exc:
        print(
            f"interrupted at step {exc.global_step}; checkpoint saved; resume with: "
            f"marl-ribppo adversary train --resume {out}"
        )
        return EXIT_INTERRUPTED
    print(f"done: {result.global_step} steps, {result.episodes} episodes, adversary in {out}")
    return 0


def cmd_adversary_evaluate(args: argparse.Namespace) -> int:
    from marl_ribppo.adversary.evaluate import (
        adversary_inputs,
        evaluate_adversary,
        format_adversary_report,
        write_report,
    )
    from marl_ribppo.rundir import check_output_file, check_outputs_apart

    _positive("--episodes", args.episodes)
    _non_negative("--seed", args.seed)
    check_output_file(args.json, "--json")
    if args.json is not None:
        check_outputs_apart(
            [("--json", args.json)], adversary_inputs(args.run, args.ego, args.scenario)
        )
    report = evaluate_adversary(args.run, args.episodes, args.seed, args.ego, args.scenario)
    print(format_adversary_report(report))
    if args.json is not None:
        write_report(report, args.json)
        print(f"wrote {args.json}")
    return 0


def _add_render_obs(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render-obs",
        help="save the channels of a real ego image observation",
        description="Run the scenario with an idling ego for STEP policy steps and save every "
        "channel of the ego's image observation side by side, beside the rendered scene.",
    )
    p.add_argument("--scenario", default="normal", help="shipped scenario name or TOML path")
    p.add_argument(
        "--step", type=int, default=6, help="policy steps to run before the snapshot (default: 6)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--observation",
        default="risk_image",
        choices=("risk_image", "scene_image"),
        help="which image observation (default: risk_image)",
    )
    p.add_argument("--out", type=Path, default=Path("observation.png"), help="output PNG")
    p.set_defaults(func=cmd_render_obs)


def cmd_render_obs(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import FIGURE_SUFFIXES, check_output_file

    _non_negative("--step", args.step)
    _non_negative("--seed", args.seed)
    check_output_file(args.out, "--out", FIGURE_SUFFIXES)
    from marl_ribppo.actions import Action
    from marl_ribppo.env.parallel import EGO, HighwayParallelEnv
    from marl_ribppo.env.plots import plot_observation

    env = HighwayParallelEnv(
        args.scenario,
        hdv_policy="idm",
        render_mode="rgb_array",
        ego={"observation": args.observation},
    )
    obs, infos = env.reset(seed=args.seed)
    for done in range(args.step):
        if not env.agents:
            _usage(
                f"the episode ended before --step {args.step} (after {done} steps); choose "
                "a smaller step"
            )
        obs, _, _, _, infos = env.step({EGO: int(Action.IDLE)})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    path = plot_observation(
        obs[EGO],
        env.config.ego_raster,
        env.render(),
        args.out,
        title=f"{env.config.name}, seed {args.seed}, step {args.step}, t = {infos[EGO]['time']:.1f} s, "
        f"ego risk {infos[EGO]['risk']:.2f}",
    )
    env.close()
    print(f"wrote {path}")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from marl_ribppo.ppo.config import add_arguments

    p = sub.add_parser(
        "train",
        help="train an ego (ribppo-s, the ablations, or an SB3 baseline)",
        description="Train the ego with --algo into --out DIR (config.toml, checkpoint.pt, "
        "metrics.csv, tensorboard/). --resume DIR continues an interrupted run.",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: runs/{scenario}__{algo}__{seed}__{time})",
    )
    p.add_argument(
        "--config", type=Path, default=None, help="TOML file of TrainConfig values (flags win)"
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its checkpoint",
    )
    _add_override(p)
    add_arguments(p, skip=("simulator",))
    add_simulator_argument(p, "as the scenario says; with --resume, as the run was trained")
    p.set_defaults(func=cmd_train)


def _add_override(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--override",
        action="store_true",
        help="with --resume: apply settings that differ from what the checkpoint trained "
        "with (hand edits of DIR/config.toml, flags); recorded in DIR/provenance.json",
    )


def _nothing_new_with_resume(args: argparse.Namespace) -> None:
    """``--out`` and ``--config`` start a new run; a resumed one stays in its directory with
    its saved config."""
    if args.out is not None:
        _usage(f"--out: not with --resume {args.resume} (a resumed run stays in its directory)")
    if args.config is not None:
        _usage(
            f"--config: not with --resume {args.resume} (a resumed run keeps its saved config; "
            "edit it and pass --override)"
        )


def _no_override_without_resume(args: argparse.Namespace) -> None:
    if args.override:
        _usage("--override applies to --resume DIR only")


def cmd_train(args: argparse.Namespace) -> int:
    from marl_ribppo.ppo.config import TrainConfig, load_train_toml, resolve
    from marl_ribppo.ppo.results import TrainingInterrupted
    from marl_ribppo.ppo.runs import default_run_dir, resumed_config, train_run
    from marl_ribppo.rundir import check_output_dir

    check_output_dir(args.out, "--out")
    if args.resume is not None:
        _nothing_new_with_resume(args)
        run_dir: Path = args.resume
        if not run_dir.is_dir():
            _usage(f"--resume: {run_dir} is not a run directory")
        given = {k: v for k, v in vars(args).items() if v is not None}
        changes = {k: given[k] for k in TrainConfig.__dataclass_fields__ if k in given}
        config, overrides = resumed_config(run_dir, changes, args.override)
    else:
        _no_override_without_resume(args)
        overrides = {}
        base = load_train_toml(args.config) if args.config is not None else {}
        config = resolve(args, base)
        run_dir = args.out or default_run_dir(config)
    try:
        outcome = train_run(config, run_dir, args.resume is not None, overrides=overrides)
    except TrainingInterrupted as exc:
        print(
            f"interrupted at step {exc.global_step}; checkpoint saved; resume with: "
            f"marl-ribppo train --resume {run_dir}"
        )
        return EXIT_INTERRUPTED
    print(
        f"done: {outcome.global_step} steps, {outcome.episodes} episodes, checkpoint in {run_dir}"
    )
    return 0


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a trained run and print metrics with 95%% intervals",
        description="Roll out the run's greedy (or, with --policy sample, sampled) policy; "
        "print a table and optionally write JSON.",
    )
    p.add_argument("run_dir", type=Path, help="run directory written by 'marl-ribppo train'")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--scenario", default=None, help="scenario (default: the one trained on)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the first episode; episode k uses seed+k"
    )
    p.add_argument(
        "--shield",
        choices=("on", "off"),
        default=None,
        help="shield and MPC gap constraint (default: as trained)",
    )
    p.add_argument(
        "--front-gap",
        choices=("on", "off"),
        default=None,
        help="the MPC's front-gap constraint alone (default: as --shield, or as trained)",
    )
    add_simulator_argument(p, "as trained, which is the scenario's unless train got --simulator")
    p.add_argument(
        "--policy",
        choices=("greedy", "sample"),
        default="greedy",
        help="greedy: the most likely allowed action; sample: a draw from the policy (the one "
        "PPO trains), seeded by each episode's seed",
    )
    p.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    p.add_argument("--gif", type=Path, default=None, help="record the first episode as a GIF")
    p.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import check_output_file

    _positive("--episodes", args.episodes)
    _non_negative("--seed", args.seed)
    check_output_file(args.json, "--json")
    check_output_file(args.gif, "--gif", ".gif")
    from marl_ribppo.ppo.evaluate import evaluate, format_report, write_json

    report = evaluate(
        args.run_dir,
        args.episodes,
        args.scenario,
        args.seed,
        args.shield,
        args.gif,
        args.front_gap,
        simulator=args.simulator,
        policy=args.policy,
    )
    print(format_report(report))
    if args.json is not None:
        write_json(report, args.json)
        print(f"wrote {args.json}")
    return 0


MAIN_BUDGET = 48_000
"""Steps of the main job: about 10 minutes of ribppo-s training on 2 CPU cores (24,000 steps
took 282 s here, docs/learner.md), plus the evaluation."""


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="the main job: train, evaluate and write a report",
        description="Train --algo (default ribppo-s) on --scenario (default normal), evaluate the "
        "result and write report.md, eval.json and curves.png into --out. The default budget "
        f"({MAIN_BUDGET} steps) takes about 10 minutes on 2 CPU cores.",
    )
    p.add_argument("--algo", default="ribppo-s")
    p.add_argument("--scenario", default="normal")
    p.add_argument("--total-steps", type=int, default=MAIN_BUDGET)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    p.add_argument(
        "--out", type=Path, default=Path("runs/main"), help="run directory (default: runs/main)"
    )
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    _positive("--total-steps", args.total_steps)
    _positive("--episodes", args.episodes)
    _non_negative("--seed", args.seed)
    from marl_ribppo.ppo.results import TrainingInterrupted
    from marl_ribppo.ppo.runs import main_job

    try:
        _, _, path = main_job(
            args.algo, args.scenario, args.total_steps, args.seed, args.episodes, args.out
        )
    except TrainingInterrupted as exc:
        print(
            f"interrupted at step {exc.global_step}; checkpoint saved; run the same command "
            "again to resume"
        )
        return EXIT_INTERRUPTED
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="marl-ribppo",
        description="Safe multi-agent highway driving: simulate scenarios, draw the risk field, "
        "inspect observations, benchmark.",
    )
    from marl_ribppo import __version__

    parser.add_argument("--version", action="version", version=f"marl-ribppo {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_simulate(sub)
    _add_scenarios(sub)
    _add_bench(sub)
    _add_plot(sub)
    _add_render_obs(sub)
    _add_train(sub)
    _add_evaluate(sub)
    _add_run(sub)
    _add_experiment(sub)
    _add_adversary(sub)
    # Other packages (the verifier) plug in their commands through the entry-point group
    # `marl_ribppo.commands`, in COMMANDS order, then by name (they import nothing heavy).
    order = {name: k for k, name in enumerate(COMMANDS)}
    for name in sorted(plugins(COMMAND_GROUP), key=lambda n: (order.get(n, len(order)), n)):
        plugin(COMMAND_GROUP, name)(sub)
    return parser


COMMAND_GROUP = "marl_ribppo.commands"
"""Entry-point group of sub-commands: NAME = "module:function adding NAME's parser"."""


def plugins(group: str) -> list[str]:
    """The names registered in entry-point ``group`` (the installed distributions')."""
    from importlib import metadata

    return sorted({ep.name for ep in metadata.entry_points(group=group)})


def plugin(group: str, name: str) -> Any:
    """The object entry point ``name`` of ``group`` refers to (loaded now); a `ConfigError`
    when no installed distribution provides it."""
    from importlib import metadata

    from marl_ribppo.config import ConfigError

    found = [ep for ep in metadata.entry_points(group=group) if ep.name == name]
    if not found:
        raise ConfigError(
            f"{name!r}: no installed package provides it (entry-point group {group}); "
            "reinstall marl-ribppo (pip install -e .)"
        )
    return found[0].load()


COMMANDS = (
    "simulate",
    "scenarios",
    "bench",
    "plot",
    "render-obs",
    "train",
    "evaluate",
    "run",
    "experiment",
    "adversary",
    "falsify",
    "replay",
    "matrix",
    "robust-train",
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version"):
        if not any(a in COMMANDS for a in argv):
            parser.error(f"unrecognized arguments: {' '.join(argv)} (give a COMMAND first)")
    args = parser.parse_args(argv)
    from marl_ribppo.config import ConfigError
    from marl_ribppo.ppo.checkpoint import CheckpointError
    from marl_ribppo.ppo.results import TrainingInterrupted

    try:
        return int(args.func(args))
    except (ConfigError, CheckpointError) as exc:
        print(f"marl-ribppo: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TrainingInterrupted as exc:  # a run inside a study or a round: checkpoint saved
        print(f"interrupted: {exc}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # met while writing: a full disk, a directory made read-only
        from marl_ribppo.rundir import os_error_line

        print(f"marl-ribppo: error: {os_error_line(exc)}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
