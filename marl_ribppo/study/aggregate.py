"""The aggregate of a study: ``results.json`` and ``results.md``.

``results.json`` maps scenario -> algorithm -> metric -> ``{"mean", "ci_low", "ci_high",
"seeds", "per_seed"}``: every metric of ``marl-ribppo evaluate`` (each run's mean over its
evaluation episodes) and ``wall_clock_s`` (training plus evaluation time of the run),
averaged over the seeds with a 95% Student-t interval, with the number of seeds and each
seed's value. The interval of a metric that cannot be negative (every one but the two
returns and the mean speed, which is negative for an ego that reverses) is cut at 0, and
that of a fraction (the collision rate, the time in risky areas, the collisions per 100
episodes over 100) at its ceiling (`metric_bounds`): with few seeds and one run far from
the others, the t interval of a collision count would otherwise reach below zero or above
every episode. Two more top-level keys: ``"failed"``
(the runs that raised, with the first line of their error) and ``"study"`` (the spec's
name, identity and budget). Scenario keys are the scenario names (the file stem for a TOML
path). The paper's own study (spec ``paper``) gets a last section in ``results.md``: its
results beside the paper's (`marl_ribppo.study.paper`).

``results.md`` also shows how each algorithm trained (`training_curves`): the raw return
and the collision rate of its training episodes in each tenth of the step budget, averaged
over its evaluated seeds, read from the runs' ``metrics.csv``. Where the last tenths still
climb, the budget ended before the curve flattened. These tables stay out of
``results.json``, whose schema is the evaluated metrics.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.study.spec import StudySpec

RESULTS_JSON = "results.json"
RESULTS_MD = "results.md"
TABLE_METRICS = (
    ("return_raw", "return (raw R_t)", ".2f"),
    ("mean_speed", "mean speed [m/s]", ".2f"),
    ("speed_var", "speed variance", ".2f"),
    ("collisions_per_100_episodes", "collisions / 100 episodes", ".1f"),
    ("risky_time_fraction", "time in risky areas", ".3f"),
    ("wall_clock_s", "wall clock [s]", ".0f"),
)


SIGNED_METRICS = frozenset({"return_raw", "return_train", "mean_speed"})
"""The metrics that can be negative; every other one's interval is cut at 0."""

UPPER_BOUNDS = {
    "collision_rate": 1.0,
    "risky_time_fraction": 1.0,
    "collisions_per_100_episodes": 100.0,
}
"""The metrics with a ceiling: a fraction of episodes or of time, and that fraction per 100."""


def metric_bounds(metric: str) -> tuple[float, float]:
    """The values ``metric``'s mean over seeds can take, where its interval is cut."""
    from marl_ribppo.intervals import NONNEGATIVE, UNBOUNDED

    if metric in SIGNED_METRICS:
        return UNBOUNDED
    return (NONNEGATIVE[0], UPPER_BOUNDS.get(metric, NONNEGATIVE[1]))


def _across_seeds(per_seed: dict[int, float], bounds: tuple[float, float]) -> dict[str, Any]:
    from marl_ribppo.intervals import mean_interval

    values = np.array(list(per_seed.values()), dtype=np.float64)
    out: dict[str, Any] = mean_interval(values, bounds=bounds)
    out["seeds"] = len(per_seed)
    out["per_seed"] = {str(k): float(v) for k, v in sorted(per_seed.items())}
    return out


