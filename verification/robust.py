"""``marl-ribppo robust-train``: the ego trained against a growing population of opponents.

Each round ``k`` (``DIR/round_<k>/``):

1. ``ego/``: the ego trains ``steps_per_round`` more steps, continuing its weights (round 1
   from scratch, or from ``init``), on a `MixtureEnv`: each episode samples an opponent by
   the config's mixture weights from IDM traffic (``normal``), the five scripted families
   (their parameters drawn from their boxes), the learned adversaries of the earlier
   rounds, and the counterexample scenes the campaigns have found so far;
2. ``adversary/``: a new adversary trains against this round's ego;
3. ``campaign/``: a falsification campaign (by default the CEM cut-in search) against it;
4. ``eval.json``: this round's ego on IDM traffic and against this round's adversary.

``simulator`` (``--simulator``) sets the simulator of all of it: the ego's and the
adversary's training scenes, the campaign (which then re-runs its counterexamples on
highway-env) and the evaluations. ``DIR/robust.json`` holds the configuration (another one in the same DIR is refused);
``round_<k>/DONE`` marks a finished round. Run again after an interruption, it skips the
finished rounds and resumes inside the current one: the ego and the adversary from their
checkpoints, the campaign from its record.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np

from marl_ribppo.config import (
    ConfigError,
    check_bounds,
    deep_merge,
    from_mapping,
    param,
    read_toml,
    to_mapping,
)
from marl_ribppo.formats import RecordFormat, register_format
from marl_ribppo.scenario import SIMULATORS

ROBUST_FILE = "robust.json"
KINDS = ("idm", "families", "adversaries", "counterexamples")


@dataclass(frozen=True)
class RobustConfig:
    """A robust-training run (``robust-train``'s flags and ``--config``)."""

    algo: str = param("ribppo-s", doc="the ego's algorithm (one of our PPO variants)")
    rounds: int = param(3, lo=1, hi=100, doc="rounds")
    steps_per_round: int = param(20_000, lo=1, doc="ego training steps per round")
    seed: int = param(0, lo=0, doc="seed of everything")
    init: str | None = param(None, doc="a trained run whose weights round 1 starts from")
    mixture: dict[str, float] = param(
        default_factory=lambda: {
            "idm": 0.3,
            "families": 0.3,
            "adversaries": 0.2,
            "counterexamples": 0.2,
        },
        doc="weights of the opponent kinds (renormalised over the kinds available)",
    )
    adversary_steps: int = param(20_000, lo=1, doc="adversary training steps per round")
    adversary_scenario: str = param("adversary", doc="the adversaries' training scene")
    adversary_hdvs: tuple[int, ...] = param((0,), lo=0, doc="its HDVs that become adversaries")
    campaign_family: str = param("cut_in", doc="the round's falsification family")
    campaign_sampler: str = param("cem", doc="the round's sampler")
    campaign_budget: int = param(100, lo=1, doc="the round's campaign budget")
    workers: int = param(2, lo=1, hi=64, doc="campaign worker processes")
    backend: str = param("process", choices=("process", "ray"), doc="how campaigns run")
    address: str | None = param(None, doc="a Ray cluster for the campaigns (backend ray)")
    eval_episodes: int = param(20, lo=1, doc="episodes of each round's evaluation")
    train: dict[str, Any] = param(default_factory=dict, doc="TrainConfig fields of the ego")
    adversary_train: dict[str, Any] = param(
        default_factory=dict, doc="AdversaryConfig fields of the adversaries (PPO settings)"
    )
    simulator: str | None = param(
        None,
        choices=(None, *SIMULATORS),
        doc="what steps every round's training, campaign and evaluation: highway or numpy "
        "(None: as the scenarios say)",
    )
    scene: dict[str, Any] = param(
        default_factory=dict,
        doc="scenario keys set in every scene of the run (the ego's training scenes, the "
        "adversaries', the campaigns' and the evaluations'), e.g. "
        '{ mpc = { front_prediction = "constant_speed" } }',
    )

    def __post_init__(self) -> None:
        check_bounds(self, "robust")
        if self.scene:
            from marl_ribppo.scenario import load_scenario

            try:
                load_scenario("normal", **self.scene)
            except ConfigError as exc:
                raise ConfigError(f"robust.scene: {exc}") from None
        if self.address is not None and self.backend != "ray":
            raise ConfigError("robust.address: only with backend ray (--backend ray)")
        from marl_ribppo.ppo.config import PPO_ALGOS

        if self.algo not in PPO_ALGOS:
            raise ConfigError(
                f"robust.algo: must be one of {', '.join(PPO_ALGOS)}, got {self.algo!r}"
            )
        unknown = [k for k in self.mixture if k not in KINDS]
        if unknown:
            raise ConfigError(
                f"robust.mixture.{unknown[0]}: unknown opponent kind; kinds: {', '.join(KINDS)}"
            )
        if any(not isinstance(v, int | float) or v < 0 for v in self.mixture.values()) or not any(
            self.mixture.values()
        ):
            raise ConfigError(
                f"robust.mixture: weights must be >= 0, not all 0, got {self.mixture}"
            )
        reserved = [
            k
            for k in self.train
            if k in ("algo", "scenario", "seed", "total_steps", "anneal_start")
        ]
        if reserved:
            raise ConfigError(f"robust.train.{reserved[0]}: set by robust-train itself")
        own = ("ego", "scenario", "hdvs", "total_steps", "seed")
        reserved = [k for k in self.adversary_train if k in own]
        if reserved:
            raise ConfigError(f"robust.adversary_train.{reserved[0]}: set by robust-train itself")
        self.ego_config(1)  # the train table is valid
        self._check_later_phases()

    def _check_later_phases(self) -> None:
        """Settings each round reads only in its adversary and campaign phases, checked
        before anything is written: the adversaries' scene and HDVs, their PPO table, the
        campaign's family and sampler (one error naming the nearest name)."""
        from marl_ribppo.adversary.config import AdversaryConfig
        from marl_ribppo.scenario import load_scenario
        from verification.families import get_family
        from verification.samplers import sampler_class

        try:
            scene = load_scenario(self.adversary_scenario, **self.scene)
        except ConfigError as exc:
            raise ConfigError(f"robust.adversary_scenario: {exc}") from None
        beyond = [i for i in self.adversary_hdvs if i >= len(scene.hdv)]
        if beyond or not self.adversary_hdvs:
            raise ConfigError(
                f"robust.adversary_hdvs: HDV indices of {self.adversary_scenario!r}, which has "
                f"{len(scene.hdv)} HDVs (0..{len(scene.hdv) - 1}), got {list(self.adversary_hdvs)}"
            )
        fields = {
            **self.adversary_train,
            "scenario": self.adversary_scenario,
            "hdvs": list(self.adversary_hdvs),
            "total_steps": self.adversary_steps,
        }
        from_mapping(AdversaryConfig, fields, "robust.adversary_train")
        try:
            family = get_family(self.campaign_family)
        except ConfigError as exc:
            raise ConfigError(f"robust.campaign_family: {exc}") from None
        try:
            refusal = sampler_class(self.campaign_sampler).refusal(family)
        except ConfigError as exc:
            raise ConfigError(f"robust.campaign_sampler: {exc}") from None
        if refusal is not None:
            raise ConfigError(f"robust.campaign_sampler: {refusal}")

    def ego_config(self, round_: int, base_steps: int = 0) -> Any:
        """The TrainConfig of round ``round_``'s ego: its budget is ``base_steps`` (the steps
        of ``init``) plus ``round_ * steps_per_round``, and its learning rate anneals over
        the round's own steps (from the full rate at the round's first step)."""
        from marl_ribppo.ppo.config import TrainConfig

        data = {
            **self.train,
            "algo": self.algo,
            "scenario": "normal",
            "seed": self.seed,
            "total_steps": base_steps + round_ * self.steps_per_round,
            "anneal_start": base_steps + (round_ - 1) * self.steps_per_round,
        }
        if self.simulator is not None:
            data["simulator"] = self.simulator
        return from_mapping(TrainConfig, data, "robust.train")

    def identity(self) -> dict[str, Any]:
        data: dict[str, Any] = to_mapping(self)
        for key in ("workers", "backend", "address"):  # may change between runs
            data.pop(key, None)
        return json.loads(json.dumps(data))

    def scene_file(self, out: Path, name: str) -> str:
        """The scenario ``name`` as this run's scenes use it: ``name`` itself without
        ``scene``, else the path of ``out/scenes/<stem>.toml``, the scenario with ``scene``
        merged in (written on first use; a family's base scenario, the adversaries' scene
        and ``normal`` are what a run needs)."""
        if not self.scene:
            return name
        import tomli_w

        from marl_ribppo.scenario import load_scenario

        path = out / "scenes" / f"{Path(name).stem}.toml"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            text = tomli_w.dumps(load_scenario(name, **self.scene).to_dict())
            partial = path.with_suffix(".toml.partial")
            partial.write_text(text, encoding="utf-8")
            os.replace(partial, path)
        return str(path)


# --------------------------------------------------------------------------- the mixture


@dataclass(frozen=True)
class Opponent:
    kind: str
    name: str
    scenario: dict[str, Any] | None = None
    """A fixed scene (a counterexample's or an adversary's), None for idm and families."""


class MixtureEnv(gym.Env[np.ndarray, Any]):
    """The ego's Gymnasium view of a scene drawn per episode from a pool of opponents.

    On every reset the kind is drawn by the mixture weights (kinds with no opponent yet are
    left out and the rest renormalised), then an opponent of that kind uniformly, and for a
    family a point of its box uniformly, all from a generator seeded by the reset's seed.
    Every scene gets ``overrides`` (the variant's observation and safety stack). One env is
    reused across episodes (`EgoHighwayEnv.reconfigure`), so the MPC is compiled once.
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        pool: Sequence[Opponent],
        weights: Mapping[str, float],
        overrides: Mapping[str, Any],
        seed: int = 0,
        max_cycles: int | None = None,
    ) -> None:
        from marl_ribppo.env.gym_env import gym_env

        self.pool = list(pool)
        self.overrides = dict(overrides)
        kinds = [
            k for k in KINDS if weights.get(k, 0.0) > 0 and any(o.kind == k for o in self.pool)
        ]
        if not kinds:
            raise ConfigError("robust-train: no opponent in the mixture (check its weights)")
        total = sum(weights[k] for k in kinds)
        self.kinds = kinds
        self.probs = [weights[k] / total for k in kinds]
        self.max_cycles = max_cycles
        self.env = gym_env("normal", seed=seed, max_cycles=max_cycles, **self.overrides)
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        self.current = "idm"
        self._reset_count = 0
        self._seed = seed

    def _scene(self, rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
        from marl_ribppo.scenario import load_scenario
        from verification.families import base_scenario_dict, get_family

        kind = self.kinds[int(rng.choice(len(self.kinds), p=self.probs))]
        options = [o for o in self.pool if o.kind == kind]
        opponent = options[int(rng.integers(len(options)))]
        if opponent.scenario is not None:
            scene = opponent.scenario
        elif kind == "families":
            family = get_family(opponent.name)
            base = base_scenario_dict(family.base_scenario)
            scene = deep_merge(
                base, family.overrides(family.from_unit(rng.random(family.ndim)), base)
            )
        else:
            scene = load_scenario("normal").to_dict()
        return opponent.name, deep_merge(scene, self.overrides)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None:
            seed = self._seed + 7919 * self._reset_count
        self._reset_count += 1
        rng = np.random.default_rng([seed, 17])
        self.current, scene = self._scene(rng)
        self.env.reconfigure(scene)
        return self.env.reset(seed=int(rng.integers(2**31 - 1)), options=options)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.env.step(action)

    def episode_summary(self) -> dict[str, Any]:
        return self.env.episode_summary()

    def close(self) -> None:
        self.env.close()


def mixture_env_fn(
    pool: Sequence[Opponent],
    weights: Mapping[str, float],
    overrides: Mapping[str, Any],
    balanced: bool,
    seed: int,
    max_cycles: int | None,
) -> Any:
    def thunk() -> Any:
        from marl_ribppo.ppo.envs import EpisodeMetrics
        from marl_ribppo.rundir import die_with_parent

        die_with_parent()
        return EpisodeMetrics(
            MixtureEnv(pool, weights, overrides, seed, max_cycles), balanced=balanced
        )

    return thunk


# --------------------------------------------------------------------------- rounds


@dataclass(frozen=True)
class RobustResult:
    out: Path
    rounds_done: int
    ego: Path | None
    """The latest finished round's ego."""


def _robust_v1(saved: dict[str, Any]) -> dict[str, Any]:
    """``robust.json`` version 1 (no ``format_version``) to 2: ``scene``, left out when
    empty, written in (``simulator`` stays out at None: None is no TOML value)."""
    return {"scene": {}, **saved}


ROBUST_FORMAT = register_format(
    RecordFormat(
        "robust-training run",
        2,
        {1: _robust_v1},
        doc="2: every field written out; from 1: `_robust_v1`",
    )
)
"""``robust.json``'s format (`marl_ribppo.formats`)."""


def _check_dir(out: Path, config: RobustConfig) -> None:
    """Refuse a directory of another run (read-only: bad input changes nothing)."""
    path = out / ROBUST_FILE
    if not path.is_file():
        if any(out.glob("round_*")):
            raise ConfigError(f"{out}: has rounds but no {ROBUST_FILE}; use another --out")
        return
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        raise ConfigError(f"{path}: malformed robust-training file") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: malformed robust-training file (not a JSON object)")
    saved = ROBUST_FORMAT.read(raw, str(path))
    mine = config.identity()
    # ``rounds`` may grow: round k's settings do not depend on how many rounds follow it,
    # so a finished run continues with more rounds (its record is updated once it does).
    diffs = [
        k for k in sorted(set(saved) | set(mine)) if k != "rounds" and saved.get(k) != mine.get(k)
    ]
    if diffs:
        raise ConfigError(
            f"{out}: holds a different robust-training run (differs in {', '.join(diffs)}); "
            "resume it with the same settings or choose another --out"
        )
    recorded = saved.get("rounds")
    if isinstance(recorded, int) and config.rounds < recorded:
        raise ConfigError(
            f"{out}: holds a run of {recorded} rounds; --rounds may grow, not shrink "
            f"(got {config.rounds})"
        )


def pool_for(out: Path, round_: int) -> list[Opponent]:
    """The opponents of round ``round_``: IDM, the families, the adversaries and the
    counterexample scenes of the rounds before it."""
    from marl_ribppo.adversary.config import load_adversary_config
    from verification.families import pool_families

    pool = [Opponent("idm", "idm")] + [Opponent("families", f) for f in pool_families()]
    for k in range(1, round_):
        adversary = out / f"round_{k}" / "adversary"
        if (adversary / "checkpoint.pt").is_file():
            config = load_adversary_config(adversary)
            scene = read_toml(adversary / "scenario.toml")
            for i in config.hdvs:
                scene["hdv"][i] |= {
                    "policy": "adversary",
                    "params": {"run": str(adversary.resolve())},
                }
            pool.append(Opponent("adversaries", str(adversary), scene))
        for cx in sorted(
            (out / f"round_{k}" / "campaign" / "counterexamples").glob("cx_?????.json")
        ):
            data = json.loads(cx.read_text(encoding="utf-8"))
            pool.append(Opponent("counterexamples", str(cx), data["scenario"]))
    return pool


def robust_train(config: RobustConfig, out: Path, log: TextIO | None = None) -> RobustResult:
    """Run (or resume) every round (module docstring)."""
    from marl_ribppo.rundir import (
        ROBUST_DIR,
        check_out_kind,
        check_output_dir,
        check_outputs_apart,
        locked,
        record_provenance,
        write_json_atomically,
    )

    stream = log if log is not None else sys.stderr
    if config.backend == "ray":
        from marl_ribppo.remote import require_ray

        require_ray()  # before the directory is written, not when round 1's campaign starts
    check_output_dir(out, "--out")
    check_out_kind(out, ROBUST_DIR)
    if config.init is not None:
        check_outputs_apart([("--out", out)], [("initial ego run", Path(config.init))])
    _check_dir(out, config)
    if config.init is not None:
        from marl_ribppo.ppo.runs import holds_run

        if not holds_run(Path(config.init)):
            raise ConfigError(f"robust.init: {config.init!r} holds no trained run")
        _init_steps(config)
    with locked(out, "robust-training run"):
        record_provenance(out, "robust-train")
        # Written on every start: a resume that grew `rounds` leaves the new count.
        write_json_atomically(out / ROBUST_FILE, ROBUST_FORMAT.stamp(config.identity()), indent=2)
        latest = None
        for k in range(1, config.rounds + 1):
            folder = out / f"round_{k}"
            if (folder / "DONE").is_file():
                latest = folder / "ego"
                continue
            print(f"robust-train: round {k}/{config.rounds}", file=stream, flush=True)
            _round(config, out, k)
            (folder / "DONE").write_text("done\n")
            latest = folder / "ego"
    done = sum(1 for k in range(1, config.rounds + 1) if (out / f"round_{k}" / "DONE").is_file())
    return RobustResult(out, done, latest)


def _round(config: RobustConfig, out: Path, k: int) -> None:
    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.adversary.evaluate import evaluate_adversary
    from marl_ribppo.adversary.runs import adversary_run
    from marl_ribppo.ppo.evaluate import evaluate
    from marl_ribppo.ppo.learners import LEARNERS
    from marl_ribppo.ppo.runs import completed_steps, holds_run, train_run
    from verification.campaign import CampaignConfig, run_campaign

    folder = out / f"round_{k}"
    ego_dir = folder / "ego"
    ego_config = config.ego_config(k, _init_steps(config))
    if not holds_run(ego_dir):
        source = (
            out / f"round_{k - 1}" / "ego"
            if k > 1
            else (Path(config.init) if config.init else None)
        )
        if source is not None:
            ego_dir.mkdir(parents=True, exist_ok=True)
            # Copied under a temporary name and renamed, so that an interruption never
            # leaves a torn checkpoint for the resume to trip over.
            partial = ego_dir / ".checkpoint.pt.copy"
            shutil.copy2(source / "checkpoint.pt", partial)
            os.replace(partial, ego_dir / "checkpoint.pt")
    pool = pool_for(out, k)
    fns = [
        mixture_env_fn(
            pool,
            config.mixture,
            deep_merge(config.scene, ego_config.env_overrides()),
            ego_config.variant.balanced,
            config.seed * 1_000 + 100 * k + i,
            ego_config.max_cycles or None,
        )
        for i in range(ego_config.num_envs)
    ]
    resume = holds_run(ego_dir)
    if not resume or completed_steps(ego_dir, ego_config) < ego_config.total_steps:
        train_run(ego_config, ego_dir, resume=resume, env_fns=fns)
    adversary_dir = folder / "adversary"
    adv = from_mapping(
        AdversaryConfig,
        {
            **config.adversary_train,
            "ego": str(ego_dir),
            "scenario": config.scene_file(out, config.adversary_scenario),
            "hdvs": list(config.adversary_hdvs),
            "total_steps": config.adversary_steps,
            "seed": config.seed + k,
            **({} if config.simulator is None else {"simulator": config.simulator}),
        },
        "robust.adversary_train",
    )
    adv_resume = (adversary_dir / "checkpoint.pt").is_file()
    learner = LEARNERS.lookup("adversary")
    if not adv_resume or learner.completed_steps(adversary_dir, adv) < adv.total_steps:
        adversary_run(adv, adversary_dir, resume=adv_resume)
    from verification.families import get_family

    base = get_family(config.campaign_family).base_scenario
    campaign = CampaignConfig(
        family=config.campaign_family,
        scenario=config.scene_file(out, base) if config.scene else None,
        sampler=config.campaign_sampler,
        budget=config.campaign_budget,
        seed=config.seed + k,
        out=str(folder / "campaign"),
        ego=str(ego_dir),
        workers=config.workers,
        backend=config.backend,
        address=config.address,
        simulator=config.simulator,
    )
    run_campaign(campaign, log=None)
    report = {
        "idm": evaluate(
            ego_dir,
            config.eval_episodes,
            scenario=config.scene_file(out, "normal") if config.scene else None,
            seed=50_000 + k,
        ),
        "adversary": evaluate_adversary(adversary_dir, config.eval_episodes, seed=60_000 + k),
    }
    (folder / "eval.json").write_text(json.dumps(report, indent=2) + "\n")


def _init_steps(config: RobustConfig) -> int:
    """The steps of the run round 1 starts from (0 from scratch)."""
    if config.init is None:
        return 0
    from marl_ribppo.ppo.config import load_run_config
    from marl_ribppo.ppo.runs import completed_steps

    init = Path(config.init)
    saved = load_run_config(init)
    if saved.algo != config.algo:
        raise ConfigError(
            f"robust.init: {init} is a {saved.algo} run, robust.algo is {config.algo}"
        )
    return completed_steps(init, saved)


def config_from_mapping(data: Mapping[str, Any]) -> RobustConfig:
    return from_mapping(RobustConfig, dict(data), "robust")


__all__ = ["MixtureEnv", "RobustConfig", "robust_train"]
