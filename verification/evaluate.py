"""One evaluation: a manoeuvre (a family point or a command sequence) run in the real env.

`evaluate_point` builds the scenario (base scenario + the family's overrides + the ego's
stack), runs one episode with the ego under test, records a `Trace` and returns its
`Evaluation`: the spec's robustness and the trace hash. The same inputs give the same
evaluation, in any process: every random draw of the env comes from the seed, the MPC
starts cold, and the hash rounds the states to 1e-6.

The request/worker split (`EvaluationRequest`, `run_request`) is what campaigns send to
worker processes: a plain picklable record holding the resolved scenario dict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from marl_ribppo.config import ConfigError, deep_merge
from marl_ribppo.egos import EgoDriver, make_ego
from marl_ribppo.scenario import ScenarioConfig, load_scenario, simulator_overrides
from verification.families import ManoeuvreFamily, base_scenario_dict, get_family
from verification.specs import SpecParams, check_spec, get_spec
from verification.trace import Trace

if TYPE_CHECKING:
    from marl_ribppo.env.parallel import HighwayParallelEnv

EGO = "ego_0"


def resolve_base(scenario: str | None, family: ManoeuvreFamily) -> dict[str, Any]:
    """The resolved dict of the base scenario (a shipped name or a TOML path)."""
    if scenario is None or scenario == family.base_scenario:
        return base_scenario_dict(family.base_scenario)
    return load_scenario(scenario).to_dict()


def build_scenario(
    family: str | ManoeuvreFamily,
    point: Mapping[str, float] | Sequence[float] | None = None,
    *,
    commands: Sequence[float] | None = None,
    scenario: str | None = None,
    ego: str = "greedy",
    shield: str = "on",
    front_gap: str | None = None,
    simulator: str | None = None,
) -> ScenarioConfig:
    """The scenario of one evaluation: base + manoeuvre + the ego's stack (+ the
    ``simulator``, when given: None keeps the base scenario's).

    Give either ``point`` (family parameters) or ``commands`` (the first adversary's
    accelerations, one per policy step).
    """
    fam = get_family(family)
    base = resolve_base(scenario, fam)
    if (point is None) == (commands is None):
        raise ConfigError("give exactly one of a family point or a command sequence")
    if commands is not None:
        manoeuvre = fam.command_overrides(commands, base)
    else:
        assert point is not None
        manoeuvre = fam.overrides(fam.point(point), base)
    merged = deep_merge(deep_merge(base, manoeuvre), make_ego(ego).overrides(shield, front_gap))
    return load_scenario(merged, **simulator_overrides(simulator))


def ego_target_lane(env: Any) -> int:
    """The lane the ego's lane controller is heading for, the one the shield checks against
    (`HighwayParallelEnv.ego_target_lane`, also ``infos["ego_0"]["target_lane"]``)."""
    return int(env.ego_target_lane())


class EnvPool:
    """The idle envs of this process that batched episodes left, by everything
    `HighwayParallelEnv.reconfigure` must keep equal (and the road, which a scene of a
    batch cannot change): an episode of a batch takes one that fits its scenario and
    `run_episodes` gives it back with the trace, so a campaign builds an env (about 8 ms,
    mostly the ego's MPC and observation builders) once per batch slot rather than once per
    evaluation. `reset` from a seed starts the same episode in a reused env as in a new one
    (cold MPC, fresh stack and statistics); the pooled and unpooled traces are tested equal.
    """

    LIMIT = 256
    """Idle envs kept at most (the rest are closed)."""

    def __init__(self) -> None:
        self._idle: dict[str, list[HighwayParallelEnv]] = {}
        self._count = 0

    @staticmethod
    def key(config: ScenarioConfig) -> str:
        from marl_ribppo.env.parallel import HighwayParallelEnv

        kept = tuple(getattr(config, k) for k in HighwayParallelEnv.SAME_FOR_RECONFIGURE)
        ego = (config.ego.action, config.ego.observation, config.ego.front_gap_constraint)
        road = (config.road_length, config.speed_limit, config.simulator)
        return repr((kept, ego, config.external_hdvs, road))

    def take(self, config: ScenarioConfig) -> HighwayParallelEnv:
        """An env of ``config``: an idle one reconfigured, or a new one."""
        from marl_ribppo.env.parallel import HighwayParallelEnv

        idle = self._idle.get(self.key(config))
        if idle:
            self._count -= 1
            env = idle.pop()
            env.reconfigure(config)
            return env
        return HighwayParallelEnv(config)

    def give(self, env: HighwayParallelEnv) -> None:
        """Keep ``env`` for a later episode (or close it when the pool is full)."""
        if self._count >= self.LIMIT:
            env.close()
            return
        self._idle.setdefault(self.key(env.config), []).append(env)
        self._count += 1

    def clear(self) -> None:
        """Close and forget every idle env."""
        for envs in self._idle.values():
            for env in envs:
                env.close()
        self._idle.clear()
        self._count = 0


ENV_POOL = EnvPool()
"""This process's pool (`run_episodes` draws on it)."""


class _Episode:
    """One evaluation episode, stepped one policy step at a time (`run_episode`), or in
    two halves around the simulation frames when it is one scene of a batch
    (``batch``: the `BatchSim` and the scene's row; `run_episodes`, whose envs come from
    ``pool``)."""

    def __init__(
        self,
        config: ScenarioConfig,
        seed: int,
        ego: EgoDriver,
        adversaries: Sequence[int],
        render: bool,
        batch: tuple[Any, int] | None = None,
        pool: EnvPool | None = None,
    ) -> None:
        from marl_ribppo.env.parallel import HighwayParallelEnv
        from marl_ribppo.shield import SafetyShield

        if config.external_hdvs:
            raise ConfigError(
                "the falsification scenario has HDV agents (policy 'external'); every HDV "
                "must be scripted"
            )
        self.config = config
        if batch is not None:
            from marl_ribppo.env.vector import join_batch

            self.env = env = pool.take(config) if pool is not None else HighwayParallelEnv(config)
            join_batch(env, *batch)
        else:
            self.env = env = HighwayParallelEnv(config, render_mode="rgb_array" if render else None)
        self.shield = SafetyShield(config.shield_params) if config.shield.mode != "off" else None
        self.continuous = env.is_continuous(EGO)
        self.adversaries = adversaries
        self.render = render
        self.obs, self.infos = env.reset(seed=int(seed))
        self.ego = ego
        ego.reset()
        self.frames: list[np.ndarray] = []
        if render:
            self.frames.append(np.asarray(env.render()))
        self.states = [env.traffic_state()]
        self.proposed: list[int] = []
        self.executed: list[int] = []
        self.reasons: list[str] = []
        self.targets: list[int] = []

    @property
    def live(self) -> bool:
        return EGO in self.env.agents

    def _decide(self, action: Any = None) -> Any:
        """The ego's action at the current state (``action`` when the batch chose it
        already), with the shield's decision recorded."""
        state = self.env.traffic_state()
        target = ego_target_lane(self.env)
        if action is None:
            action = self.ego.act(self.obs[EGO], self.infos[EGO], state, target)
        if self.continuous:
            self.proposed.append(-1)
            self.executed.append(-1)
            self.reasons.append("ok")
        else:
            a = int(action)
            self.proposed.append(a)
            if self.shield is not None:
                decision = self.shield.check(state, a, target_lane=target)
                self.executed.append(int(decision.action))
                self.reasons.append(decision.reason.value)
            else:
                self.executed.append(a)
                self.reasons.append("ok")
        self.targets.append(target)
        self._time = state.time
        return action

    def _record(self, outputs: tuple[Any, ...]) -> None:
        from marl_ribppo.env.parallel import SHIELD_REASONS

        self.obs, _, _, _, self.infos = outputs
        if self.shield is not None and not self.continuous:
            reported = SHIELD_REASONS[self.infos[EGO]["shield_reason"]].value
            if reported != self.reasons[-1]:  # pragma: no cover - guards the bookkeeping
                raise RuntimeError(
                    f"the trace's shield decision ({self.reasons[-1]}) differs from the env's "
                    f"({reported}) at t = {self._time:.1f} s"
                )
        self.states.append(self.env.traffic_state())
        if self.render:
            self.frames.append(np.asarray(self.env.render()))

    def step(self) -> None:
        """One policy step of an episode on its own simulator."""
        self._record(self.env.step({EGO: self._decide()}))

    def step_begin(self, action: Any = None) -> None:
        """The first half of a batched step (the ego's MPC solve left to the batch)."""
        self.env.step_begin({EGO: self._decide(action)})

    def step_end(self) -> None:
        """The second half of a batched step, once the batch's frames are simulated."""
        self._record(self.env.step_end())

    def trace(self, pool: EnvPool | None = None) -> Trace:
        """The episode's trace; its env goes back to ``pool`` (closed without one)."""
        if pool is None:
            self.env.close()
        else:
            pool.give(self.env)
        return Trace(
            states=tuple(self.states),
            proposed=tuple(self.proposed),
            executed=tuple(self.executed),
            shield_reason=tuple(self.reasons),
            target_lane=tuple(self.targets),
            policy_period=1.0 / self.config.policy_frequency,
            adversaries=tuple(int(i) + 1 for i in self.adversaries),
        )


def run_episode(
    config: ScenarioConfig,
    seed: int,
    ego: EgoDriver,
    *,
    adversaries: Sequence[int] = (),
    render: bool = False,
) -> tuple[Trace, list[np.ndarray]]:
    """Run one episode of ``config`` with ``ego``; returns the trace (and frames if asked).

    ``adversaries`` are HDV indices of the scenario (stored as rows, index + 1).
    """
    episode = _Episode(config, seed, ego, adversaries, render)
    while episode.live:
        episode.step()
    return episode.trace(), episode.frames


def _batched_actions(live: Sequence[_Episode]) -> list[Any]:
    """The actions of the episodes whose ego decides for many at once (a trained run's
    greedy policy: one forward pass for all the episodes it drives), None for the others."""
    actions: list[Any] = [None] * len(live)
    groups: dict[int, list[int]] = {}
    for i, episode in enumerate(live):
        if getattr(episode.ego, "batches", False):
            groups.setdefault(id(episode.ego), []).append(i)
    for rows in groups.values():
        ego = live[rows[0]].ego
        obs = [live[i].obs[EGO] for i in rows]
        infos = [live[i].infos[EGO] for i in rows]
        for i, action in zip(rows, ego.act_batch(obs, infos), strict=True):  # type: ignore[attr-defined]
            actions[i] = action
    return actions


def run_episodes(
    items: Sequence[tuple[ScenarioConfig, int, EgoDriver, Sequence[int]]],
    pool: EnvPool | None = ENV_POOL,
) -> list[Trace]:
    """The traces of several episodes ``(config, seed, ego, adversaries)``.

    Episodes on the numpy simulator that share a road and a vehicle count run in lockstep
    as the scenes of one `marl_ribppo.sim.BatchSim`: every live episode decides and gives
    its commands (`HighwayParallelEnv.step_begin`), the ego MPCs of all of them are solved
    in one call (`marl_ribppo.mpc.solve_many`), the frames of all scenes are simulated at
    once, and every episode observes and records (`step_end`). Each trace is the one
    `run_episode` gives for the same inputs (an episode's numbers do not depend on the
    others of the batch); the others run one by one. The batches' envs come from ``pool``
    and go back to it (None: built for the call and closed after it).
    """
    from marl_ribppo.env.vector import batch_for, batch_key, step_scenes

    traces: list[Trace | None] = [None] * len(items)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, (config, seed, ego, adversaries) in enumerate(items):
        key = batch_key(config)
        if key is None:
            traces[i] = run_episode(config, seed, ego, adversaries=adversaries)[0]
        else:
            groups.setdefault(key, []).append(i)
    for members in groups.values():
        first = items[members[0]][0]
        sim = batch_for(first, len(members))
        episodes = [_Episode(*items[i], False, (sim, b), pool) for b, i in enumerate(members)]
        while True:
            live = [episode for episode in episodes if episode.live]
            if not live:
                break
            step_scenes(
                sim, live, [e.env for e in live], _batched_actions(live), first.frames_per_step
            )
        for i, episode in zip(members, episodes, strict=True):
            traces[i] = episode.trace(pool)
    return [t for t in traces if t is not None]


@dataclass(frozen=True)
class Evaluation:
    """The outcome of one evaluation."""

    robustness: float
    """The spec's robustness (< 0: a counterexample)."""
    trace_hash: str
    """sha256 of the trace's states rounded to 1e-6."""
    steps: int
    """Policy steps the episode ran."""
    ego_crashed: bool
    interventions: int
    """Steps at which the shield replaced the ego's action."""
    detail: dict[str, Any] = field(default_factory=dict)
    """What decided the spec (JSON-ready)."""
    feedback: dict[str, list[float]] | None = None
    """The closed-loop trajectories an optimising sampler reads (``cvxpy``), else None."""
    own_breaks: int = 0
    """Recorded states at which the ego broke the RSS invariant by its own doing
    (`marl_ribppo.rss_monitor.rss_invariant`), whatever the spec."""

    @property
    def failed(self) -> bool:
        return self.robustness < 0.0

    def to_record(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "robustness": self.robustness,
            "failed": self.failed,
            "trace_hash": self.trace_hash,
            "steps": self.steps,
            "ego_crashed": self.ego_crashed,
            "interventions": self.interventions,
            "detail": self.detail,
            "own_breaks": self.own_breaks,
        }
        if self.feedback is not None:
            out["feedback"] = self.feedback
        return out


def feedback_of(trace: Trace, adversary_row: int) -> dict[str, list[float]]:
    """The trajectories the cvxpy sampler re-plans against (one entry per state)."""
    st = trace.stacked
    return {
        "ego_x": [float(v) for v in st.x[:, 0]],
        "hdv_x": [float(v) for v in st.x[:, adversary_row]],
        "hdv_v": [float(v) for v in st.vx[:, adversary_row]],
        "hdv_ax": [float(v) for v in st.ax[:, adversary_row]],
        "length": [float(st.length[0, 0]), float(st.length[0, adversary_row])],
    }


def evaluate_trace(
    trace: Trace, spec: str, spec_params: SpecParams | None = None, feedback: bool = False
) -> Evaluation:
    result = check_spec(trace, spec, spec_params)
    crash = trace.ego_crash_step
    fb = None
    if feedback and trace.adversaries:
        fb = feedback_of(trace, trace.adversaries[0])
    value = float(result.robustness)
    if not math.isfinite(value):  # pragma: no cover - every spec caps its value
        raise RuntimeError(f"spec {spec} returned a non-finite robustness {value}")
    from marl_ribppo.rss_monitor import rss_invariant

    return Evaluation(
        robustness=value,
        trace_hash=trace.hash(),
        steps=trace.steps,
        ego_crashed=crash is not None,
        interventions=trace.interventions(),
        detail=result.detail,
        feedback=fb,
        own_breaks=rss_invariant(trace).own_breaks,
    )


@dataclass(frozen=True)
class EvaluationRequest:
    """Everything a worker needs for one evaluation (plain, picklable data)."""

    scenario: dict[str, Any]
    """The resolved scenario dict (manoeuvre and ego stack included)."""
    seed: int
    ego: str
    spec: str
    spec_params: dict[str, Any]
    adversaries: tuple[int, ...]
    feedback: bool = False
    ego_actions: dict[str, list[int]] | None = None
    """The recorded proposals and executed actions of a ``recorded`` ego."""


def request_ego(request: EvaluationRequest, config: ScenarioConfig) -> EgoDriver:
    """The request's ego (a recorded one checks its proposals with the scene's shield)."""
    from marl_ribppo.shield import SafetyShield

    shield = SafetyShield(config.shield_params) if config.shield.mode != "off" else None
    return make_ego(request.ego, request.ego_actions, shield, seed=request.seed)


def run_request(request: EvaluationRequest) -> Evaluation:
    """Run one request (the function campaign workers execute)."""
    config = load_scenario(request.scenario)
    trace, _ = run_episode(
        config, request.seed, request_ego(request, config), adversaries=request.adversaries
    )
    return evaluate_trace(
        trace, request.spec, SpecParams.from_dict(request.spec_params), request.feedback
    )


def run_requests(requests: Sequence[EvaluationRequest]) -> list[Evaluation]:
    """Run several requests; those on the numpy simulator as one batch (`run_episodes`).
    Each evaluation is the one `run_request` gives."""
    configs = [load_scenario(r.scenario) for r in requests]
    traces = run_episodes(
        [
            (config, r.seed, request_ego(r, config), r.adversaries)
            for r, config in zip(requests, configs, strict=True)
        ]
    )
    return [
        evaluate_trace(trace, r.spec, SpecParams.from_dict(r.spec_params), r.feedback)
        for r, trace in zip(requests, traces, strict=True)
    ]


def batchable(request: EvaluationRequest) -> bool:
    """Whether the request runs on the numpy simulator (so can join a batch)."""
    return str(request.scenario.get("simulator", "highway")) == "numpy"


def make_request(
    family: str | ManoeuvreFamily,
    point: Mapping[str, float] | Sequence[float] | None = None,
    *,
    commands: Sequence[float] | None = None,
    scenario: str | None = None,
    seed: int = 0,
    ego: str = "greedy",
    shield: str = "on",
    spec: str = "not_at_fault",
    spec_params: SpecParams | None = None,
    feedback: bool = False,
    front_gap: str | None = None,
    simulator: str | None = None,
) -> EvaluationRequest:
    """The request of one evaluation (validates every input first)."""
    fam = get_family(family)
    get_spec(spec)
    config = build_scenario(
        fam,
        point,
        commands=commands,
        scenario=scenario,
        ego=ego,
        shield=shield,
        front_gap=front_gap,
        simulator=simulator,
    )
    base = resolve_base(scenario, fam)
    rows = fam.adversary_indices(base) if point is None else fam.rows_at(fam.point(point), base)
    return EvaluationRequest(
        scenario=config.to_dict(),
        seed=int(seed),
        ego=ego,
        spec=spec,
        spec_params=(spec_params or SpecParams()).to_dict(),
        adversaries=tuple(rows),
        feedback=feedback,
    )


def evaluate_point(
    family: str | ManoeuvreFamily,
    point: Mapping[str, float] | Sequence[float],
    scenario: str | None = None,
    seed: int = 0,
    ego: str = "greedy",
    shield: str = "on",
    spec: str = "not_at_fault",
    spec_params: SpecParams | None = None,
) -> Evaluation:
    """Run the family's manoeuvre at ``point`` once and evaluate ``spec`` on the trace.

    ``scenario`` defaults to the family's base scenario; ``ego`` is ``"greedy"`` or a run
    directory; ``shield`` is ``"on"`` or ``"off"``. Deterministic for the same inputs.
    """
    request = make_request(
        family,
        point,
        scenario=scenario,
        seed=seed,
        ego=ego,
        shield=shield,
        spec=spec,
        spec_params=spec_params,
    )
    return run_request(request)


def evaluate_commands(
    family: str | ManoeuvreFamily,
    commands: Sequence[float],
    scenario: str | None = None,
    seed: int = 0,
    ego: str = "greedy",
    shield: str = "on",
    spec: str = "not_at_fault",
    spec_params: SpecParams | None = None,
) -> Evaluation:
    """As `evaluate_point`, with the first adversary replaying ``commands`` [m/s^2]."""
    request = make_request(
        family,
        commands=commands,
        scenario=scenario,
        seed=seed,
        ego=ego,
        shield=shield,
        spec=spec,
        spec_params=spec_params,
    )
    return run_request(request)


def on_simulator(request: EvaluationRequest, simulator: str) -> EvaluationRequest:
    """The same request with its scene stepped by ``simulator`` (``highway`` / ``numpy``)."""
    import dataclasses

    return dataclasses.replace(
        request, scenario={**request.scenario, **simulator_overrides(simulator)}
    )


def trace_of(request: EvaluationRequest, render: bool = False) -> tuple[Trace, list[np.ndarray]]:
    """The full trace of a request (for plots, replays and GIFs)."""
    config = load_scenario(request.scenario)
    return run_episode(
        config,
        request.seed,
        request_ego(request, config),
        adversaries=request.adversaries,
        render=render,
    )
