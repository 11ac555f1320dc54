"""Command-line entry points: ``falsify``, ``replay`` and the falsification benchmark.

`add_falsify_parser` and `add_replay_parser` add the sub-commands to an ``argparse``
sub-parser collection (``marl-ribppo`` wires them); each sets ``func``, which takes the
parsed Namespace and returns the exit code. ``python -m verification`` runs the same two
commands on their own (`main`).

Exit codes: 0 success (``replay``: the trace hash matches), 1 ``replay``: the hash differs,
2 bad input (one ``error:`` line on stderr: an unknown family, sampler or spec with the
nearest valid name, a budget below 1, a malformed or tampered replay file).

`bench_falsify` measures evaluations per second with 1 and 2 workers and the evaluations
each sampler needs to its first counterexample against the weakened stack, per family; it
returns a JSON-ready dict that `format_falsify_table` prints.
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from marl_ribppo.config import ConfigError, config_from_flags, read_toml
from marl_ribppo.exit_codes import EXIT_INTERRUPTED, EXIT_USAGE
from verification.specs import SPECS


def _error(message: str) -> int:
    print(f"marl-ribppo: error: {message}", file=sys.stderr)
    return EXIT_USAGE


PLURALS = {"family": "families"}


def _one_line_errors(command: Callable[[argparse.Namespace], int]) -> Callable[..., int]:
    """A command whose bad input (or corrupt --ego run) is one error line and exit code 2,
    whichever parser hosts it."""

    @functools.wraps(command)
    def run(args: argparse.Namespace) -> int:
        from marl_ribppo.ppo.checkpoint import CheckpointError

        try:
            return command(args)
        except (ConfigError, CheckpointError) as exc:
            return _error(str(exc))

    return run


def add_falsify_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``falsify`` sub-command (a falsification campaign)."""
    from marl_ribppo.config import add_config_flags
    from verification.campaign import CampaignConfig
    from verification.families import FAMILIES
    from verification.samplers import SAMPLERS

    p: argparse.ArgumentParser = subparsers.add_parser(
        "falsify",
        help="search adversarial HDV manoeuvres that falsify the ego's safety stack",
        description="Run a falsification campaign into --out DIR: evaluations.jsonl (every "
        "evaluation, appended as it goes), counterexamples/*.json (self-contained replays, "
        "shrunk), report.md with plots. Running it again with the same flags and DIR resumes.",
    )
    # One flag per CampaignConfig field (its doc, default and bounds); the mappings come
    # from the repeatable NAME=VALUE flags below, the simulator from the shared flag.
    add_config_flags(
        p,
        CampaignConfig,
        skip=("simulator",),
        required=("family", "out"),
        more_help={
            "family": ", ".join([*FAMILIES, "adversary"]),
            "sampler": ", ".join(SAMPLERS),
            "spec": ", ".join(SPECS),
            "shield": "on, the shield and the MPC's front-gap constraint; off, neither",
            "address": "ray start --head prints it",
        },
    )
    p.add_argument(
        "--family-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a parameter of --family free (slots, steps, gap_behind, gap_ahead, min_gap, "
        "duration); repeatable",
    )
    p.add_argument(
        "--sampler-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a parameter of the sampler (cem: population, elite_fraction, smoothing, "
        "init_std, min_std; bayes: initial, candidates, local_scale, xi; cvxpy: accel_min, "
        "accel_max, jerk_max, plausibility, min_plausibility, softmin, tolerance, "
        "max_iterations); repeatable",
    )
    _add_simulator(
        p,
        "as the scenario says; on numpy, every counterexample is re-run on highway-env "
        "after the search",
    )
    p.set_defaults(func=cmd_falsify)
    return p


