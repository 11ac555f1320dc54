"""``report.md`` of a run: the config, the evaluation table and the training curves."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from marl_ribppo.ppo.config import load_run_config
from marl_ribppo.ppo.evaluate import METRICS


def write_report(run_dir: Path, report: dict[str, Any]) -> Path:
    from marl_ribppo.ppo.plots import plot_curves

    config = load_run_config(run_dir)
    curves = plot_curves([run_dir], run_dir / "curves.png")
    lines = [
        f"# {config.algo} on {config.scenario}",
        "",
        f"Trained for {config.total_steps} environment steps with seed {config.seed} "
        f"({config.num_envs} environments, rollouts of {config.num_steps} steps); "
        f"evaluated on {report['episodes']} episodes from seed {report['seed']} with the greedy policy.",
        "",
        "| metric | mean | 95% CI |",
        "|---|---|---|",
    ]
    for key in METRICS:
        m = report[key]
        lines.append(f"| {key} | {m['mean']:.3f} | [{m['ci_low']:.3f}, {m['ci_high']:.3f}] |")
    lines += [
        "",
        "Training curves (episode return, mean speed, collision rate):",
        "",
        f"![training curves]({curves.name})",
        "",
        "Configuration (`config.toml`):",
        "",
        "```toml",
        (run_dir / "config.toml").read_text().strip(),
        "```",
        "",
    ]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
