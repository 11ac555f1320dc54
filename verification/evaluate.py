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
from typing import Any

import numpy as np

from marl_ribppo.config import ConfigError, deep_merge
from marl_ribppo.egos import EgoDriver, make_ego
from marl_ribppo.scenario import ScenarioConfig, load_scenario, simulator_overrides
from verification.families import ManoeuvreFamily, base_scenario_dict, get_family
from verification.specs import SpecParams, check_spec, get_spec
from verification.trace import Trace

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
    from marl_ribppo.env.parallel import SHIELD_REASONS, HighwayParallelEnv
    from marl_ribppo.shield import SafetyShield

    if config.external_hdvs:
        raise ConfigError(
            "the falsification scenario has HDV agents (policy 'external'); every HDV must be "
            "scripted"
        )
    env = HighwayParallelEnv(config, render_mode="rgb_array" if render else None)
    shield = SafetyShield(config.shield_params) if config.shield.mode != "off" else None
    continuous = env.is_continuous(EGO)
    obs, infos = env.reset(seed=int(seed))
    ego.reset()
    frames: list[np.ndarray] = []
    if render:
        frames.append(np.asarray(env.render()))
    states = [env.traffic_state()]
    proposed: list[int] = []
    executed: list[int] = []
    reasons: list[str] = []
    targets: list[int] = []
    while EGO in env.agents:
        state = env.traffic_state()
        target = ego_target_lane(env)
        action = ego.act(obs[EGO], infos[EGO], state, target)
        if continuous:
            proposed.append(-1)
            executed.append(-1)
            reasons.append("ok")
        else:
            a = int(action)
            proposed.append(a)
            if shield is not None:
                decision = shield.check(state, a, target_lane=target)
                executed.append(int(decision.action))
                reasons.append(decision.reason.value)
            else:
                executed.append(a)
                reasons.append("ok")
        targets.append(target)
        obs, _, _, _, infos = env.step({EGO: action})
        if shield is not None and not continuous:
            reported = SHIELD_REASONS[infos[EGO]["shield_reason"]].value
            if reported != reasons[-1]:  # pragma: no cover - guards the trace's bookkeeping
                raise RuntimeError(
                    f"the trace's shield decision ({reasons[-1]}) differs from the env's "
                    f"({reported}) at t = {state.time:.1f} s"
                )
        states.append(env.traffic_state())
        if render:
            frames.append(np.asarray(env.render()))
    env.close()
    trace = Trace(
        states=tuple(states),
        proposed=tuple(proposed),
        executed=tuple(executed),
        shield_reason=tuple(reasons),
        target_lane=tuple(targets),
        policy_period=1.0 / config.policy_frequency,
        adversaries=tuple(int(i) + 1 for i in adversaries),
    )
    return trace, frames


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
    return Evaluation(
        robustness=value,
        trace_hash=trace.hash(),
        steps=trace.steps,
        ego_crashed=crash is not None,
        interventions=trace.interventions(),
        detail=result.detail,
        feedback=fb,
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
    return make_ego(request.ego, request.ego_actions, shield)


def run_request(request: EvaluationRequest) -> Evaluation:
    """Run one request (the function campaign workers execute)."""
    config = load_scenario(request.scenario)
    trace, _ = run_episode(
        config, request.seed, request_ego(request, config), adversaries=request.adversaries
    )
    return evaluate_trace(
        trace, request.spec, SpecParams.from_dict(request.spec_params), request.feedback
    )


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
    return EvaluationRequest(
        scenario=config.to_dict(),
        seed=int(seed),
        ego=ego,
        spec=spec,
        spec_params=(spec_params or SpecParams()).to_dict(),
        adversaries=tuple(fam.adversary_indices(base)),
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