def _add_simulator(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    from marl_ribppo.cli import add_simulator_argument

    add_simulator_argument(parser, default)


def add_replay_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``replay`` sub-command (reproduce a counterexample file)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "replay",
        help="replay a counterexample file and check its trace hash",
        description="Re-run a counterexample written by 'falsify'; exit 0 when the trace "
        "hash matches the recorded one, 1 when it differs.",
    )
    p.add_argument("file", type=Path, help="counterexample JSON file")
    p.add_argument("--gif", type=Path, default=None, help="record the episode as a GIF")
    p.add_argument(
        "--check-spec",
        action="store_true",
        help="judge the replayed episode by its spec instead: exit 0 when the spec holds "
        "(the counterexample no longer fails; the trace hash may differ), 1 when it fails",
    )
    p.set_defaults(func=cmd_replay)
    return p


def add_matrix_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``matrix`` sub-command (every ego against every opponent)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "matrix",
        help="evaluate egos against opponents: ego-at-fault and collision rates with intervals",
        description="Every ego (greedy or a run directory) against every opponent (idm, a "
        "manoeuvre family drawing its parameters per episode, or adversary:DIR in its own "
        "scene), shield on. Prints tables; --json writes {cells: {EGO: {OPPONENT: {...}}}}, "
        "--out a heatmap of the ego-at-fault rate.",
    )
    p.add_argument("--egos", nargs="+", default=None, help="greedy and / or run directories")
    p.add_argument(
        "--opponents",
        default=None,
        help="comma-separated: idm, a family, adversary:DIR, scenario:FILE (default: idm and "
        "every family "
        "not held out: " + ",".join(default_opponents()) + ")",
    )
    from marl_ribppo.config import add_config_flags
    from verification.matrix import MatrixConfig

    add_config_flags(p, MatrixConfig)
    p.add_argument("--json", type=Path, default=None, help="also write the matrix as JSON")
    p.add_argument("--out", type=Path, default=None, help="also draw the heatmap (PNG)")
    p.add_argument(
        "--from-json",
        type=Path,
        default=None,
        metavar="FILE",
        help="print and draw a matrix written by --json instead of running one",
    )
    _add_simulator(p, "as each opponent's scene says")
    p.set_defaults(func=cmd_matrix)
    return p


@_one_line_errors
def cmd_matrix(args: argparse.Namespace) -> int:
    from marl_ribppo.rundir import FIGURE_SUFFIXES, check_output_file, check_outputs_apart
    from verification.matrix import (
        MatrixConfig,
        format_matrix,
        matrix_inputs,
        plot_matrix,
        read_json,
        run_matrix,
        write_json,
    )

    settings = config_from_flags(args, MatrixConfig, "matrix")
    check_output_file(args.json, "--json")
    text = ",".join(default_opponents()) if args.opponents is None else args.opponents
    opponents = [o.strip() for o in text.split(",") if o.strip()]
    if not opponents:
        raise ConfigError(
            f"--opponents: give one or more, comma-separated (idm, a family, adversary:DIR, "
            "scenario:FILE), "
            f"got {args.opponents!r}"
        )
    _no_repeats("--opponents", opponents)
    if args.egos is not None:
        _no_repeats("--egos", args.egos)
    check_outputs_apart(
        [("--json", args.json), ("--out", args.out)],
        matrix_inputs(args.egos, opponents, args.from_json),
    )
    check_output_file(args.out, "--out", FIGURE_SUFFIXES)  # after: an overlap says more
    if args.from_json is not None:
        if args.egos is not None or args.simulator is not None:
            raise ConfigError(
                "--from-json draws a saved matrix: give it without --egos and --simulator"
            )
        matrix = read_json(args.from_json)
    else:
        if args.egos is None:
            raise ConfigError("--egos: give one or more egos (greedy or run directories)")
        matrix = run_matrix(
            args.egos,
            opponents,
            settings.episodes,
            settings.seed,
            settings.workers,
            args.simulator,
        )
    print(format_matrix(matrix))
    if args.json is not None:
        write_json(matrix, args.json)
        print(f"wrote {args.json}")
    if args.out is not None:
        print(f"wrote {plot_matrix(matrix, args.out)}")
    return 0


