"""``marl-ribppo plot study DIR``: the paper's figures from a study directory.

- ``fig8_variants.png`` (Fig. 8): training curves of the five variants on ``normal``:
  episode return (raw R_t), mean speed, speed variance and collision rate, the mean over
  seeds with a band of plus / minus one standard deviation;
- ``fig9_variants_reward.png`` (Fig. 9): the evaluated return of each variant, bars with
  the 95% interval over seeds;
- ``fig10_baselines.png``, ``fig11_baselines_reward.png`` (Figs. 10, 11): the same for
  RIBPPO-S against the DQN, A2C, DDPG and PPO baselines;
- ``fig12_long_100m.png``, ``fig13_long_200m.png`` (Figs. 12, 13): the seed-0 ``normal``
  RIBPPO-S run (or the run given as ``rollout``) driving ``long_100m`` and ``long_200m``,
  top-down snapshots every 0.5 s from 0 to 3 s, with the ``env_overrides`` of the run's own
  study merged into both scenarios as they are into the scenarios its runs trained on. They
  need the run's checkpoint, which a study directory rebuilt from its small files lacks:
  then they are skipped (the default run) or refused (a ``rollout`` named by the caller).
  Like the paper's, they are examples of the ego changing lanes: each figure shows the
  first reset seed of ``0 .. example_seeds - 1``, not shown by the figure before it, whose
  ego changes lane within the 3 s (the first seed not shown before when none does), and
  the returned notes say which seed that is and how many of the seeds searched have a lane
  change (`example_seeds`).

Every curve plots the raw R_t, so that variants trained on the balanced reward stay
comparable. A figure whose runs are missing is skipped and named in the returned list.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

VARIANTS = ("ribppo-s", "ppo-s", "rppo", "bppo", "ppo")
BASELINES = ("ribppo-s", "dqn", "a2c", "ddpg", "sb3-ppo")
CURVES = (
    ("charts/episodic_return_raw", "episode return (raw R_t)"),
    ("charts/mean_speed", "mean speed [m/s]"),
    ("charts/speed_var", "speed variance [(m/s)^2]"),
    ("safety/collision", "collision rate"),
)
# Where the band of a curve stops: a rate lies in [0, 1], a variance is >= 0 (the mean
# speed is not bounded: a continuous-action ego such as DDPG's can reverse).
BOUNDS = {"charts/speed_var": (0.0, np.inf), "safety/collision": (0.0, 1.0)}
LABELS = {"sb3-ppo": "PPO (SB3)", "ppo": "PPO", "ribppo-s": "RIBPPO-S", "ppo-s": "PPO-S"}
LABELS |= {"rppo": "RPPO", "bppo": "BPPO", "dqn": "DQN", "a2c": "A2C", "ddpg": "DDPG"}
ROLLOUTS = (("fig12_long_100m", "long_100m"), ("fig13_long_200m", "long_200m"))
ROLLOUT_SECONDS = 3.0
EXAMPLE_SEEDS = 20  # reset seeds searched for a lane change in the rollout figures


def _runs(study: Path, scenario: str, algo: str) -> list[Path]:
    folder = study / "runs" / scenario / algo
    return sorted(p for p in folder.glob("seed_*") if (p / "metrics.csv").is_file())


def _curves(ax_row: Any, study: Path, scenario: str, algos: tuple[str, ...], bins: int) -> bool:
    from marl_ribppo.ppo.plots import across_seeds, binned, read_metrics

    # a run that logged nothing yet (killed before its first flush) draws no curve
    groups = {a: [m for r in _runs(study, scenario, a) if (m := read_metrics(r))] for a in algos}
    groups = {a: g for a, g in groups.items() if g}
    if not groups:
        return False
    top = max(
        float(m[k][0].max())
        for runs in groups.values()
        for m in runs
        for k, _ in CURVES
        if k in m and m[k][0].size
    )
    edges = np.linspace(0.0, top, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    for ax, (key, label) in zip(ax_row, CURVES, strict=True):
        for algo, runs in groups.items():
            curves = np.array([binned(*m[key], edges) for m in runs if key in m])
            if curves.size == 0:
                continue
            stats = across_seeds(curves)  # bins no seed reached are NaN, as intended
            mean, spread = stats["mean"], stats["std"]
            ok = ~np.isnan(mean)
            line = ax.plot(centres[ok], mean[ok], label=f"{LABELS.get(algo, algo)} ({len(runs)})")
            if len(runs) > 1:
                low, high = band(key, mean, spread)
                ax.fill_between(
                    centres[ok], low[ok], high[ok], color=line[0].get_color(), alpha=0.2
                )
        ax.set_title(label)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax_row[0].legend(fontsize=8, title="algorithm (seeds)")
    return True


def band(key: str, mean: np.ndarray, spread: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mean -/+ spread``, cut to the values metric ``key`` can take (`BOUNDS`)."""
    lo, hi = BOUNDS.get(key, (-np.inf, np.inf))
    return np.clip(mean - spread, lo, hi), np.clip(mean + spread, lo, hi)


