"""Falsification campaigns: a sampler, parallel evaluations, a resumable record, a report.

`run_campaign` (``python -m verification falsify ...``, or ``marl-ribppo falsify``) asks
the sampler for proposals, evaluates them in worker processes, appends every evaluation to
``DIR/evaluations.jsonl`` as it completes (one JSON object per line, flushed), writes every
counterexample (up to ``max_counterexamples``) to ``DIR/counterexamples/cx_<index>.json``
as soon as it is found, and when the budget is spent shrinks each counterexample and
writes ``DIR/report.md`` with its plots.

Determinism and resuming
    Every evaluation of a campaign uses the campaign's ``seed`` for the scene (the initial
    positions and speeds), so the robustness is a function of the manoeuvre alone, and the
    sampler is a deterministic function of its seed and the outcomes it is told. A
    campaign started again with the same configuration in the same DIR reads
    ``evaluations.jsonl``, replays the recorded outcomes into a fresh sampler (checking
    that it proposes the recorded points), and evaluates only what is missing. Proposals
    are told in proposal order, whatever order the workers finish in, so the number of
    workers may differ between runs. ``DIR/campaign.json`` holds the configuration; a
    different one (other than workers, backend and progress) is refused with one
    `ConfigError` line, and nothing in DIR is touched.

Shrinking
    A counterexample ``x`` of a family is moved towards the family's benign point ``b``
    along the segment ``x + t (b - x)``: bisection on ``t`` (``shrink_steps`` evaluations
    after checking ``b`` itself) keeps the largest ``t`` found that still fails. A command
    sequence is shrunk towards the nominal sequence the same way. The shrunk counterexample
    is written beside the original as ``cx_<index>_shrunk.json``; shrinking evaluations are
    not part of the budget or of ``evaluations.jsonl``.

Simulators
    ``simulator`` (``--simulator``; None: as the base scenario says) is the scenario key every
    evaluation runs with, and part of the identity (the simulator the evaluations run on,
    however it was chosen; left out of ``campaign.json`` on highway-env, the default). A
    campaign on the numpy simulator re-runs, once the search and the shrinking are done,
    every counterexample file on highway-env, the reference (`rerun_on_reference`: the
    same scene, seed, ego and spec with ``simulator = "highway"``), and records both
    verdicts in ``DIR/highway_rerun.json``, in ``report.md`` and on the log
    (`rerun_line`: ``re-run on highway-env: K of M counterexamples fail there too``).

Workers
    ``workers = 1`` evaluates in-process; more use a ``ProcessPoolExecutor`` (forked on
    Linux, all workers started before any sampler thread), or Ray tasks with
    ``backend = "ray"``: on a local instance of ``workers`` CPUs, or on the cluster at
    ``address``; the tasks carry the scenario and the trained runs by value
    (`verification.remote`), so nodes need not share the disk. A clear error when Ray is
    not installed or the cluster cannot be reached.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TextIO

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, check_bounds, from_mapping, param
from marl_ribppo.egos import SHIELD_SWITCH, make_ego
from marl_ribppo.formats import RecordFormat, register_format
from marl_ribppo.rundir import (
    CAMPAIGN_DIR,
    check_out_kind,
    check_output_dir,
    check_outputs_apart,
    die_with_parent,
    locked,
    record_provenance,
    write_json_atomically,
)
from marl_ribppo.scenario import SIMULATORS, scenario_digest
from verification.evaluate import (
    Evaluation,
    EvaluationRequest,
    batchable,
    make_request,
    on_simulator,
    resolve_base,
    run_request,
    run_requests,
)
from verification.families import (
    ManoeuvreFamily,
    explicit_family_params,
    get_family,
    record_family_params,
)
from verification.replay import counterexample_record, load_counterexample, write_counterexample
from verification.report import failure_rate, own_break_rate, plot_trace, write_report
from verification.samplers import (
    Outcome,
    Proposal,
    Sampler,
    make_sampler,
    sampler_class,
    sampler_params,
)
from verification.specs import SpecParams, get_spec

FloatArray = NDArray[np.float64]
CAMPAIGN_FILE = "campaign.json"
EVALUATIONS_FILE = "evaluations.jsonl"
COUNTEREXAMPLES_DIR = "counterexamples"
RUNTIME_FIELDS = ("out", "workers", "backend", "address", "progress_every")
"""Fields that may change when a campaign is resumed."""
HIGHWAY_RERUN_FILE = "highway_rerun.json"
REFERENCE = "highway"
"""The reference simulator: a campaign on another re-runs its counterexamples on it."""


@dataclass(frozen=True)
class CampaignConfig:
    """One falsification campaign (``falsify``'s flags)."""

    family: str = param("cut_in", doc="manoeuvre family")
    adversary: str | None = param(
        None, doc="the trained adversary run of --family adversary (its scene is the box)"
    )
    family_params: dict[str, Any] = param(
        default_factory=dict, doc="the family's parameters (free: --family-param NAME=VALUE)"
    )
    sampler: str = param("random", doc="sampler")
    budget: int = param(100, lo=1, hi=10_000_000, doc="evaluations")
    seed: int = param(0, lo=0, doc="seed of the sampler and of the scene")
    out: str = param("falsify_out", doc="campaign directory")
    scenario: str | None = param(None, doc="base scenario (default: the family's)")
    spec: str = param("not_at_fault", doc="spec whose robustness is minimised")
    shield: str = param("on", choices=SHIELD_SWITCH, doc="the ego's shield and gap constraint")
    front_gap: str | None = param(
        None, choices=(None, *SHIELD_SWITCH), doc="the MPC's gap constraint alone (None: as shield)"
    )
    ego: str = param("greedy", doc="'greedy' or a trained run directory")
    workers: int = param(1, lo=1, hi=512, doc="worker processes")
    backend: str = param("process", choices=("process", "ray"), doc="how workers run")
    address: str | None = param(
        None, doc="with backend ray, the cluster's address (None: a local Ray of --workers CPUs)"
    )
    max_counterexamples: int = param(10, lo=0, hi=100_000, doc="counterexamples written")
    shrink_steps: int = param(8, lo=0, hi=60, doc="bisection steps per shrink")
    progress_every: int = param(10, lo=1, doc="evaluations per progress line")
    spec_params: dict[str, Any] = param(default_factory=dict, doc="SpecParams fields")
    sampler_params: dict[str, Any] = param(
        default_factory=dict, doc="the sampler's parameters (--sampler-param NAME=VALUE)"
    )
    simulator: str | None = param(
        None,
        choices=(None, *SIMULATORS),
        doc="what steps the road: highway or numpy (None: as the scenario says)",
    )

    def __post_init__(self) -> None:
        check_bounds(self, "campaign")
        # Written out in full, so that the campaign's record reads back the same way when
        # a default changes (`verification.families.record_family_params`).
        object.__setattr__(
            self, "family_params", explicit_family_params(self.family, self.family_params)
        )

    def _base(self) -> dict[str, Any]:
        """The resolved base scenario."""
        return resolve_base(self.scenario, self.get_family())

    def get_family(self) -> ManoeuvreFamily:
        """The campaign's family (its parameters applied)."""
        return get_family(self.family, self.adversary, self.family_params)

    def effective_simulator(self, base: Mapping[str, Any] | None = None) -> str:
        """The simulator the evaluations run on: ``simulator``, or the base scenario's
        (``base``, resolved here when not given)."""
        if self.simulator is not None:
            return self.simulator
        return str((base if base is not None else self._base()).get("simulator", "highway"))

    def identity(self) -> dict[str, Any]:
        """The fields that define the campaign's results (what resuming must match); the
        simulator is the one the evaluations run on, however it was chosen."""
        data = dataclasses.asdict(self)
        base = self._base()
        data["simulator"] = self.effective_simulator(base)
        data["scenario_sha256"] = scenario_digest(base)
        data[ROBUSTNESS_MARGIN] = SpecParams.from_dict(self.spec_params).robustness
        return {k: v for k, v in data.items() if k not in RUNTIME_FIELDS}

    def validate(self) -> None:
        """Check names and combinations, with the nearest valid name in each error."""
        if self.address is not None and self.backend != "ray":
            raise ConfigError("--address: only with --backend ray")
        family = self.get_family()
        cls = sampler_class(self.sampler)
        cls.check_family(family)
        get_spec(self.spec)
        SpecParams.from_dict(self.spec_params)
        sampler_params(cls.name, self.sampler_params)
        base = resolve_base(self.scenario, family)
        family.overrides(family.benign_point(), base)  # the scenario has the adversaries
        make_ego(self.ego).overrides(self.shield, self.front_gap)


@dataclass(frozen=True)
class CampaignResult:
    """What a campaign did."""

    out: Path
    evaluations: int
    failures: int
    first_failure: int | None
    """Index of the first failing evaluation (0-based), None without one."""
    min_robustness: float
    counterexamples: tuple[Path, ...]
    shrunk: tuple[Path, ...]
    failure_rate: dict[str, Any] | None
    finished: bool
    """Whether the budget was spent (or the sampler was done); False when interrupted."""
    report: Path | None
    seconds: float
    new_evaluations: int
    highway_rerun: tuple[dict[str, Any], ...] | None = None
    """A campaign on the numpy simulator: every counterexample file re-run on highway-env
    (`rerun_on_reference`); None on highway-env, or before the campaign finished."""
    own_breaks_per_1000_steps: float = math.nan
    """The ego's own breaks of the RSS invariant per 1,000 policy steps, over every
    evaluation (records written before the monitor count none)."""

    @property
    def evaluations_per_second(self) -> float:
        return self.new_evaluations / self.seconds if self.seconds > 0 else math.nan


# --------------------------------------------------------------------------- workers


def _warm_up(_: int) -> int:
    """Imports and compiles what an evaluation needs (run once per worker)."""
    import marl_ribppo.env.parallel  # noqa: F401
    from marl_ribppo.mpc import LongitudinalMPC, MPCParams

    LongitudinalMPC(MPCParams())
    time.sleep(0.05)  # keep this worker busy so that the pool starts the others too
    return 0


class WorkerPool:
    """Evaluate requests in-process, in worker processes, or as Ray tasks (by value:
    `verification.remote`), on a local Ray instance or on the cluster at ``address``."""

    def __init__(self, workers: int, backend: str, address: str | None = None) -> None:
        self.workers = workers
        self.backend = backend
        self.executor: ProcessPoolExecutor | None = None
        self._ray: Any = None
        self._started_ray = False
        self._packed: dict[tuple[str, ...], Any] = {}
        if backend == "ray":
            self._start_ray(address)
        elif workers > 1:
            import multiprocessing

            method = "fork" if sys.platform.startswith("linux") else "spawn"
            self.executor = ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context(method),
                initializer=die_with_parent,
            )
            list(self.executor.map(_warm_up, range(workers)))

    def _start_ray(self, address: str | None) -> None:
        from marl_ribppo.remote import connect_ray
        from verification.remote import run_packed

        self._ray, self._started_ray = connect_ray(self.workers, address)
        self._remote = self._ray.remote(num_cpus=1)(run_packed)

    def _runs_ref(self, request: EvaluationRequest) -> Any:
        """The object-store reference of the runs ``request`` names, packed once."""
        from verification.remote import pack_runs, run_paths

        key = tuple(run_paths(request))
        if key not in self._packed:
            self._packed[key] = self._ray.put(pack_runs(request))
        return self._packed[key]

    def run(self, requests: Sequence[EvaluationRequest]) -> Iterator[tuple[int, Evaluation]]:
        """(position, evaluation) for every request, in completion order."""
        if self._ray is not None:
            yield from self._run_ray(requests)
            return
        batched = [i for i, r in enumerate(requests) if batchable(r)]
        single = [i for i, r in enumerate(requests) if not batchable(r)]
        if self.executor is None:
            for i in single:
                yield i, run_request(requests[i])
            if batched:
                yield from zip(batched, run_requests([requests[i] for i in batched]), strict=True)
            return
        # Requests on the numpy simulator go in one batch per worker, the others one by one.
        chunks = [batched[k :: self.workers] for k in range(self.workers)]
        futures: dict[Future[Any], list[int]] = {
            self.executor.submit(run_requests, [requests[i] for i in chunk]): chunk
            for chunk in chunks
            if chunk
        }
        futures.update({self.executor.submit(run_request, requests[i]): [i] for i in single})
        pending_f = set(futures)
        while pending_f:
            done_f, pending_f = wait(pending_f, return_when=FIRST_COMPLETED)
            for f in sorted(done_f, key=lambda fut: futures[fut][0]):
                result = f.result()
                yield from zip(
                    futures[f], result if isinstance(result, list) else [result], strict=True
                )

    def _run_ray(self, requests: Sequence[EvaluationRequest]) -> Iterator[tuple[int, Evaluation]]:
        """At most ``workers`` tasks in flight (on a cluster too: ``--workers`` is the
        campaign's parallelism, whatever the cluster holds)."""
        from marl_ribppo.remote import in_flight

        def submit(item: tuple[int, EvaluationRequest]) -> Any:
            return self._remote.remote(item[1], self._runs_ref(item[1]))

        for (i, _), evaluation in in_flight(self._ray, enumerate(requests), submit, self.workers):
            yield i, evaluation

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None
        if self._started_ray:
            self._ray.shutdown()
            self._started_ray = False