def add_robust_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``robust-train`` sub-command."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "robust-train",
        help="train the ego against a growing population of opponents, round by round",
        description="K rounds into --out DIR: the ego trains on a mixture of IDM traffic, the "
        "scripted families, earlier rounds' adversaries and counterexample scenes; then a new "
        "adversary trains against it and a falsification campaign tests it. Run it again to "
        "resume. Exits 1 when a round failed.",
    )
    from marl_ribppo.config import add_config_flags
    from verification.robust import RobustConfig

    # One flag per RobustConfig field; tables (mixture, train, ...) come from --config.
    add_config_flags(p, RobustConfig, skip=("simulator",))
    p.add_argument("--config", type=Path, default=None, help="TOML of RobustConfig values")
    p.add_argument("--out", type=Path, required=True, help="robust-training directory")
    _add_simulator(p, "as the scenarios say; for every round's training, campaign and evaluation")
    p.set_defaults(func=cmd_robust)
    return p


@_one_line_errors
def cmd_robust(args: argparse.Namespace) -> int:

    from verification.robust import RobustConfig, robust_train

    data: dict[str, Any] = {}
    if args.config is not None:
        data = read_toml(args.config, "--config")
    extra = {} if args.simulator is None else {"simulator": args.simulator}
    config = config_from_flags(args, RobustConfig, "robust", base=data, extra=extra)
    try:
        result = robust_train(config, args.out)
    except ConfigError:
        raise
    except Exception as exc:  # a round that crashed: a negative verdict, resumable
        import traceback

        (args.out / "error.txt").write_text(traceback.format_exc(), encoding="utf-8")
        print(
            f"marl-ribppo: robust-train failed: {type(exc).__name__}: {exc} (traceback in "
            f"{args.out / 'error.txt'}; run the same command to resume)",
            file=sys.stderr,
        )
        return 1
    print(
        f"robust-train: {result.rounds_done}/{config.rounds} rounds done; latest ego {result.ego}"
    )
    return 0


def _choice(kind: str, value: str, valid: Sequence[str]) -> None:
    if value not in valid:
        from marl_ribppo.config import nearest_key

        plural = PLURALS.get(kind, f"{kind}s")
        hint = nearest_key(value, list(valid)).replace("valid keys", f"valid {plural}")
        raise ConfigError(f"unknown {kind} {value!r}{hint}")


def config_from_args(args: argparse.Namespace) -> Any:
    """The `CampaignConfig` of ``falsify``'s flags: `config_from_flags` (the dataclass's
    defaults and bounds), names checked first with the nearest name on a typo."""
    from marl_ribppo.rundir import check_output_dir
    from verification.campaign import CampaignConfig
    from verification.families import family_names
    from verification.samplers import SAMPLERS

    _choice("family", args.family, family_names())
    if args.sampler is not None:
        _choice("sampler", args.sampler, list(SAMPLERS))
    if args.spec is not None:
        _choice("spec", args.spec, list(SPECS))
    check_output_dir(Path(args.out), "--out")
    extra: dict[str, Any] = {
        "out": str(args.out),
        "sampler_params": parse_assignments(args.sampler_param, "--sampler-param"),
        "family_params": parse_assignments(getattr(args, "family_param", []), "--family-param"),
        "simulator": getattr(args, "simulator", None),
    }
    if args.adversary:  # resolved, so that its counterexample files replay from any directory
        extra["adversary"] = str(Path(args.adversary).resolve())
    return config_from_flags(args, CampaignConfig, "campaign", extra=extra)


