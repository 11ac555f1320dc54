"""Training curves of several runs (the paper's Fig. 8 panels), mean and spread over seeds."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

PANELS = (
    ("charts/episodic_return_raw", "episode return (raw R_t)"),
    ("charts/mean_speed", "mean speed [m/s]"),
    ("safety/collision", "collision rate"),
)


def read_metrics(run_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``key -> (steps, values)`` from a run's ``metrics.csv``; empty when it holds no row
    yet (an empty or header-only file, as a run killed before its first flush leaves).

    A last line cut off mid-write is left out, and so is the header; rows written without
    one (by an older logger resuming an empty file) read as rows.
    """
    from marl_ribppo.config import ConfigError
    from marl_ribppo.ppo.logging import HEADER, complete_lines

    path = run_dir / "metrics.csv"
    if not path.is_file():
        raise ConfigError(f"{run_dir}: no metrics.csv (is it a run directory?)")
    rows: dict[str, list[tuple[float, float]]] = defaultdict(list)
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(complete_lines(handle))
        for row in reader:
            if not row or (reader.line_num == 1 and tuple(row) == HEADER):
                continue
            try:
                step, key, value = row
                rows[key].append((float(step), float(value)))
            except ValueError:
                raise ConfigError(
                    f"{path}:{reader.line_num}: malformed row {','.join(row)!r} "
                    f"(expected {','.join(HEADER)})"
                ) from None
    return {k: (np.array([s for s, _ in v]), np.array([x for _, x in v])) for k, v in rows.items()}


def binned(steps: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of the values in each step bin (NaN where a bin is empty)."""
    idx = np.clip(np.digitize(steps, edges) - 1, 0, len(edges) - 2)
    out = np.full(len(edges) - 1, np.nan)
    for b in range(len(edges) - 1):
        sel = values[idx == b]
        if sel.size:
            out[b] = sel.mean()
    return out


def across_seeds(curves: np.ndarray) -> dict[str, np.ndarray]:
    """Per bin, the mean, standard deviation, minimum and maximum of ``curves`` (seeds x bins).

    NaN, a bin no seed reached, is left out; a bin where every seed is NaN stays NaN, without
    numpy's warning about an empty slice.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {
            "mean": np.nanmean(curves, axis=0),
            "std": np.nanstd(curves, axis=0),
            "min": np.nanmin(curves, axis=0),
            "max": np.nanmax(curves, axis=0),
        }


def plot_curves(run_dirs: list[Path], out: Path, bins: int = 20) -> Path:
    """Return, speed and collision rate over training, one line per algorithm.

    Runs of the same algorithm (read from each run's ``config.toml``) are different seeds:
    the line is their mean and the band their minimum-maximum spread.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from marl_ribppo.ppo.config import load_run_config

    groups: dict[str, list[dict[str, tuple[np.ndarray, np.ndarray]]]] = defaultdict(list)
    top = 1.0
    for run in run_dirs:
        config = load_run_config(run)
        metrics = read_metrics(run)
        if not metrics:
            from marl_ribppo.config import ConfigError

            raise ConfigError(
                f"{run}: metrics.csv holds no rows yet (the run stopped before logging "
                "any); train it further or leave it out"
            )
        groups[config.algo].append(metrics)
        for key, _ in PANELS:
            if key in metrics and metrics[key][0].size:
                top = max(top, float(metrics[key][0].max()))
    edges = np.linspace(0.0, top, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    fig, axes = plt.subplots(1, len(PANELS), figsize=(15, 4), constrained_layout=True)
    for ax, (key, label) in zip(axes, PANELS, strict=True):
        for algo, runs in sorted(groups.items()):
            curves = np.array([binned(*m[key], edges) for m in runs if key in m])
            if curves.size == 0:
                continue
            stats = across_seeds(curves)
            mean, low, high = stats["mean"], stats["min"], stats["max"]
            ok = ~np.isnan(mean)
            line = ax.plot(
                centres[ok], mean[ok], label=f"{algo} ({len(runs)} seed{'s' * (len(runs) > 1)})"
            )[0]
            if len(runs) > 1:
                ax.fill_between(centres[ok], low[ok], high[ok], color=line.get_color(), alpha=0.2)
        ax.set_xlabel("environment steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
