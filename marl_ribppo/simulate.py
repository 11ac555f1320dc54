"""``marl-ribppo simulate`` as a Python API: scripted episodes and their metrics.

`simulate` runs episodes of a scenario with a scripted ego (``idle``: keep the lane at the
MPC's desired speed; ``random``: uniformly drawn actions) and the scenario's HDV policies,
and returns one `HighwayParallelEnv.episode_summary` row per episode, their mean, and the
first episode's frames when asked. `format_simulate_table` prints them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError

EGO_SCRIPTS = ("idle", "random")
MEAN_KEYS = (
    "distance_m",
    "mean_speed",
    "collisions",
    "lane_changes",
    "risky_time_s",
    "risky_time_fraction",
)
"""The per-episode metrics averaged on the table's last line."""


@dataclass
class SimulateResult:
    scenario: str
    hdvs: int
    agents: list[str]
    ego: str
    rows: list[dict[str, Any]]
    """One `episode_summary` per episode, with its ``episode`` number and ``seed``."""
    frames: list[np.ndarray] = field(default_factory=list)
    """The first episode's frames (when ``record`` was asked)."""
    policy_frequency: int = 2

    @property
    def mean(self) -> dict[str, float]:
        n = max(len(self.rows), 1)
        return {k: sum(float(r[k]) for r in self.rows) / n for k in MEAN_KEYS}

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "episodes": self.rows, "mean": self.mean}


def simulate(
    scenario: str = "normal",
    episodes: int = 3,
    seed: int = 0,
    ego: str = "idle",
    hdv_policy: str | None = None,
    max_cycles: int | None = None,
    shield: str | None = None,
    record: bool = False,
    simulator: str | None = None,
) -> SimulateResult:
    """Run ``episodes`` scripted episodes; episode ``k`` is reset with ``seed + k``.

    ``shield`` (``off``, ``replace`` or ``mask``) sets the ego's shield, with the MPC's
    front-gap constraint on unless it is ``off``; None keeps the scenario's. ``simulator``
    (``highway`` or ``numpy``) overrides the scenario's simulator; None keeps it.
    """
    from marl_ribppo.env.parallel import HighwayParallelEnv
    from marl_ribppo.scenario import safety_overrides, simulator_overrides

    if ego not in EGO_SCRIPTS:
        raise ConfigError(f"ego: must be one of {', '.join(EGO_SCRIPTS)}, got {ego!r}")
    if episodes < 1:
        raise ConfigError(f"episodes: must be >= 1, got {episodes}")
    overrides: dict[str, Any] = {}
    if shield is not None:
        overrides = safety_overrides(shield, front_gap=shield != "off")
    overrides.update(simulator_overrides(simulator))
    env = HighwayParallelEnv(
        scenario,
        hdv_policy=hdv_policy,
        max_cycles=max_cycles,
        render_mode="rgb_array" if record else None,
        **overrides,
    )
    result = SimulateResult(
        scenario=env.config.name,
        hdvs=len(env.config.hdv),
        agents=list(env.possible_agents),
        ego=ego,
        rows=[],
        policy_frequency=env.config.policy_frequency,
    )
    try:
        for k in range(episodes):
            rng = np.random.default_rng(seed + k)
            env.reset(seed=seed + k)
            recording = record and k == 0
            if recording:
                result.frames.append(np.asarray(env.render()))
            while env.agents:
                env.step({agent: _scripted_action(env, agent, ego, rng) for agent in env.agents})
                if recording:
                    result.frames.append(np.asarray(env.render()))
            result.rows.append({"episode": k, "seed": seed + k, **env.episode_summary()})
    finally:
        env.close()
    return result


def _scripted_action(env: Any, agent: str, ego: str, rng: np.random.Generator) -> Any:
    from marl_ribppo.env.parallel import EGO

    if agent == EGO and ego == "idle":
        if env.is_continuous(EGO):
            return np.zeros(2, dtype=np.float32)
        return int(Action.IDLE)
    space = env.action_space(agent)
    if hasattr(space, "n"):
        return int(rng.integers(space.n))
    return rng.uniform(-1, 1, size=2).astype(np.float32)


COLUMNS = (
    ("episode", 7, "{:>7}"),
    ("seed", 5, "{:>5}"),
    ("steps", 5, "{:>5}"),
    ("time_s", 6, "{:>6.1f}"),
    ("distance_m", 10, "{:>10.1f}"),
    ("mean_speed", 10, "{:>10.2f}"),
    ("collisions", 10, "{:>10}"),
    ("lane_changes", 12, "{:>12}"),
    ("risky_time_s", 7, "{:>7.1f}"),
    ("risky_time_fraction", 10, "{:>10.3f}"),
    ("shield_interventions", 6, "{:>6}"),
    ("goal_reached", 5, "{:>5}"),
)
HEADINGS = {"risky_time_s": "risky_s", "risky_time_fraction": "risky_frac"}
HEADINGS |= {"shield_interventions": "shield", "goal_reached": "goal"}


def format_simulate_table(result: SimulateResult) -> str:
    """The scenario line, one row per episode and the mean row."""
    lines = [
        f"scenario {result.scenario}: {result.hdvs} HDVs, agents {result.agents}, ego {result.ego}",
        " ".join(f"{HEADINGS.get(k, k):>{w}}" for k, w, _ in COLUMNS),
    ]
    for row in result.rows:
        cells = []
        for key, _, fmt in COLUMNS:
            value = row[key]
            if key == "goal_reached":
                value = "yes" if value else "no"
            cells.append(fmt.format(value))
        lines.append(" ".join(cells))
    mean = result.mean
    cells = []
    for key, width, fmt in COLUMNS:
        if key == "episode":
            cells.append(f"{'mean':>{width}}")
        elif key in mean:
            number_fmt = fmt if "." in fmt else fmt.replace("}", ".2f}")
            cells.append(number_fmt.format(mean[key]))
        else:
            cells.append(" " * width)
    lines.append(" ".join(cells).rstrip())
    return "\n".join(lines)


def write_outputs(result: SimulateResult, gif: Path | None, json_path: Path | None) -> list[Path]:
    """The GIF of the first episode and the JSON of the metrics, where asked."""
    import json

    from marl_ribppo.gif import save_gif

    written = []
    if gif is not None:
        written.append(save_gif(gif, result.frames, result.policy_frequency))
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result.to_json(), indent=2))
        written.append(json_path)
    return written
