"""Study specifications: which algorithms, scenarios and seeds, at which budget.

A spec is a TOML file (or a shipped name, `marl_ribppo/study/specs/<name>.toml`)::

    algorithms = ["ribppo-s", "ppo-s", "rppo", "bppo", "ppo"]
    scenarios = ["normal"]
    seeds = [0, 1, 2, 3, 4]
    total_steps = 50000
    eval_episodes = 100
    eval_seed = 10000            # evaluation episode k of every run uses eval_seed + k
    eval_policy = "greedy"       # or "sample": actions drawn from the trained policy

    [train]                      # TrainConfig fields, the same for every run
    front_gap = "off"

    [env_overrides]              # scenario keys merged into every run's scenario
    duration = 40.0

    [seeds_by_scenario]          # optional: other seeds on some scenarios
    dense = [0, 1, 2]

    [seeds_by_algorithm]         # optional: other seeds for some algorithms (wins over
    dqn = [0, 1, 2]              # seeds_by_scenario)

    [algorithms_by_scenario]     # optional: fewer algorithms on some scenarios
    dense = ["ribppo-s", "ppo-s", "ppo"]

Every key, algorithm and scenario is checked when the spec loads (one `ConfigError` line,
with the nearest valid name). A run is one (scenario, algorithm, seed): it trains into
``DIR/runs/<scenario>/<algo>/seed_<k>/`` and is evaluated there.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    from_mapping,
    nearest_key,
    param,
    read_toml,
    to_mapping,
)
from marl_ribppo.ppo.config import ALGOS, TrainConfig

RESERVED_TRAIN_KEYS = ("algo", "scenario", "seed", "total_steps")
"""TrainConfig fields a spec sets per run (not in its [train] table)."""


@dataclass(frozen=True)
class Run:
    """One (scenario, algorithm, seed) of a study."""

    scenario: str
    algo: str
    seed: int

    @property
    def relative_dir(self) -> Path:
        return Path("runs") / Path(self.scenario).stem / self.algo / f"seed_{self.seed}"

    @property
    def name(self) -> str:
        return f"{Path(self.scenario).stem}/{self.algo}/seed_{self.seed}"


@dataclass(frozen=True)
class StudySpec:
    """A study (see the module docstring)."""

    algorithms: tuple[str, ...] = param(("ribppo-s", "ppo"), doc="algorithms to train")
    scenarios: tuple[str, ...] = param(("normal",), doc="scenario names or TOML paths")
    seeds: tuple[int, ...] = param((0,), lo=0, doc="training seeds")
    total_steps: int = param(50_000, lo=1, doc="environment steps of every run")
    eval_episodes: int = param(100, lo=1, hi=100_000, doc="evaluation episodes per run")
    eval_seed: int = param(10_000, lo=0, doc="seed of the first evaluation episode")
    eval_policy: str = param(
        "greedy",
        choices=("greedy", "sample"),
        doc="how evaluation picks actions: greedy (the most likely), or sample (draws from "
        "the trained policy, seeded per episode)",
    )
    train: dict[str, Any] = param(default_factory=dict, doc="TrainConfig fields for every run")
    env_overrides: dict[str, Any] = param(default_factory=dict, doc="scenario overrides")
    seeds_by_scenario: dict[str, Any] = param(default_factory=dict, doc="per-scenario seeds")
    seeds_by_algorithm: dict[str, Any] = param(default_factory=dict, doc="per-algorithm seeds")
    algorithms_by_scenario: dict[str, Any] = param(
        default_factory=dict, doc="per-scenario algorithms"
    )
    name: str = param("study", doc="a name for reports")

    def __post_init__(self) -> None:
        check_bounds(self, "spec")
        for table in ("algorithms", "scenarios", "seeds"):
            values = list(getattr(self, table))
            if not values:
                raise ConfigError(f"spec.{table}: give at least one")
            twice = sorted({str(v) for v in values if values.count(v) > 1})
            if twice:
                raise ConfigError(f"spec.{table}: {', '.join(twice)} given more than once")
        stems: dict[str, str] = {}
        for scenario in self.scenarios:
            stem = Path(scenario).stem
            if stem in stems:
                raise ConfigError(
                    f"spec.scenarios: {stems[stem]!r} and {scenario!r} share the name {stem!r}, "
                    "which names their runs' directory and their rows in the tables; rename one"
                )
            stems[stem] = scenario
        for algo in (
            *self.algorithms,
            *self.seeds_by_algorithm,
            *_flat(self.algorithms_by_scenario),
        ):
            _check_algo(algo)
        for scenario in (*self.scenarios, *self.algorithms_by_scenario, *self.seeds_by_scenario):
            _check_scenario(scenario)
        for table in ("seeds_by_algorithm", "seeds_by_scenario"):
            for key, seeds in getattr(self, table).items():
                if not (
                    isinstance(seeds, list | tuple)
                    and seeds
                    and all(
                        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in seeds
                    )
                ):
                    raise ConfigError(
                        f"spec.{table}.{key}: must be a list of seeds >= 0, got {seeds!r}"
                    )
        for table in ("algorithms_by_scenario", "seeds_by_scenario"):
            unknown = [k for k in getattr(self, table) if k not in self.scenarios]
            if unknown:
                raise ConfigError(
                    f"spec.{table}.{unknown[0]}: not one of the spec's scenarios "
                    f"{list(self.scenarios)}"
                )
        reserved = [k for k in self.train if k in RESERVED_TRAIN_KEYS]
        if reserved:
            raise ConfigError(
                f"spec.train.{reserved[0]}: set by the study for each run (use the spec's "
                "algorithms, scenarios, seeds and total_steps)"
            )
        self.train_config(Run(self.scenarios[0], self.algorithms[0], self.seeds[0]))
        from marl_ribppo.scenario import load_scenario

        for scenario in self.scenarios:
            try:
                load_scenario(scenario, **self.env_overrides)
            except ConfigError as exc:
                raise ConfigError(f"spec.env_overrides: {exc}") from None

    def runs(self) -> list[Run]:
        """Every run, scenario by scenario, algorithm by algorithm, seed by seed."""
        out = []
        for scenario in self.scenarios:
            algorithms = self.algorithms_by_scenario.get(scenario, self.algorithms)
            for algo in algorithms:
                seeds = self.seeds_by_scenario.get(scenario, self.seeds)
                for seed in self.seeds_by_algorithm.get(algo, seeds):
                    out.append(Run(scenario, algo, int(seed)))
        return out

    def train_config(self, run: Run) -> TrainConfig:
        """The run's TrainConfig: the spec's [train] table plus the run's own fields."""
        data = {
            **self.train,
            "algo": run.algo,
            "scenario": run.scenario,
            "seed": run.seed,
            "total_steps": self.total_steps,
        }
        return from_mapping(TrainConfig, data, "spec.train")

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = to_mapping(self)
        return out

    def identity(self) -> str:
        """A digest of everything that defines the results (not the name)."""
        data = {k: v for k, v in self.to_dict().items() if k != "name"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _flat(table: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for key, value in table.items():
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(f"spec.algorithms_by_scenario.{key}: must be a list of algorithms")
        out.extend(str(v) for v in value)
    return out


def _check_algo(algo: str) -> None:
    if algo not in ALGOS:
        hint = nearest_key(str(algo), list(ALGOS)).replace("valid keys", "algorithms")
        raise ConfigError(f"spec: unknown algorithm {algo!r}{hint}")


def _check_scenario(scenario: str) -> None:
    from marl_ribppo.scenario import list_scenarios

    if str(scenario).endswith(".toml"):
        if not Path(scenario).is_file():
            raise ConfigError(f"spec: scenario file {scenario!r} not found")
        return
    shipped = list_scenarios()
    if scenario not in shipped:
        hint = nearest_key(str(scenario), list(shipped)).replace("valid keys", "shipped scenarios")
        raise ConfigError(f"spec: unknown scenario {scenario!r}{hint}")


def shipped_specs() -> dict[str, Path]:
    """The specs inside the package (``marl-ribppo experiment paper``)."""
    folder = resources.files("marl_ribppo.study").joinpath("specs")
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if str(p).endswith(".toml")}


def load_spec(spec: str | Path) -> StudySpec:
    """A spec from a shipped name or a TOML path (errors name the file and the key)."""
    text = str(spec)
    shipped = shipped_specs()
    if text in shipped:
        path = shipped[text]
    else:
        path = Path(text)
        if not path.is_file():
            hint = nearest_key(text, list(shipped)).replace("valid keys", "shipped specs")
            raise ConfigError(f"{text}: no such spec file or shipped spec{hint}")
    data = read_toml(path)
    data.setdefault("name", path.stem)
    try:
        return from_mapping(StudySpec, data, "spec")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def spec_from_mapping(data: dict[str, Any]) -> StudySpec:
    return from_mapping(StudySpec, data, "spec")


__all__ = ["Run", "StudySpec", "load_spec", "shipped_specs", "spec_from_mapping"]