def parse_assignments(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``NAME=VALUE`` flags as a dict; each value is read as a TOML value (a number, true or
    false, or a quoted string; a bare word is taken as a string)."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name or not text.strip():
            raise ConfigError(f"{flag}: expected NAME=VALUE, got {item!r}")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[name] = value
    return out


@_one_line_errors
def cmd_falsify(args: argparse.Namespace) -> int:
    """``falsify``: run or resume a campaign; prints its outcome."""
    from verification.campaign import run_campaign

    config = config_from_args(args)
    result = run_campaign(config)
    rate = result.failure_rate
    print(
        f"falsify {config.family}/{config.sampler}: {result.evaluations} evaluations, "
        f"{result.failures} failing, first at {result.first_failure}, lowest robustness "
        f"{result.min_robustness:.4f}"
    )
    if rate is not None:
        print(
            f"failure rate {rate['mean']:.4f} [{rate['ci_low']:.4f}, {rate['ci_high']:.4f}] ({rate['method']})"
        )
    print(f"own breaks of the RSS invariant per 1,000 steps {result.own_breaks_per_1000_steps:.2f}")
    for path in result.counterexamples:
        print(f"counterexample {path}")
    if result.highway_rerun is not None:
        from verification.campaign import HIGHWAY_RERUN_FILE, rerun_line

        print(f"{rerun_line(result.highway_rerun)}; see {config.out}/{HIGHWAY_RERUN_FILE}")
    if result.report is not None:
        print(f"wrote {result.report}")
    return 0


@_one_line_errors
def cmd_replay(args: argparse.Namespace) -> int:
    """``replay``: 0 when the trace hash matches, 1 when it differs, 2 for a bad file."""
    from marl_ribppo.rundir import check_output_file
    from verification.replay import replay_counterexample

    check_output_file(args.gif, "--gif", ".gif")
    result = replay_counterexample(args.file, args.gif)
    verdict = "matches" if result.matches else "DIFFERS"
    print(
        f"replay {args.file}: trace hash {verdict} ({result.trace_hash[:16]} vs recorded "
        f"{result.expected_hash[:16]}), robustness {result.robustness:.4f} (recorded "
        f"{result.recorded_robustness:.4f})"
        + ("" if result.simulator == "highway" else f", on the {result.simulator} simulator")
    )
    if args.gif is not None:
        print(f"wrote {args.gif}")
    if args.check_spec:
        holds = result.robustness >= 0.0
        print(f"spec {'holds' if holds else 'FAILS'} on the replayed episode")
        return 0 if holds else 1
    return 0 if result.matches else 1


# --------------------------------------------------------------------------- benchmark

BENCH_FAMILY = "tailgate"
BENCH_SPEC = "no_collision"
"""The benchmark's problem: a tailgater behind the unshielded greedy ego. Collisions need a
short following distance and a high gain together (about 2% of the box)."""


def bench_samplers() -> tuple[str, ...]:
    """The samplers ``bench falsify`` compares by default: every registered one."""
    from verification.samplers import SAMPLERS

    return SAMPLERS.names()


def bench_families() -> tuple[str, ...]:
    """The families ``bench falsify`` measures by default: every one not held out
    (`verification.families.pool_families`)."""
    from verification.families import pool_families

    return pool_families()


def _no_repeats(flag: str, names: Sequence[str]) -> None:
    """A matrix row or column named twice would be measured twice and shown once."""
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ConfigError(f"{flag}: {name!r} is given twice; name each once")
        seen.add(name)


def default_opponents() -> tuple[str, ...]:
    """The matrix's default opponents: ``idm`` and every family not held out."""
    from verification.families import pool_families
    from verification.matrix import IDM

    return (IDM, *pool_families())


def parse_families(text: str | None) -> tuple[str, ...]:
    """``--families``: comma-separated family ids, or ``all`` (None: `bench_families`); an
    unknown id is a `ConfigError` naming the nearest one."""
    from verification.families import FAMILIES

    if text is None or text.strip() == "all":
        return bench_families()
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ConfigError("--families: give one or more families (comma-separated) or 'all'")
    for name in names:
        _choice("family", name, list(FAMILIES))
    return names


def bench_target(args: argparse.Namespace) -> dict[str, Any]:
    """``marl-ribppo bench falsify`` (entry point ``marl_ribppo.bench``): measure, print and
    return the table (``--families`` as `parse_families` reads it)."""
    table = bench_falsify(families=parse_families(args.families))
    print(format_falsify_table(table))
    return table


def bench_falsify(
    family: str = BENCH_FAMILY,
    spec: str = BENCH_SPEC,
    samplers: Sequence[str] | None = None,
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    budget: int = 300,
    throughput_evaluations: int = 40,
    scenario: str | None = None,
    shield: str = "off",
    spec_params: dict[str, Any] | None = None,
    families: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Falsification benchmark against the weakened stack (``shield off``).

    Throughput: evaluations per second of ``throughput_evaluations`` random points with 1
    and with 2 workers (same points, measured one after the other in this process), on the
    first family, on highway-env (and on Ray where installed) and on the numpy simulator
    (its campaigns batch each worker's evaluations); 0 skips it.
    Search: for each family (``families``, default ``(family,)``), sampler and seed, the
    evaluations up to and including the first counterexample (``budget`` + 1 when none is
    found, counted as a censored run); each sampler only on the families it can search
    (`Sampler.refusal`: ``cvxpy`` on the longitudinal ones). ``samplers`` defaults to every
    registered sampler.
    ``table["samplers"]`` holds the first family's rows, ``table["by_family"]`` every
    family's.
    """
    from verification.campaign import CampaignConfig, run_campaign
    from verification.families import get_family
    from verification.samplers import sampler_class

    samplers = bench_samplers() if samplers is None else tuple(samplers)
    for name in samplers:
        sampler_class(name)  # an unknown name: one error naming the nearest
    names = tuple(families) if families is not None else (family,)
    if not names:
        raise ConfigError("bench_falsify: give at least one family")
    if scenario is not None and len(names) > 1:
        raise ConfigError("bench_falsify: a scenario goes with one family, not several")
    tmp = Path(tempfile.mkdtemp(prefix="bench_falsify_"))
    table: dict[str, Any] = {
        "family": names[0],
        "families": list(names),
        "spec": spec,
        "shield": shield,
        "spec_params": dict(spec_params or {}),
        "budget": budget,
        "seeds": list(seeds),
        "scenario": scenario,
    }
    try:
        table["evaluations_per_second"] = None
        table["ray_evaluations_per_second"] = None
        table["numpy_evaluations_per_second"] = None
        if throughput_evaluations > 0:
            for simulator in ("highway", "numpy"):
                throughput = {}
                for workers in (1, 2):
                    config = CampaignConfig(
                        family=names[0],
                        sampler="random",
                        budget=throughput_evaluations,
                        seed=0,
                        out=str(tmp / f"throughput_{simulator}_{workers}"),
                        scenario=scenario,
                        spec=spec,
                        shield=shield,
                        workers=workers,
                        max_counterexamples=0,
                        spec_params=dict(spec_params or {}),
                        simulator=simulator,
                    )
                    start = time.perf_counter()
                    outcome = run_campaign(config, log=None)
                    elapsed = time.perf_counter() - start
                    throughput[str(workers)] = outcome.new_evaluations / elapsed
                    if simulator == "highway" and workers == 2:
                        table["ray_evaluations_per_second"] = _ray_throughput(config, tmp)
                key = (
                    "evaluations_per_second"
                    if simulator == "highway"
                    else "numpy_evaluations_per_second"
                )
                table[key] = throughput
        by_family: dict[str, dict[str, Any]] = {}
        for fam in names:
            rows = {}
            box = get_family(fam)
            for name in samplers:
                if sampler_class(name).refusal(box) is not None:
                    continue  # e.g. cvxpy on a family without a longitudinal adversary
                counts: list[int] = []
                found = 0
                for seed in seeds:
                    config = CampaignConfig(
                        family=fam,
                        sampler=name,
                        budget=budget,
                        seed=seed,
                        out=str(tmp / f"{fam}_{name}_{seed}"),
                        scenario=scenario,
                        spec=spec,
                        shield=shield,
                        workers=1,
                        max_counterexamples=0,
                        spec_params=dict(spec_params or {}),
                    )
                    count = first_counterexample(config)
                    counts.append(count)
                    found += int(count <= budget)
                rows[name] = {
                    "evaluations_to_first": counts,
                    "mean": sum(counts) / len(counts),
                    "found": found,
                }
            by_family[fam] = rows
        table["by_family"] = by_family
        table["samplers"] = by_family[names[0]]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return table


def _ray_throughput(config: Any, tmp: Path) -> dict[str, float] | None:
    """Evaluations per second of ``config``'s campaign as Ray tasks on 1 and 2 workers, on
    a local instance of 2 CPUs started (and its workers warmed up) before the clock runs;
    None without Ray."""
    import dataclasses
    import importlib.util

    from marl_ribppo.remote import connect_ray
    from verification.campaign import run_campaign

    if importlib.util.find_spec("ray") is None:
        return None
    ray, started = connect_ray(2)
    try:
        warm = dataclasses.replace(config, budget=4, workers=2, backend="ray", out=str(tmp / "rw"))
        run_campaign(warm, log=None)
        rates = {}
        for workers in (1, 2):
            timed = dataclasses.replace(
                config, workers=workers, backend="ray", out=str(tmp / f"ray_{workers}")
            )
            start = time.perf_counter()
            outcome = run_campaign(timed, log=None)
            rates[str(workers)] = outcome.new_evaluations / (time.perf_counter() - start)
        return rates
    finally:
        if started:
            ray.shutdown()


def first_counterexample(config: Any) -> int:
    """Evaluations up to and including the first failing one (budget + 1 when none)."""
    from verification.campaign import Campaign, WorkerPool

    camp = Campaign(config, None)
    sampler = camp.make_sampler()
    pool = WorkerPool(1, "process")
    done = 0
    try:
        while done < config.budget:
            proposals = sampler.ask(1)
            if not proposals:
                break
            (evaluation,) = [e for _, e in pool.run([camp.request(proposals[0])])]
            done += 1
            if evaluation.failed:
                return done
            from verification.samplers import Outcome

            sampler.tell(proposals, [Outcome(evaluation.robustness, evaluation.feedback)])
    finally:
        sampler.close()
        pool.close()
    return config.budget + 1


def _ray_line(ray: dict[str, float] | None) -> str:
    if not ray:
        return "evaluations per second on Ray: Ray not installed (pip install 'marl-ribppo[ray]')"
    return (
        f"evaluations per second on Ray (local, 2 CPUs, warmed up): 1 worker {ray['1']:.2f}, "
        f"2 workers {ray['2']:.2f} (x{ray['2'] / ray['1']:.2f})"
    )


def _ratio(base: float | None, mean: float) -> str:
    return f"{base / mean:.1f}x" if base and mean else "-"


def _sampler_rows(rows: dict[str, Any], budget: int) -> list[str]:
    """One line per sampler: evaluations to the first counterexample per seed, the mean and
    random's mean over it."""
    lines = [
        f"{'sampler':<12} {'to first counterexample (per seed)':<38} {'mean':>8} {'vs random':>10}"
    ]
    base = rows.get("random", {}).get("mean")
    for name, row in rows.items():
        per_seed = ", ".join(
            str(c) if c <= budget else f">{budget}" for c in row["evaluations_to_first"]
        )
        lines.append(
            f"{name:<12} {per_seed:<38} {row['mean']:>8.1f} {_ratio(base, row['mean']):>10}"
        )
    return lines


def _summary(by_family: dict[str, dict[str, Any]]) -> list[str]:
    """Mean evaluations to the first counterexample, sampler by family, and the best
    sampler's ratio to random per family."""
    families = list(by_family)
    samplers: list[str] = []
    for rows in by_family.values():
        samplers += [n for n in rows if n not in samplers]
    width = max(16, *(len(f) + 2 for f in families))
    lines = [
        "mean evaluations to the first counterexample (vs random):",
        f"{'sampler':<12}" + "".join(f"{f:>{width}}" for f in families),
    ]
    for name in samplers:
        cells = []
        for fam in families:
            rows = by_family[fam]
            if name not in rows:
                cells.append(f"{'-':>{width}}")
                continue
            mean = rows[name]["mean"]
            ratio = _ratio(rows.get("random", {}).get("mean"), mean)
            cells.append(f"{f'{mean:.1f} ({ratio})':>{width}}")
        lines.append(f"{name:<12}" + "".join(cells))
    best = []
    for fam in families:
        rows = by_family[fam]
        others = {n: r["mean"] for n, r in rows.items() if n != "random"}
        base = rows.get("random", {}).get("mean")
        if not others or not base:
            best.append(f"{'-':>{width}}")
            continue
        name = min(others, key=lambda n: others[n])
        best.append(f"{f'{name} {_ratio(base, others[name])}':>{width}}")
    lines.append(f"{'best':<12}" + "".join(best))
    return lines


def format_falsify_table(table: dict[str, Any]) -> str:
    """The benchmark as text: throughput, then evaluations to the first counterexample per
    family (and, for several families, a sampler-by-family summary)."""
    by_family = table.get("by_family") or {table["family"]: table["samplers"]}
    families = list(by_family)
    what = f"family {families[0]}" if len(families) == 1 else f"families {', '.join(families)}"
    lines = [
        f"falsification benchmark: {what}, spec {table['spec']}, shield {table['shield']}, "
        f"budget {table['budget']}, seeds {table['seeds']}"
    ]
    eps = table.get("evaluations_per_second")
    if eps:
        where = "" if len(families) == 1 else f" (family {families[0]})"
        lines += [
            f"evaluations per second{where}: 1 worker {eps['1']:.2f}, 2 workers "
            f"{eps['2']:.2f} (x{eps['2'] / eps['1']:.2f})",
            _ray_line(table.get("ray_evaluations_per_second")),
        ]
        fast = table.get("numpy_evaluations_per_second")
        if fast:
            lines.append(
                f"evaluations per second on the numpy simulator (batched): 1 worker "
                f"{fast['1']:.2f}, 2 workers {fast['2']:.2f} (x{fast['2'] / eps['2']:.2f} "
                "highway-env's with 2 workers)"
            )
    for fam in families:
        if len(families) > 1:
            lines.append(f"family {fam}:")
        lines += _sampler_rows(by_family[fam], table["budget"])
    if len(families) > 1:
        lines += _summary(by_family)
    lines.append(
        "(a run that finds nothing counts as budget + 1; 'vs random': random's mean / this mean)"
    )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    from marl_ribppo.cli import Parser

    parser = Parser(
        prog="python -m verification",
        description="Falsification campaigns against the ego's safety stack, and their replays.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_falsify_parser(sub)
    add_replay_parser(sub)
    bench = sub.add_parser("bench", help="the falsification benchmark (prints a table)")
    bench.add_argument("--budget", type=int, default=300)
    bench.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default: 5)")
    bench.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    bench.add_argument(
        "--families",
        default=None,
        metavar="F1,F2",
        help="families to measure, comma-separated, or 'all' (default: all)",
    )
    bench.set_defaults(func=cmd_bench)
    return parser


def cmd_bench(args: argparse.Namespace) -> int:
    if args.budget < 1 or args.seeds < 1:
        return _error("--budget and --seeds must be >= 1")
    table = bench_falsify(
        seeds=tuple(range(args.seeds)),
        budget=args.budget,
        families=parse_families(args.families),
    )
    print(format_falsify_table(table))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(table, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from marl_ribppo.ppo.checkpoint import CheckpointError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, CheckpointError) as exc:  # bad input, or a corrupt --ego run
        return _error(str(exc))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # met while writing: a full disk, a directory made read-only
        from marl_ribppo.rundir import os_error_line

        return _error(os_error_line(exc))