def collect(spec: StudySpec, out: Path) -> dict[str, Any]:
    """The results dict of the runs finished so far (module docstring)."""
    from marl_ribppo.ppo.evaluate import METRICS

    per: dict[str, dict[str, dict[str, dict[int, float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(dict))
    )
    failed = []
    for run in spec.runs():
        run_dir = out / run.relative_dir
        error = run_dir / "error.txt"
        if error.is_file():
            lines = [ln for ln in error.read_text(encoding="utf-8").splitlines() if ln.strip()]
            failed.append({"run": run.name, "error": lines[-1] if lines else "unknown error"})
            continue
        path = run_dir / "eval.json"
        if not path.is_file():
            continue
        report = json.loads(path.read_text(encoding="utf-8"))
        cell = per[Path(run.scenario).stem][run.algo]
        for metric in METRICS:
            cell[metric][run.seed] = float(report[metric]["mean"])
        timing = run_dir / "timing.json"
        if timing.is_file():
            t = json.loads(timing.read_text(encoding="utf-8"))
            cell["wall_clock_s"][run.seed] = float(t.get("train_seconds", 0.0)) + float(
                t.get("eval_seconds", 0.0)
            )
    results: dict[str, Any] = {
        scenario: {
            algo: {
                metric: _across_seeds(values, metric_bounds(metric))
                for metric, values in metrics.items()
            }
            for algo, metrics in algos.items()
        }
        for scenario, algos in per.items()
    }
    results["failed"] = failed
    results["study"] = {
        "name": spec.name,
        "identity": spec.identity(),
        "total_steps": spec.total_steps,
        "eval_episodes": spec.eval_episodes,
        "eval_seed": spec.eval_seed,
        "eval_policy": spec.eval_policy,
        "runs": len(spec.runs()),
    }
    return results


TRAINING_CURVES = (
    ("charts/episodic_return_raw", "raw return R_t", ".2f"),
    ("safety/collision", "collision rate", ".3f"),
)
"""(metrics.csv key, label, format) of the training tables in ``results.md``."""


def training_curves(
    spec: StudySpec, out: Path, parts: int = 10
) -> dict[str, dict[str, dict[str, Any]]]:
    """scenario -> algorithm -> ``{"seeds": n, key: [mean of part 1, ..., part parts]}``.

    Each value is, for one of `TRAINING_CURVES`' keys, the mean over the algorithm's
    evaluated seeds of each seed's mean over the training episodes that ended in that part
    of ``[0, total_steps]`` (NaN where no seed has one). Runs without ``eval.json`` or
    ``metrics.csv``, or whose ``metrics.csv`` holds no row, are left out.
    """
    from marl_ribppo.ppo.plots import across_seeds, binned, read_metrics

    edges = np.linspace(0.0, float(spec.total_steps), parts + 1)
    per: dict[str, dict[str, list[dict[str, np.ndarray]]]] = defaultdict(lambda: defaultdict(list))
    for run in spec.runs():
        run_dir = out / run.relative_dir
        if not (run_dir / "eval.json").is_file() or not (run_dir / "metrics.csv").is_file():
            continue
        series = read_metrics(run_dir)
        if not series:
            continue
        per[Path(run.scenario).stem][run.algo].append(
            {key: binned(*series[key], edges) for key, _, _ in TRAINING_CURVES if key in series}
        )
    curves: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario, algos in per.items():
        for algo, runs in algos.items():
            cell: dict[str, Any] = {"seeds": len(runs)}
            for key, _, _ in TRAINING_CURVES:
                rows = np.array([r[key] for r in runs if key in r])
                # a part no seed reached is NaN, as intended
                mean = across_seeds(rows)["mean"] if rows.size else np.full(parts, np.nan)
                cell[key] = [float(v) for v in mean]
            curves.setdefault(scenario, {})[algo] = cell
    return curves


def format_training(curves: dict[str, dict[str, dict[str, Any]]], total_steps: int) -> str:
    """Markdown: `training_curves` as one table per scenario and quantity."""
    lines: list[str] = []
    for scenario, algos in curves.items():
        parts = len(next(iter(algos.values()))[TRAINING_CURVES[0][0]])
        ends = [f"to {round(total_steps * (i + 1) / parts):,}" for i in range(parts)]
        for key, label, fmt in TRAINING_CURVES:
            lines += [
                f"## Training on {scenario}: {label} by tenth of the budget",
                "",
                "Mean over the evaluated seeds of each seed's training episodes that ended in "
                "each part of the budget (steps).",
                "",
                "| algorithm | seeds | " + " | ".join(ends) + " |",
                "|---" * (parts + 2) + "|",
            ]
            for algo, cell in algos.items():
                cells = ["-" if np.isnan(v) else f"{v:{fmt}}" for v in cell[key]]
                lines.append(f"| {algo} | {cell['seeds']} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def format_results(results: dict[str, Any]) -> str:
    """Markdown tables, one per scenario: mean [95% interval] over seeds."""
    study = results["study"]
    lines = [
        f"# Study {study['name']}",
        "",
        f"{study['runs']} runs, {study['total_steps']} training steps each, evaluated on "
        f"{study['eval_episodes']} episodes from seed {study['eval_seed']} "
        f"({study.get('eval_policy', 'greedy')} policy); mean over seeds "
        "with its 95% interval.",
        "",
    ]
    for scenario, algos in results.items():
        if scenario in ("failed", "study"):
            continue
        lines += [f"## {scenario}", ""]
        lines.append("| algorithm | seeds | " + " | ".join(t for _, t, _ in TABLE_METRICS) + " |")
        lines.append("|---" * (len(TABLE_METRICS) + 2) + "|")
        for algo, metrics in algos.items():
            seeds = metrics["return_raw"]["seeds"]
            cells = []
            for key, _, fmt in TABLE_METRICS:
                m = metrics.get(key)
                if m is None:
                    cells.append("-")
                else:
                    cells.append(f"{m['mean']:{fmt}} [{m['ci_low']:{fmt}}, {m['ci_high']:{fmt}}]")
            lines.append(f"| {algo} | {seeds} | " + " | ".join(cells) + " |")
        lines.append("")
    if results["failed"]:
        lines += ["## Failed runs", ""]
        lines += [f"- `{f['run']}`: {f['error']}" for f in results["failed"]]
        lines.append("")
    return "\n".join(lines)


def write_results(spec: StudySpec, out: Path) -> Path:
    """``results.json`` and ``results.md`` of the runs finished so far; the JSON's path."""
    results = collect(spec, out)
    from marl_ribppo.rundir import write_json_atomically

    path = write_json_atomically(out / RESULTS_JSON, results, indent=2)
    text = format_results(results)
    curves = training_curves(spec, out)
    if curves:
        text += "\n" + format_training(curves, spec.total_steps)
    if spec.name == "paper":
        from marl_ribppo.study.paper import compare_with_paper

        text += "\n" + compare_with_paper(results)
    (out / RESULTS_MD).write_text(text, encoding="utf-8")
    return path