def _bars(ax: Any, results: dict[str, Any], scenario: str, algos: tuple[str, ...]) -> bool:
    cells = results.get(scenario, {})
    present = [a for a in algos if a in cells]
    if not present:
        return False
    means = [cells[a]["return_raw"]["mean"] for a in present]
    low = [m - cells[a]["return_raw"]["ci_low"] for a, m in zip(present, means, strict=True)]
    high = [cells[a]["return_raw"]["ci_high"] - m for a, m in zip(present, means, strict=True)]
    ax.bar([LABELS.get(a, a) for a in present], means, yerr=[low, high], capsize=4)
    ax.set_ylabel("evaluated return (raw R_t)")
    ax.grid(alpha=0.3, axis="y")
    return True


def plot_study(
    study: Path,
    out: Path | None = None,
    bins: int = 20,
    rollout: Path | None = None,
    example_seeds: int = EXAMPLE_SEEDS,
) -> tuple[list[Path], list[str], list[str]]:
    """Draw the figures of the module docstring into ``out`` (default ``DIR/figures``);
    returns the files written, the figures skipped (with why) and a note per rollout figure
    on the reset seed it shows.

    ``rollout``: the run for Figs. 12-13 (default ``DIR/runs/normal/ribppo-s/seed_0``); a
    named run without a checkpoint raises `CheckpointError`. ``example_seeds``: how many
    reset seeds (from 0) the rollout figures search for a lane change, at least 2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from marl_ribppo.config import ConfigError
    from marl_ribppo.ppo.checkpoint import CHECKPOINT, load_checkpoint

    if example_seeds < len(ROLLOUTS):
        raise ConfigError(f"example_seeds: must be at least {len(ROLLOUTS)}, got {example_seeds}")
    results_path = study / "results.json"
    if not results_path.is_file():
        raise ConfigError(f"{study}: no results.json (run marl-ribppo experiment first)")
    results = json.loads(results_path.read_text(encoding="utf-8"))
    folder = out or study / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    skipped: list[str] = []
    for name, algos in (("fig8_variants", VARIANTS), ("fig10_baselines", BASELINES)):
        fig, axes = plt.subplots(1, len(CURVES), figsize=(18, 4), constrained_layout=True)
        if _curves(axes, study, "normal", algos, bins):
            path = folder / f"{name}.png"
            fig.savefig(path, dpi=100)
            written.append(path)
        else:
            skipped.append(f"{name}: no runs of {', '.join(algos)} on normal")
        plt.close(fig)
    for name, algos in (("fig9_variants_reward", VARIANTS), ("fig11_baselines_reward", BASELINES)):
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        if _bars(ax, results, "normal", algos):
            ax.set_title("return after convergence, normal\n(mean, 95% interval over seeds)")
            path = folder / f"{name}.png"
            fig.savefig(path, dpi=100)
            written.append(path)
        else:
            skipped.append(f"{name}: no evaluated runs of {', '.join(algos)} on normal")
        plt.close(fig)
    run = rollout or study / "runs" / "normal" / "ribppo-s" / "seed_0"
    why = None
    if rollout is not None:
        load_checkpoint(run / CHECKPOINT)  # a named run must have one: refuse early
    elif not (run / "config.toml").is_file():
        why = "no normal/ribppo-s/seed_0 run"
    elif not (run / CHECKPOINT).is_file():
        why = (
            "normal/ribppo-s/seed_0 has no checkpoint (a study's small files keep none); "
            "remove that run directory and rerun 'marl-ribppo experiment' to retrain it, "
            "or name a run with --rollout"
        )
    notes: list[str] = []
    if why is not None:
        skipped += [f"{name}: {why}" for name, _ in ROLLOUTS]
        return written, skipped, notes
    from marl_ribppo.ppo.config import load_run_config
    from marl_ribppo.ppo.policy import load_policy

    overrides = run_env_overrides(run)
    config = load_run_config(run)
    policy = load_policy(run, config)  # once: both scenarios drive the same ego
    shown: list[int] = []
    for name, scenario in ROLLOUTS:
        env = rollout_env(config, scenario, overrides)
        try:
            episodes = [rollout_states(policy, env, seed) for seed in range(example_seeds)]
        finally:
            env.close()
        changes = [changes_lane(states) for states in episodes]
        seed = choose_example_seed(changes, shown)
        shown.append(seed)
        title = f"{config.algo} (seed {config.seed}) on {scenario}, reset seed {seed}"
        written.append(draw_rollout(episodes[seed], folder / f"{name}.png", title))
        notes.append(
            f"{name}: reset seed {seed}; the ego changes lane within "
            f"{ROLLOUT_SECONDS:g} s in {sum(changes)} of reset seeds 0-{example_seeds - 1}"
        )
    return written, skipped, notes


def changes_lane(states: list[Any]) -> bool:
    """Whether the ego's lane (by position) differs from its first at any of ``states``."""
    return any(int(s.lane[0]) != int(states[0].lane[0]) for s in states)