# --------------------------------------------------------------------------- records


def _read_records(path: Path) -> tuple[dict[int, dict[str, Any]], bool]:
    """The recorded evaluations by index, and whether the file ends in a broken line."""
    if not path.is_file():
        return {}, False
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    records: dict[int, dict[str, Any]] = {}
    broken_tail = False
    for n, line in enumerate(lines):
        text = line.strip()
        if not text:
            continue
        try:
            rec = json.loads(text)
            index = int(rec["index"])
            float(rec["robustness"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            if n == len(lines) - 1 and not line.endswith("\n"):
                broken_tail = True  # an interrupted write: the evaluation is redone
                continue
            raise ConfigError(f"{path}:{n + 1}: malformed evaluation record") from None
        records[index] = rec
    return records, broken_tail


def _same(a: Sequence[float] | None, b: Sequence[float] | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return len(a) == len(b) and bool(np.allclose(a, b, rtol=1e-9, atol=1e-12))


def _proposal_of(record: Mapping[str, Any], names: Sequence[str]) -> Proposal:
    point = record.get("point")
    return Proposal(
        point=None if point is None else tuple(float(point[k]) for k in names),
        commands=None if record.get("commands") is None else tuple(record["commands"]),
        log_weight=record.get("log_weight"),
    )


class Campaign:
    """The state of one campaign run (see `run_campaign`)."""

    def __init__(self, config: CampaignConfig, log: TextIO | None) -> None:
        config.validate()
        self.config = config
        self.log = log
        self.family = config.get_family()
        self.base = resolve_base(config.scenario, self.family)
        self.spec_params = SpecParams.from_dict(config.spec_params)
        self.out = Path(config.out)
        self.cx_dir = self.out / COUNTEREXAMPLES_DIR
        self.feedback = sampler_class(config.sampler).needs_feedback
        self.simulator = config.effective_simulator()
        self.nominal: list[float] | None = None
        """The nominal command sequence of a command-proposing sampler, once it has one."""

    def make_sampler(self) -> Sampler:
        """A fresh sampler, with the campaign's parameters and the scenario's policy period."""
        c = self.config
        period = 1.0 / float(self.base.get("policy_frequency", 2))
        return make_sampler(c.sampler, self.family, c.budget, c.seed, c.sampler_params, period)

    # ------------------------------------------------------------------ requests

    def request(self, proposal: Proposal) -> EvaluationRequest:
        point = None
        if proposal.point is not None:
            point = dict(zip(self.family.names, proposal.point, strict=True))
        return campaign_request(
            self.config, self.family, self.spec_params, point, proposal.commands, self.feedback
        )

    def record(self, index: int, proposal: Proposal, evaluation: Evaluation) -> dict[str, Any]:
        rec: dict[str, Any] = {"index": index}
        rec["point"] = (
            None
            if proposal.point is None
            else dict(zip(self.family.names, (float(v) for v in proposal.point), strict=True))
        )
        rec["commands"] = (
            None if proposal.commands is None else [float(v) for v in proposal.commands]
        )
        rec["log_weight"] = proposal.log_weight
        rec.update(evaluation.to_record())
        return rec

    # ------------------------------------------------------------------ counterexamples

    def cx_path(self, index: int, shrunk: bool = False) -> Path:
        return self.cx_dir / f"cx_{index:05d}{'_shrunk' if shrunk else ''}.json"

    def write_cx(
        self,
        index: int,
        proposal: Proposal,
        request: EvaluationRequest,
        evaluation: Evaluation,
        shrunk_from: Mapping[str, Any] | None = None,
    ) -> Path:
        c = self.config
        params = None
        if proposal.point is not None:
            params = dict(zip(self.family.names, proposal.point, strict=True))
        record = counterexample_record(
            request,
            evaluation,
            scenario_name=str(self.base.get("name")),
            family=self.family.id,
            shield=c.shield,
            parameters=params,
            commands=None if proposal.commands is None else list(proposal.commands),
            nominal_commands=self.nominal if proposal.commands is not None else None,
            campaign={"sampler": c.sampler, "budget": c.budget, "seed": c.seed, "index": index},
            adversary_run=c.adversary,
            shrunk_from=shrunk_from,
            family_params=c.family_params,
        )
        return write_counterexample(self.cx_path(index, shrunk_from is not None), record)

    def _say(self, text: str) -> None:
        if self.log is not None:
            print(text, file=self.log, flush=True)


NUMPY_BATCH = 16
"""Evaluations a worker runs as one batch on the numpy simulator (`run_requests`)."""

ROBUSTNESS_MARGIN = "robustness_margin"
"""The identity's key for the specs' robustness margin (`SpecParams.robustness`)."""


def recorded_margin(config: CampaignConfig) -> CampaignConfig:
    """``config`` with the robustness margin its directory's campaign was recorded with,
    unless the margin is given (``--spec-param robustness=...``): a resumed campaign goes
    on computing its robustness as its records do. Otherwise ``config`` itself."""
    path = Path(config.out) / CAMPAIGN_FILE
    if "robustness" in config.spec_params or not path.is_file():
        return config
    try:
        saved = read_campaign_file(path)
    except (OSError, ValueError, ConfigError):
        return config  # `_check_dir` reports it
    margin = saved.get(ROBUSTNESS_MARGIN)
    if margin is None or margin == SpecParams.from_dict(config.spec_params).robustness:
        return config
    return dataclasses.replace(config, spec_params={**config.spec_params, "robustness": margin})


SCENARIO_DIGEST = "scenario_sha256"
"""The identity's key for the digest of the resolved base scenario, so that a campaign
whose scenario file was edited is not resumed as if it were the same."""


def _check_dir(out: Path, config: CampaignConfig) -> bool:
    """True when DIR holds this campaign already; a `ConfigError` when it holds another."""
    path = out / CAMPAIGN_FILE
    if not path.is_file():
        if (out / EVALUATIONS_FILE).exists():
            raise ConfigError(
                f"{out}: has {EVALUATIONS_FILE} but no {CAMPAIGN_FILE}; use another --out"
            )
        return False
    saved, version = _read_campaign(path)
    mine = json.loads(json.dumps(config.identity()))
    if version == 1 and SCENARIO_DIGEST in saved:
        mine[SCENARIO_DIGEST] = _scenario_digest_v1(config._base())  # its digest's rule
    keys = set(saved) | set(mine)
    if SCENARIO_DIGEST not in saved:
        keys.discard(SCENARIO_DIGEST)  # recorded before campaigns kept the scenario's digest
    diffs = [
        f"{k} {saved.get(k)!r} -> {mine.get(k)!r}"
        if k != SCENARIO_DIGEST
        else "the scenario's content changed since the campaign started "
        f"(sha256 {str(saved.get(k))[:12]} -> {str(mine.get(k))[:12]})"
        for k in sorted(keys)
        if saved.get(k) != mine.get(k)
    ]
    if diffs:
        start = [dict(d.get("family_params") or {}).get("start") for d in (saved, mine)]
        hint = " (--family-param start=any resumes it)" if start == ["any", "plausible"] else ""
        raise ConfigError(
            f"{out}: holds a different campaign ({'; '.join(diffs)}); resume it with the same "
            f"settings{hint} or choose another --out"
        )
    return True


# --------------------------------------------------------------------------- the record

_V1_LEFT_OUT: dict[str, Any] = {
    "sampler_params": {},
    "front_gap": None,
    "adversary": None,
    "simulator": "highway",
    "family_params": {},
}
"""Identity fields a version-1 ``campaign.json`` left out at these values."""
_V1_DIGEST_LEFT_OUT: dict[str, Any] = {"ego": {"speed_step_from": "target"}, "start": "any"}
"""Scenario keys a version-1 digest left out at these values (a table's keys, or a
top-level key): keys added after campaigns began to keep the digest."""


def _campaign_v1(saved: dict[str, Any]) -> dict[str, Any]:
    """Version 1 (no ``format_version``) to 2: the fields it left out at their defaults
    written in; a campaign recorded before the margin existed has the ``clearance`` margin
    (its robustness values are clearances); the ``free`` family's ``start`` of a campaign
    recorded before the rule is ``any``. (Its scenario digest keeps version 1's rule,
    `_scenario_digest_v1`.)"""
    out = {**{k: v for k, v in _V1_LEFT_OUT.items() if k not in saved}, **saved}
    if ROBUSTNESS_MARGIN not in out:
        out[ROBUSTNESS_MARGIN] = "clearance"
        out["spec_params"] = {**dict(out.get("spec_params") or {}), "robustness": "clearance"}
    if isinstance(out.get("family"), str) and isinstance(out.get("family_params"), dict):
        out["family_params"] = record_family_params(out["family"], out["family_params"])
    return out


def _scenario_digest_v1(scenario: Mapping[str, Any]) -> str:
    """The scenario digest a version-1 campaign recorded: `scenario_digest` without the
    keys of `_V1_DIGEST_LEFT_OUT` that hold their default."""
    data = dict(scenario)
    for key, default in _V1_DIGEST_LEFT_OUT.items():
        if isinstance(default, Mapping):
            if isinstance(data.get(key), Mapping):
                data[key] = {
                    k: v for k, v in data[key].items() if k not in default or v != default[k]
                }
        elif key in data and data[key] == default:
            del data[key]
    return scenario_digest(data)


CAMPAIGN_FORMAT = register_format(
    RecordFormat(
        "campaign",
        2,
        {1: _campaign_v1},
        doc="2: every identity field written out; from 1: `_campaign_v1`",
    )
)
"""``campaign.json``'s format (`marl_ribppo.formats`)."""


def _read_campaign(path: Path) -> tuple[dict[str, Any], int]:
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ConfigError(f"{path}: malformed campaign file") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: malformed campaign file (not a JSON object)")
    version = CAMPAIGN_FORMAT.version_of(raw, str(path))
    return CAMPAIGN_FORMAT.read(raw, str(path)), version


def read_campaign_file(path: Path) -> dict[str, Any]:
    """A campaign's ``campaign.json`` in the current format (`CAMPAIGN_FORMAT`; a version
    this code cannot read, or a malformed file, is one `ConfigError`)."""
    return _read_campaign(Path(path))[0]


def campaign_request(
    config: CampaignConfig,
    family: ManoeuvreFamily,
    spec_params: SpecParams,
    point: Mapping[str, float] | None,
    commands: Sequence[float] | None = None,
    feedback: bool = False,
) -> EvaluationRequest:
    """The request of one evaluation of the campaign ``config`` (its ``family`` and
    ``spec_params``, resolved once by the caller): the point or command sequence, with the
    campaign's scenario, seed, ego, shield, front gap, spec and simulator."""
    return make_request(
        family,
        point,
        commands=commands,
        scenario=config.scenario,
        seed=config.seed,
        ego=config.ego,
        shield=config.shield,
        spec=config.spec,
        spec_params=spec_params,
        feedback=feedback,
        front_gap=config.front_gap,
        simulator=config.simulator,
    )


def saved_config(directory: Path) -> CampaignConfig:
    """The `CampaignConfig` that the ``campaign.json`` of campaign ``directory`` records
    (its fields; ``out`` the directory)."""
    saved = read_campaign_file(Path(directory) / CAMPAIGN_FILE)
    names = {f.name for f in dataclasses.fields(CampaignConfig)}
    fields = {k: v for k, v in saved.items() if k in names}
    return config_from_mapping({**fields, "out": str(directory)})


def recorded_trace(
    directory: Path, record: Mapping[str, Any], config: CampaignConfig | None = None
) -> Any:
    """The trace of evaluation ``record`` (a line of ``evaluations.jsonl``) of campaign
    ``directory``, run again from the request the campaign built (`campaign_request`;
    ``config``: its `saved_config`, read here when not given). A trace whose hash is not
    the recorded one is one `ConfigError` naming the evaluation."""
    from verification.evaluate import trace_of

    config = config if config is not None else saved_config(directory)
    spec_params = SpecParams.from_dict(config.spec_params)
    point, commands = record["point"], record["commands"]
    request = campaign_request(config, config.get_family(), spec_params, point, commands)
    trace, _ = trace_of(request)
    if trace.hash() != record["trace_hash"]:
        raise ConfigError(
            f"{directory}: evaluation {record['index']} does not replay to its recorded trace"
        )
    return trace


def run_campaign(
    config: CampaignConfig,
    *,
    log: TextIO | Literal["stderr"] | None = "stderr",
    max_new: int | None = None,
) -> CampaignResult:
    """Run (or resume) a campaign; see the module docstring.

    ``log`` gets one progress line every ``progress_every`` evaluations ("stderr": the
    current ``sys.stderr``; None: silent).
    ``max_new`` stops after that many new evaluations, as an interruption would (the
    campaign resumes from there when run again).
    """
    t0 = time.perf_counter()
    if config.backend == "ray":
        from marl_ribppo.remote import require_ray

        require_ray()  # before the campaign directory is written
    config = recorded_margin(config)
    camp = Campaign(config, sys.stderr if log == "stderr" else log)
    check_output_dir(camp.out, "--out")
    check_out_kind(camp.out, CAMPAIGN_DIR)
    reads = [("ego run", Path(config.ego))] if Path(config.ego).is_dir() else []
    if config.adversary is not None:
        reads.append(("adversary run", Path(config.adversary)))
    check_outputs_apart([("--out", camp.out)], reads)
    _check_dir(camp.out, config)  # read-only checks first: bad input changes nothing
    records, _ = _read_records(camp.out / EVALUATIONS_FILE)
    _verify_record(camp, records)
    with locked(camp.out, "campaign"):
        record_provenance(camp.out, "campaign")
        return _run_locked(camp, t0, max_new)


def _run_locked(camp: Campaign, t0: float, max_new: int | None) -> CampaignResult:
    config = camp.config
    records = _open_record(camp)
    sampler = camp.make_sampler()
    # No more workers than evaluations: forking and warming a worker costs more than one
    # evaluation (24 workers for a budget of 2 took 4 GB and two minutes).
    pool = WorkerPool(min(config.workers, config.budget), config.backend, config.address)
    shrunk: list[Path] = []
    report = None
    rerun: list[dict[str, Any]] | None = None
    try:
        search = _Search(camp, records, t0)
        try:
            search.run(sampler, pool, max_new)
        finally:
            sampler.close()
        ordered = [records[i] for i in sorted(records)]
        if search.finished:
            failing = [r for r in ordered if r["failed"]][: config.max_counterexamples]
            _write_missing_counterexamples(camp, failing)
            shrunk = _shrink_all(camp, pool, failing)
            if camp.simulator != REFERENCE:
                rerun = rerun_on_reference(camp, pool)
            report = _write_report(camp, ordered, failing, shrunk, rerun)
    finally:
        pool.close()
    failures = [r for r in ordered if r["failed"]]
    if rerun is not None:
        camp._say(f"falsify: {rerun_line(rerun)}")
    if report is not None:
        camp._say(
            f"falsify: done: {len(ordered)} evaluations, {len(failures)} failing, report {report}"
        )
    return CampaignResult(
        out=camp.out,
        evaluations=len(ordered),
        failures=len(failures),
        first_failure=min((int(r["index"]) for r in failures), default=None),
        min_robustness=min((float(r["robustness"]) for r in ordered), default=math.inf),
        counterexamples=tuple(sorted(camp.cx_dir.glob("cx_?????.json"))),
        shrunk=tuple(shrunk),
        failure_rate=failure_rate(config.sampler, ordered),
        finished=search.finished,
        report=report,
        seconds=time.perf_counter() - t0,
        new_evaluations=search.new,
        highway_rerun=None if rerun is None else tuple(rerun),
        own_breaks_per_1000_steps=own_break_rate(ordered),
    )


def rerun_on_reference(camp: Campaign, pool: WorkerPool) -> list[dict[str, Any]]:
    """Every counterexample file of a campaign on another simulator, re-evaluated on
    highway-env (the reference): its scene with ``simulator = "highway"``, the same seed,
    ego and spec. One entry per file (``DIR/highway_rerun.json``): ``file``, the
    campaign's ``simulator``, ``robustness`` and ``satisfied`` found there, and
    ``highway_robustness``, ``highway_satisfied``, ``highway_trace_hash`` and
    ``same_trace`` (the trace hash equals the file's: the two simulators agreed to 1e-6).
    """
    from verification.replay import request_of

    files = sorted(camp.cx_dir.glob("cx_*.json"))
    records = [load_counterexample(path) for path in files]
    requests = [on_simulator(request_of(data), REFERENCE) for data in records]
    found: dict[int, Evaluation] = dict(pool.run(requests))
    out = []
    for i, (path, data) in enumerate(zip(files, records, strict=True)):
        evaluation = found[i]
        out.append(
            {
                "file": f"{COUNTEREXAMPLES_DIR}/{path.name}",
                "simulator": camp.simulator,
                "robustness": float(data["robustness"]),
                "satisfied": float(data["robustness"]) >= 0.0,
                "highway_robustness": evaluation.robustness,
                "highway_satisfied": not evaluation.failed,
                "highway_trace_hash": evaluation.trace_hash,
                "same_trace": evaluation.trace_hash == data["trace_hash"],
            }
        )
    write_json_atomically(camp.out / HIGHWAY_RERUN_FILE, out, indent=2)
    return out


def rerun_line(rerun: Sequence[Mapping[str, Any]]) -> str:
    """``re-run on highway-env: K of M counterexamples fail there too`` (and how many
    traces were the same)."""
    failing = sum(1 for r in rerun if not r["highway_satisfied"])
    same = sum(1 for r in rerun if r["same_trace"])
    return (
        f"re-run on highway-env: {failing} of {len(rerun)} counterexamples fail there too "
        f"({same} of {len(rerun)} with the same trace hash)"
    )


def _verify_record(camp: Campaign, records: dict[int, dict[str, Any]]) -> None:
    """Replay the recorded outcomes into a fresh sampler, evaluating nothing: a record that
    the sampler would not propose again is refused before anything is written."""
    if not records:
        return
    sampler = camp.make_sampler()
    search = _Search(camp, dict(records), time.perf_counter())
    batch = max(1, 2 * camp.config.workers)
    index = 0
    try:
        while index < camp.config.budget and index in records:
            proposals = sampler.ask(min(batch, camp.config.budget - index))
            if not proposals:
                return
            outcomes = search._replayed(index, proposals)
            if any(o is None for o in outcomes):
                return  # the recorded prefix ends inside this batch
            sampler.tell(proposals, [o for o in outcomes if o is not None])
            index += len(proposals)
    finally:
        sampler.close()


def _open_record(camp: Campaign) -> dict[int, dict[str, Any]]:
    """The campaign directory, checked and ready to append to; the recorded evaluations."""
    out, config = camp.out, camp.config
    resumed = _check_dir(out, config)
    path = out / EVALUATIONS_FILE
    records, broken = _read_records(path)
    out.mkdir(parents=True, exist_ok=True)
    camp.cx_dir.mkdir(exist_ok=True)
    if not resumed:
        (out / CAMPAIGN_FILE).write_text(
            json.dumps(CAMPAIGN_FORMAT.stamp(config.identity()), indent=2) + "\n"
        )
    if broken:  # drop the half-written last line before appending
        kept = [json.dumps(records[i]) + "\n" for i in sorted(records)]
        path.write_text("".join(kept), encoding="utf-8")
    if records:
        camp._say(f"falsify: resuming {out} from {len(records)} recorded evaluations")
    return records


class _Search:
    """The ask / evaluate / tell loop over the budget, appending to the record as it goes.

    Proposals come in batches of ``2 * workers``. A recorded proposal is replayed (checked
    against what the sampler proposes again), the others are evaluated; each result is
    appended as it completes. Counterexample files are written once the batch is done, in
    index order, so that the first ``max_counterexamples`` failures by index get files
    whatever order the workers finished in. Then the sampler is told the batch's outcomes
    in proposal order.
    """

    def __init__(self, camp: Campaign, records: dict[int, dict[str, Any]], t0: float) -> None:
        self.camp = camp
        self.records = records
        self.t0 = t0
        self.new = 0
        self.finished = False
        self.failing = sum(1 for r in records.values() if r["failed"])
        self.written = min(self.failing, camp.config.max_counterexamples)
        self.best = min((float(r["robustness"]) for r in records.values()), default=math.inf)

    def run(self, sampler: Sampler, pool: WorkerPool, max_new: int | None) -> None:
        config = self.camp.config
        path = self.camp.out / EVALUATIONS_FILE
        batch = max(1, 2 * config.workers)
        if config.effective_simulator() == "numpy":
            batch = NUMPY_BATCH * config.workers  # scenes stepped together, per worker
        index = 0
        with path.open("a", encoding="utf-8") as handle:
            while index < config.budget:
                proposals = sampler.ask(min(batch, config.budget - index))
                if not proposals:
                    break
                outcomes = self._replayed(index, proposals)
                todo = [i for i, o in enumerate(outcomes) if o is None]
                cut = max_new is not None and self.new + len(todo) > max_new
                if cut:
                    todo = todo[: max(0, max_new - self.new)]  # type: ignore[operator]
                self._evaluate(index, proposals, outcomes, todo, pool, handle)
                if cut:
                    return  # as an interruption: the campaign resumes from here
                sampler.tell(proposals, [o for o in outcomes if o is not None])
                self.camp.nominal = sampler.nominal_commands
                index += len(proposals)
        self.finished = True

    def _replayed(self, index: int, proposals: list[Proposal]) -> list[Outcome | None]:
        """The recorded outcome of each proposal of the batch (None: still to evaluate)."""
        outcomes: list[Outcome | None] = [None] * len(proposals)
        names = self.camp.family.names
        for i, proposal in enumerate(proposals):
            rec = self.records.get(index + i)
            if rec is None:
                continue
            recorded = _proposal_of(rec, names)
            if not (
                _same(recorded.point, proposal.point)
                and _same(recorded.commands, proposal.commands)
            ):
                raise ConfigError(
                    f"{self.camp.out / EVALUATIONS_FILE}: evaluation {index + i} does not "
                    f"match what the {self.camp.config.sampler} sampler proposes on replay; "
                    "the file belongs to another campaign or was edited"
                )
            proposals[i] = recorded
            outcomes[i] = Outcome(float(rec["robustness"]), rec.get("feedback"))
        return outcomes

    def _evaluate(
        self,
        index: int,
        proposals: list[Proposal],
        outcomes: list[Outcome | None],
        todo: list[int],
        pool: WorkerPool,
        handle: TextIO,
    ) -> None:
        camp, config = self.camp, self.camp.config
        requests = [camp.request(proposals[i]) for i in todo]
        failed: list[tuple[int, int, Evaluation]] = []
        for pos, evaluation in pool.run(requests):
            i = todo[pos]
            rec = camp.record(index + i, proposals[i], evaluation)
            handle.write(json.dumps(rec) + "\n")
            handle.flush()
            self.records[index + i] = rec
            outcomes[i] = Outcome(evaluation.robustness, evaluation.feedback)
            self.new += 1
            self.best = min(self.best, evaluation.robustness)
            if evaluation.failed:
                self.failing += 1
                failed.append((i, pos, evaluation))
            done = len(self.records)
            if done % config.progress_every == 0 or done == config.budget:
                rate = self.new / max(time.perf_counter() - self.t0, 1e-9)
                camp._say(
                    f"falsify: {done}/{config.budget} evaluations, {self.failing} failing, "
                    f"lowest robustness {self.best:.4f}, {rate:.1f} eval/s"
                )
        for i, pos, evaluation in sorted(failed, key=lambda item: item[0]):
            if self.written < config.max_counterexamples:
                camp.write_cx(index + i, proposals[i], requests[pos], evaluation)
                self.written += 1


def _write_missing_counterexamples(camp: Campaign, failing: Sequence[Mapping[str, Any]]) -> None:
    """Counterexamples of evaluations recorded before an interruption may lack their file."""
    for rec in failing:
        if not camp.cx_path(int(rec["index"])).is_file():
            prop = _proposal_of(rec, camp.family.names)
            camp.write_cx(int(rec["index"]), prop, camp.request(prop), _evaluation_of(rec))


def _evaluation_of(rec: Mapping[str, Any]) -> Evaluation:
    return Evaluation(
        robustness=float(rec["robustness"]),
        trace_hash=str(rec["trace_hash"]),
        steps=int(rec["steps"]),
        ego_crashed=bool(rec["ego_crashed"]),
        interventions=int(rec["interventions"]),
        detail=dict(rec.get("detail", {})),
        own_breaks=int(rec.get("own_breaks", 0)),
    )


@dataclass
class _ShrinkJob:
    """The bisection of one counterexample towards the benign end (see the module doc)."""

    record: Mapping[str, Any]
    start: FloatArray
    """The counterexample: a family point, or a command sequence."""
    end: FloatArray
    """The benign point, or the nominal command sequence."""
    is_point: bool
    lo: float = 0.0
    """Largest t known to fail."""
    hi: float = 1.0
    """Smallest t known to pass."""
    best: tuple[float, Proposal, EvaluationRequest, Evaluation] | None = None
    """The failing evaluation nearest the benign end found so far."""
    benign_fails: bool = False
    """The benign end itself fails: nothing to bisect."""

    def proposal_at(self, t: float, family: ManoeuvreFamily) -> Proposal:
        x = self.start + t * (self.end - self.start)
        if self.is_point:
            x = np.clip(x, family.low, family.high)
            return Proposal(point=tuple(float(v) for v in x))
        return Proposal(commands=tuple(float(v) for v in np.round(x, 6)))

    def origin(self) -> dict[str, Any]:
        """The ``shrunk_from`` entry of the shrunk file."""
        rec = self.record
        t = 0.0 if self.best is None else self.best[0]
        commands = rec.get("commands")
        return {
            "index": int(rec["index"]),
            "t": float(t),
            "point": rec.get("point"),
            "commands": None if commands is None else [[float(a), 0.0] for a in commands],
            "robustness": float(rec["robustness"]),
        }


def _shrink_jobs(camp: Campaign, failing: Sequence[Mapping[str, Any]]) -> list[_ShrinkJob]:
    jobs = []
    for rec in failing:
        if camp.cx_path(int(rec["index"]), shrunk=True).is_file():
            continue
        prop = _proposal_of(rec, camp.family.names)
        if prop.point is not None:
            start = np.asarray(prop.point, dtype=np.float64)
            end = np.asarray(camp.family.benign, dtype=np.float64)
        elif camp.nominal is not None:
            start = np.asarray(prop.commands, dtype=np.float64)
            end = np.asarray(camp.nominal, dtype=np.float64)
        else:
            continue
        jobs.append(_ShrinkJob(rec, start, end, is_point=prop.point is not None))
    return jobs


def _shrink_all(
    camp: Campaign, pool: WorkerPool, failing: Sequence[Mapping[str, Any]]
) -> list[Path]:
    """Shrink every written counterexample (in lockstep: one bisection step each per round).

    ``t = 1`` (the benign end) first, then bisection between the failing ``t = lo`` and the
    passing ``t = hi``.
    """
    jobs = _shrink_jobs(camp, failing)
    for round_ in range(camp.config.shrink_steps + 1):
        if round_ == 0:
            active = jobs
        else:
            active = [j for j in jobs if j.hi - j.lo > 1e-9 and not j.benign_fails]
        if not active:
            break
        ts = [1.0 if round_ == 0 else 0.5 * (j.lo + j.hi) for j in active]
        props = [j.proposal_at(t, camp.family) for j, t in zip(active, ts, strict=True)]
        requests = [camp.request(p) for p in props]
        for pos, evaluation in pool.run(requests):
            job, t = active[pos], ts[pos]
            if evaluation.failed:
                job.lo = t
                job.best = (t, props[pos], requests[pos], evaluation)
                job.benign_fails = job.benign_fails or round_ == 0
            else:
                job.hi = t
    paths = []
    for job in jobs:
        index = int(job.record["index"])
        if job.best is None:  # nothing nearer the benign end fails: the original is minimal
            prop = _proposal_of(job.record, camp.family.names)
            request, evaluation = camp.request(prop), _evaluation_of(job.record)
        else:
            _, prop, request, evaluation = job.best
        paths.append(camp.write_cx(index, prop, request, evaluation, shrunk_from=job.origin()))
    return paths


def _summary(camp: Campaign, point: Mapping[str, float] | None) -> str | None:
    """A ``free`` point's scene in a line (`describe_free`); None for the other families,
    whose report lists their few coordinates."""
    from verification.families import FREE, describe_free

    if point is None or camp.config.family != FREE:
        return None
    return describe_free(point, camp.config._base(), camp.config.family_params)


def _write_report(
    camp: Campaign,
    ordered: Sequence[Mapping[str, Any]],
    failing: Sequence[Mapping[str, Any]],
    shrunk: Sequence[Path],
    rerun: Sequence[Mapping[str, Any]] | None = None,
) -> Path:
    from verification.replay import request_of

    config = camp.config
    cx_files = sorted(camp.cx_dir.glob("cx_*.json"))
    listed = []
    for path in cx_files:
        data = load_counterexample(path)
        listed.append(
            {
                "file": f"{COUNTEREXAMPLES_DIR}/{path.name}",
                "robustness": float(data["robustness"]),
                "parameters": data["parameters"],
                "summary": _summary(camp, data["parameters"]),
                "detail": data.get("detail", {}),
                "data": data,
            }
        )
    scenes: dict[str, Path] = {}
    from verification.evaluate import trace_of

    for item in listed[: 2 * min(len(failing), 3)]:
        data = item["data"]
        trace, _ = trace_of(request_of(data))
        name = Path(item["file"]).stem
        title = f"{name}: {config.family}, robustness {item['robustness']:.3f}"
        if data["parameters"] and len(data["parameters"]) <= 8:
            title += " (" + ", ".join(f"{k} {v:.3g}" for k, v in data["parameters"].items()) + ")"
        scenes[name] = plot_trace(trace, camp.out / "scenes" / f"{name}.png", title)
    return write_report(
        camp.out,
        {
            **config.identity(),
            "scenario": config.scenario or camp.family.base_scenario,
            "simulator": camp.simulator,
        },
        ordered,
        listed,
        failure_rate(config.sampler, ordered),
        scenes,
        rerun,
    )


def config_from_mapping(data: Mapping[str, Any]) -> CampaignConfig:
    """A `CampaignConfig` from a mapping (keys and bounds checked, nearest key on a typo)."""
    return from_mapping(CampaignConfig, data, "campaign")
