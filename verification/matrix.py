"""``marl-ribppo matrix``: every ego against every opponent, with intervals.

Opponents:

- ``idm``: the ``normal`` scenario (IDM/MOBIL traffic);
- a manoeuvre family (``cut_in``, ``brake_check``, ``tailgate``, ``squeeze``,
  ``target_lane_cut``): each episode draws the family's parameters uniformly from its box;
- ``adversary:DIR``: a trained adversary in its own scene (``DIR/scenario.toml``), its HDVs
  driven by the adversary policy, the spawns drawn as the scene draws them;
- ``scenario:FILE``: the user's own scene, a scenario TOML file (or a shipped scenario's
  name), its HDVs driven as the file says, the spawns drawn as it draws them.

Every ego runs with its shield on (and the MPC's front-gap constraint); ``simulator``
(``--simulator``) steps every scene on highway-env or the numpy simulator, and is recorded
in the JSON when given. Episode ``k`` of every cell uses seed ``seed + k`` (its scene and,
for a family, its point), so all egos meet the same opponents. Each cell holds
``ego_at_fault_rate`` (the ``not_at_fault`` spec fails) and ``collision_rate`` with
Clopper-Pearson intervals, ``own_breaks_per_1000_steps`` (the states at which the ego broke
the RSS invariant by its own doing, `marl_ribppo.rss_monitor`, per 1000 policy steps) with
a bootstrap interval over the episodes, ``mean_speed`` and ``risky_time_fraction`` (the
share of steps whose hybrid risk at the ego exceeds the scenario's ``risk_threshold``) with
Student-t intervals, and the counts ``episodes``, ``own_breaks`` and ``monitored_steps``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    deep_merge,
    nearest_key,
    param,
    read_toml,
)
from verification.families import FAMILIES

IDM = "idm"
ADVERSARY_PREFIX = "adversary:"
SCENARIO_PREFIX = "scenario:"
METRICS = (
    "ego_at_fault_rate",
    "collision_rate",
    "own_breaks_per_1000_steps",
    "mean_speed",
    "risky_time_fraction",
)


@dataclass(frozen=True)
class MatrixConfig:
    """How ``matrix`` plays every cell (its flags; egos and opponents are lists of names)."""

    episodes: int = param(50, lo=1, hi=100_000, doc="episodes per cell")
    seed: int = param(0, lo=0, doc="seed of episode 0 of every cell")
    workers: int = param(1, lo=1, hi=64, doc="worker processes")

    def __post_init__(self) -> None:
        check_bounds(self, "matrix")


@dataclass(frozen=True)
class Opponent:
    name: str
    family: str | None = None
    adversary: str | None = None
    scenario: str | None = None


def parse_opponent(name: str) -> Opponent:
    """An opponent name (module docstring); a `ConfigError` with the nearest name."""
    if name == IDM:
        return Opponent(name)
    if name in FAMILIES:
        return Opponent(name, family=name)
    if name.startswith(ADVERSARY_PREFIX):
        from marl_ribppo.adversary.policy import check_adversary_dir

        run = name[len(ADVERSARY_PREFIX) :]
        check_adversary_dir(run, f"opponent {name!r}")
        return Opponent(name, adversary=run)
    if name.startswith(SCENARIO_PREFIX):
        from marl_ribppo.scenario import ScenarioError, load_scenario

        scene = name[len(SCENARIO_PREFIX) :]
        if not scene:
            raise ConfigError(f"opponent {name!r}: give a scenario file or name after 'scenario:'")
        try:
            load_scenario(scene)  # a bad file is refused before any episode runs
        except ScenarioError as exc:
            raise ConfigError(f"opponent {name!r}: {exc}") from None
        return Opponent(name, scenario=scene)
    valid = [IDM, *FAMILIES, "adversary:DIR", "scenario:FILE"]
    hint = nearest_key(name, valid).replace("valid keys", "opponents")
    raise ConfigError(f"unknown opponent {name!r}{hint}")


def matrix_inputs(
    egos: Sequence[str] | None, opponents: Sequence[str], from_json: Path | None = None
) -> list[tuple[str, Path]]:
    """What a matrix reads, as `marl_ribppo.rundir.check_outputs_apart` takes it: the saved
    matrix it redraws, its ego runs and its adversary runs (each adversary's scene is its
    ``scenario.toml``, inside its run)."""
    from marl_ribppo.egos import GREEDY

    reads = [] if from_json is None else [("matrix given with --from-json", from_json)]
    reads += [("ego run", Path(ego)) for ego in egos or () if ego != GREEDY]
    for name in opponents:
        if name.startswith(ADVERSARY_PREFIX):
            reads.append(("adversary run", Path(name[len(ADVERSARY_PREFIX) :])))
        elif name.startswith(SCENARIO_PREFIX) and name.endswith(".toml"):
            reads.append(("opponent's scenario file", Path(name[len(SCENARIO_PREFIX) :])))
    return reads


def episode_scenario(
    opponent: Opponent, ego: str, seed: int, simulator: str | None = None
) -> dict[str, Any]:
    """The resolved scenario of episode ``seed`` against ``opponent``, the ego's stack on
    (stepped by ``simulator``; None: as the opponent's scene says), as a dict."""
    return episode_config(opponent, ego, seed, simulator).to_dict()


def episode_config(opponent: Opponent, ego: str, seed: int, simulator: str | None = None) -> Any:
    """`episode_scenario`'s `marl_ribppo.scenario.ScenarioConfig`, validated once."""
    from marl_ribppo.egos import make_ego
    from marl_ribppo.scenario import load_scenario, simulator_overrides

    if opponent.family is not None:
        from verification.families import base_scenario_dict, get_family

        family = get_family(opponent.family)
        base = base_scenario_dict(family.base_scenario)
        u = np.random.default_rng([seed, 7]).random(family.ndim)
        scene = deep_merge(base, family.overrides(family.from_unit(u), base))
    elif opponent.adversary is not None:
        from marl_ribppo.adversary.config import load_adversary_config

        run = Path(opponent.adversary)
        config = load_adversary_config(run)
        scene = read_toml(run / "scenario.toml")
        for k in config.hdvs:
            scene["hdv"][k] |= {"policy": "adversary", "params": {"run": str(run.resolve())}}
    elif opponent.scenario is not None:
        scene = load_scenario(opponent.scenario).to_dict()
    else:
        scene = load_scenario("normal").to_dict()
    merged = deep_merge(scene, make_ego(ego).overrides("on"))
    return load_scenario(merged, **simulator_overrides(simulator))


Task = tuple[str, str, int] | tuple[str, str, int, str | None]
"""One episode of one cell: (ego, opponent, seed[, simulator])."""

BATCH = 64
"""Episodes on the numpy simulator stepped together as one batch (`run_cell_episodes`)."""


def run_cell_episode(task: Task) -> dict[str, float]:
    """One episode of one cell."""
    return run_cell_episodes([task])[0]


def run_cell_episodes(tasks: Sequence[Task]) -> list[dict[str, float]]:
    """The episodes of ``tasks`` in order (the function matrix workers execute): those on
    the numpy simulator `BATCH` at a time as the scenes of one batched simulator
    (`verification.evaluate.run_episodes`, whose traces are the one-by-one traces), the
    others one by one."""
    from marl_ribppo.egos import make_ego
    from verification.evaluate import run_episodes

    records: list[dict[str, float]] = []
    for start in range(0, len(tasks), BATCH):
        items = []
        for task in tasks[start : start + BATCH]:
            ego, opponent_name, seed = task[:3]
            simulator = task[3] if len(task) > 3 else None
            config = episode_config(parse_opponent(opponent_name), ego, seed, simulator)
            items.append((config, seed, make_ego(ego), ()))
        traces = run_episodes(items)
        records += [_record(item[0], trace) for item, trace in zip(items, traces, strict=True)]
    return records


def _record(config: Any, trace: Any) -> dict[str, float]:
    """The measures of one episode's trace."""
    from marl_ribppo.risk import vehicle_risks
    from marl_ribppo.rss_monitor import rss_invariant
    from marl_ribppo.selection import select_surrounding
    from verification.specs import check_spec

    states = trace.states[1:] or trace.states
    risks = [float(vehicle_risks(s, config.risk, kept=select_surrounding(s)).sum()) for s in states]
    invariant = rss_invariant(trace)
    return {
        "ego_at_fault": float(check_spec(trace, "not_at_fault").robustness < 0.0),
        "collision": float(trace.ego_crash_step is not None),
        "own_breaks": float(invariant.own_breaks),
        "monitored_steps": float(invariant.steps),
        "mean_speed": float(np.mean([s.vx[0] for s in states])),
        "risky_time_fraction": float(np.mean(np.array(risks) > config.risk_threshold)),
    }


def _cell(records: list[dict[str, float]]) -> dict[str, Any]:
    from marl_ribppo.intervals import clopper_pearson, mean_interval, ratio_interval

    n = len(records)
    breaks = np.array([r["own_breaks"] for r in records])
    steps = np.array([r["monitored_steps"] for r in records])
    return {
        "ego_at_fault_rate": clopper_pearson(int(sum(r["ego_at_fault"] for r in records)), n),
        "collision_rate": clopper_pearson(int(sum(r["collision"] for r in records)), n),
        # A fixed bootstrap seed: a cell's interval depends on its episodes only.
        "own_breaks_per_1000_steps": ratio_interval(breaks, steps, 1000.0, seed=0),
        "own_breaks": int(breaks.sum()),
        "monitored_steps": int(steps.sum()),
        "mean_speed": mean_interval(np.array([r["mean_speed"] for r in records])),
        "risky_time_fraction": mean_interval(np.array([r["risky_time_fraction"] for r in records])),
        "episodes": n,
    }


def run_matrix(
    egos: Sequence[str],
    opponents: Sequence[str],
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    simulator: str | None = None,
) -> dict[str, Any]:
    """Every ego against every opponent (module docstring); JSON-ready. ``simulator``
    (``highway`` / ``numpy``) steps every scene; None: as each scene says."""
    from marl_ribppo.egos import make_ego
    from marl_ribppo.scenario import simulator_overrides

    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    egos = list(dict.fromkeys(egos))  # a name given twice is one row
    parsed = [parse_opponent(o) for o in dict.fromkeys(opponents)]
    simulator_overrides(simulator)  # a bad name fails before any episode
    for ego in egos:
        make_ego(ego).overrides("on")  # a bad run directory fails before any episode
    tasks = [
        (e, o.name, seed + k, simulator) for e in egos for o in parsed for k in range(episodes)
    ]
    if workers == 1:
        results = run_cell_episodes(tasks)
    else:
        import multiprocessing

        from marl_ribppo.rundir import die_with_parent

        # one share of the episodes per worker, each stepped in batches (the same records)
        shares = [list(range(k, len(tasks), workers)) for k in range(workers)]
        shares = [share for share in shares if share]
        context = multiprocessing.get_context("fork")
        results = [{}] * len(tasks)
        with ProcessPoolExecutor(workers, mp_context=context, initializer=die_with_parent) as pool:
            done = pool.map(run_cell_episodes, [[tasks[i] for i in share] for share in shares])
            for share, records in zip(shares, done, strict=True):
                for i, record in zip(share, records, strict=True):
                    results[i] = record
    cells: dict[str, dict[str, Any]] = {}
    for e in egos:
        cells[e] = {}
        for o in parsed:
            rows = [r for t, r in zip(tasks, results, strict=True) if t[0] == e and t[1] == o.name]
            cells[e][o.name] = _cell(rows)
    matrix: dict[str, Any] = {
        "cells": cells,
        "egos": list(egos),
        "opponents": [o.name for o in parsed],
        "episodes": episodes,
        "seed": seed,
    }
    if simulator is not None:
        matrix["simulator"] = simulator
    return matrix


def format_matrix(matrix: dict[str, Any], metric: str = "ego_at_fault_rate") -> str:
    """One table per metric: egos down, opponents across, ``mean [low, high]``."""
    opponents = matrix["opponents"]
    width = max(22, *(len(o) + 2 for o in opponents))
    lines = []
    saved = [cell for row in matrix["cells"].values() for cell in row.values()]
    for m in (metric, *[x for x in METRICS if x != metric]):
        if saved and m not in saved[0]:  # a matrix saved before the metric existed
            continue
        on = f", simulator {matrix['simulator']}" if matrix.get("simulator") else ""
        lines.append(f"{m} ({matrix['episodes']} episodes per cell, seed {matrix['seed']}{on})")
        lines.append(f"{'ego':<28}" + "".join(f"{_short(o):>{width}}" for o in opponents))
        for ego, row in matrix["cells"].items():
            cells = []
            for o in opponents:
                c = row[o][m]
                fmt = ".3f" if "rate" in m or "fraction" in m else ".2f"
                cells.append(f"{c['mean']:{fmt}} [{c['ci_low']:{fmt}},{c['ci_high']:{fmt}}]")
            lines.append(f"{_short(ego):<28}" + "".join(f"{c:>{width}}" for c in cells))
        lines.append("")
    return "\n".join(lines).rstrip()


def _short(name: str) -> str:
    return name if len(name) <= 26 else "..." + name[-23:]


def plot_matrix(matrix: dict[str, Any], out: Path, metric: str = "ego_at_fault_rate") -> Path:
    """A heatmap of ``metric`` (egos down, opponents across), each cell annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    egos, opponents = matrix["egos"], matrix["opponents"]
    values = np.array([[matrix["cells"][e][o][metric]["mean"] for o in opponents] for e in egos])
    fig, ax = plt.subplots(
        figsize=(1.3 * len(opponents) + 4.0, 0.6 * len(egos) + 2.4), constrained_layout=True
    )
    top = max(1e-9, float(values.max()), 0.05)
    # Cells as wide as the figure allows (square cells leave most of a wide figure blank).
    image = ax.imshow(values, cmap="Reds", vmin=0.0, vmax=top, aspect="auto")
    ax.set_xticks(range(len(opponents)), [_short(o) for o in opponents], rotation=30, ha="right")
    ax.set_yticks(range(len(egos)), [_short(e) for e in egos])
    for i in range(len(egos)):
        for j in range(len(opponents)):
            colour = "white" if values[i, j] > 0.6 * top else "black"
            ax.text(j, i, f"{values[i, j]:.2f}", ha="center", va="center", fontsize=9, color=colour)
    fig.colorbar(image, ax=ax, label=metric)
    ax.set_title(f"{metric}, {matrix['episodes']} episodes per cell")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_json(matrix: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(matrix, indent=2) + "\n")


__all__ = ["format_matrix", "parse_opponent", "plot_matrix", "run_matrix", "write_json"]


def read_json(path: Path) -> dict[str, Any]:
    """A matrix written by `write_json`; a `ConfigError` naming ``path`` otherwise."""
    try:
        matrix = json.loads(Path(path).read_text())
        egos, opponents, cells = matrix["egos"], matrix["opponents"], matrix["cells"]
        for ego in egos:
            for opponent in opponents:
                cell = cells[ego][opponent]
                for metric in ("ego_at_fault_rate", "collision_rate"):
                    if metric not in cell:
                        continue
                    rate = cell[metric]
                    values = [float(rate[k]) for k in ("mean", "ci_low", "ci_high")]
                    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
                        raise ValueError(
                            f"cells.{ego}.{opponent}.{metric} holds {values}: a rate and its "
                            "interval lie in [0, 1]"
                        )
        episodes = matrix["episodes"]
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    except OSError as exc:
        raise ConfigError(f"--from-json: cannot read {path} ({exc.strerror})") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            f"--from-json: {path} is not a matrix written by --json ({type(exc).__name__}: {exc})"
        ) from None
    return dict(matrix)