def choose_example_seed(changes: list[bool], shown: list[int]) -> int:
    """The first reset seed (index of ``changes``) not in ``shown`` whose rollout changes
    lane; the first not in ``shown`` when none does."""
    fresh = [seed for seed in range(len(changes)) if seed not in shown]
    return next((seed for seed in fresh if changes[seed]), fresh[0])


def run_env_overrides(run: Path) -> dict[str, Any]:
    """The ``env_overrides`` of the study that ``run`` belongs to (``DIR/runs/<scenario>/
    <algo>/seed_<k>`` reads ``DIR/study.json``); empty for a run outside a study."""
    from marl_ribppo.config import ConfigError
    from marl_ribppo.study.runner import STUDY_FILE

    parents = run.resolve().parents
    path = parents[3] / STUDY_FILE if len(parents) > 3 and parents[2].name == "runs" else None
    if path is None or not path.is_file():
        return {}
    try:
        overrides = json.loads(path.read_text(encoding="utf-8"))["spec"].get("env_overrides", {})
    except (ValueError, KeyError, TypeError, AttributeError):
        raise ConfigError(f"{path}: malformed study file") from None
    if not isinstance(overrides, dict):
        raise ConfigError(f"{path}: malformed study file (env_overrides is not a table)")
    return overrides


def rollout_env(config: Any, scenario: str, overrides: dict[str, Any] | None = None) -> Any:
    """A `gym_env` of ``scenario`` with the scenario keys ``overrides`` merged in, under the
    observation and safety stack of the run whose `TrainConfig` is ``config``."""
    from marl_ribppo.config import deep_merge
    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.ppo.evaluate import eval_overrides

    return gym_env(scenario, **deep_merge(overrides or {}, eval_overrides(config, None)))


def rollout_states(policy: Any, env: Any, seed: int, until: float = ROLLOUT_SECONDS) -> list[Any]:
    """The `TrafficState` at each policy step of ``policy`` (the run's greedy policy)
    driving ``env`` (`rollout_env`) from reset ``seed`` to ``until`` s, or to the episode's
    end."""
    obs, info = env.reset(seed=seed)
    states = [env.traffic_state()]
    while states[-1].time < until - 1e-9:
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        states.append(env.traffic_state())
        if terminated or truncated:
            break
    return states


def draw_rollout(states: list[Any], out: Path, title: str, every: float = 0.5) -> Path:
    """Top-down snapshots of ``states`` (one per policy step, from a reset) every ``every``
    s, rounded to whole policy steps, under ``title``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    period = float(states[1].time - states[0].time) if len(states) > 1 else every
    step = max(1, round(every / period))
    shots = states[::step]
    fig, axes = plt.subplots(len(shots), 1, figsize=(9, 1.1 * len(shots) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    x_lo = min(float(s.x.min()) for s in shots) - 10.0
    x_hi = max(float(s.x.max()) for s in shots) + 10.0
    for ax, state in zip(axes, shots, strict=True):
        for i in range(state.lane_count + 1):
            y = (i - 0.5) * state.lane_width
            ax.plot(
                [x_lo, x_hi],
                [y, y],
                color="grey",
                lw=0.8,
                ls="-" if i % state.lane_count == 0 else "--",
            )
        for row in range(state.n_vehicles):
            color = "tab:orange" if row == 0 else "tab:blue"
            ax.add_patch(
                Rectangle(
                    (state.x[row] - 0.5 * state.length[row], state.y[row] - 0.5 * state.width[row]),
                    state.length[row],
                    state.width[row],
                    color=color,
                    label="ego" if row == 0 else None,
                )
            )
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim((state.lane_count - 0.5) * state.lane_width, -0.5 * state.lane_width)
        ax.set_ylabel(f"t={state.time:.1f}s", rotation=0, labelpad=25, fontsize=8)
        ax.set_yticks([])
    axes[0].set_title(f"{title}: ego orange, HDVs blue")
    axes[-1].set_xlabel("x [m]")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out
