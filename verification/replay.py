"""Counterexample files: self-contained JSON replays, and `replay` to reproduce one.

A counterexample file (``DIR/counterexamples/cx_<index>.json``) holds everything needed to
re-run the episode without the campaign: the full resolved scenario dict (manoeuvre and
the ego's stack included), the seed, the family and its parameters or the explicit command
sequence, the ego and shield settings, the spec and the robustness found, the expected
trace hash (states rounded to 1e-6), the package versions of the run, and a checksum of
all of it. Fields (``FORMAT`` = ``marl-ribppo-counterexample/2``; a ``/1`` file, written
before the ``free`` family's ``start`` rule, is read through `CX_FORMAT`'s migration)::

    format, scenario_name, scenario, seed, family, parameters | null, commands | null,
    nominal_commands | null, adversaries, ego, shield, spec, spec_params, robustness,
    trace_hash, steps, detail, campaign {sampler, budget, seed, index}, shrunk_from | null,
    versions {python, numpy, highway-env, cvxpy, torch, marl-ribppo}, checksum
    (optional) adversary_run, checkpoints {ego | hdv[i]: sha256}, ego_actions

``commands`` are replay-policy entries ``[acceleration m/s^2, steering rad]``, one per
policy step, for the family's first adversary (steering 0 keeps its lane). ``ego_actions``
``{proposed, executed}`` go with ``ego = "recorded"``: the ego's meta-actions as recorded,
replayed by `marl_ribppo.egos.RecordedEgo` without the checkpoint that chose them. ``checksum`` is the sha256 of the canonical JSON of every
other field (sorted keys): an edited file is refused as tampered.

`replay` rebuilds the env from the stored scenario dict, runs the ego, and compares the
trace hash; it returns True when it matches (the CLI exits 1 otherwise). The scenario dict
names its ``simulator``, so a counterexample found on the numpy simulator replays on it
(a file without the key, written before it existed, replays on highway-env).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.config import ConfigError
from marl_ribppo.formats import FORMAT_KEY, RecordFormat, register_format
from marl_ribppo.rundir import package_versions
from verification.evaluate import Evaluation, EvaluationRequest, evaluate_trace, trace_of
from verification.families import FREE, ManoeuvreFamily, get_family, record_family_params
from verification.specs import SpecParams, get_spec
from verification.trace import Trace

FORMAT = "marl-ribppo-counterexample/2"
FORMAT_PREFIX = "marl-ribppo-counterexample/"


def _counterexample_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A ``/1`` counterexample as ``/2`` reads it: a ``free`` scene recorded before the
    ``start`` rule spawned every slot (``start = "any"``)."""
    params = record_family_params(str(data.get("family")), data.get("family_params"))
    return {**data, "family_params": params} if data.get("family") == FREE else data


CX_FORMAT = register_format(
    RecordFormat(
        "counterexample",
        2,
        {1: _counterexample_v1},
        doc="the version is the `format` string's suffix; from 1: `_counterexample_v1`",
    )
)
"""The counterexample file's format (`marl_ribppo.formats`); its version is the number
after ``FORMAT_PREFIX`` in the file's ``format`` field."""
REQUIRED = (
    "format",
    "scenario_name",
    "scenario",
    "seed",
    "family",
    "parameters",
    "commands",
    "adversaries",
    "ego",
    "shield",
    "spec",
    "spec_params",
    "robustness",
    "trace_hash",
    "versions",
    "checksum",
)


def _canonical(data: Mapping[str, Any]) -> bytes:
    return json.dumps(data, sort_keys=True, separators=(",", ":")).encode("utf-8")


def checksum(record: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of every field but ``checksum``."""
    return hashlib.sha256(
        _canonical({k: v for k, v in record.items() if k != "checksum"})
    ).hexdigest()


def counterexample_record(
    request: EvaluationRequest,
    evaluation: Evaluation,
    *,
    scenario_name: str,
    family: str,
    shield: str,
    parameters: Mapping[str, float] | None = None,
    commands: list[float] | None = None,
    nominal_commands: list[float] | None = None,
    campaign: Mapping[str, Any] | None = None,
    shrunk_from: Mapping[str, Any] | None = None,
    adversary_run: str | None = None,
    family_params: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON-ready replay record of one failing evaluation (see the module docstring)."""
    record: dict[str, Any] = {
        "format": FORMAT,
        "scenario_name": scenario_name,
        "scenario": request.scenario,
        "seed": request.seed,
        "family": family,
        "parameters": None if parameters is None else {k: float(v) for k, v in parameters.items()},
        "commands": None if commands is None else [_entry(a) for a in commands],
        "nominal_commands": None
        if nominal_commands is None
        else [[float(a), 0.0] for a in nominal_commands],
        "adversaries": list(request.adversaries),
        "ego": request.ego,
        "shield": shield,
        "spec": request.spec,
        "spec_params": request.spec_params,
        "robustness": evaluation.robustness,
        "trace_hash": evaluation.trace_hash,
        "steps": evaluation.steps,
        "detail": evaluation.detail,
        "campaign": dict(campaign or {}),
        "shrunk_from": None if shrunk_from is None else dict(shrunk_from),
        "versions": package_versions(),
    }
    if adversary_run is not None:
        record["adversary_run"] = adversary_run
    if family_params:
        record["family_params"] = dict(family_params)
    if request.ego_actions is not None:
        record["ego_actions"] = {
            key: [int(a) for a in request.ego_actions[key]] for key in ("proposed", "executed")
        }
    checkpoints = policy_checkpoints(request.scenario, request.ego)
    if checkpoints:
        record["checkpoints"] = checkpoints
    record["checksum"] = checksum(record)
    return record


def _entry(command: Any) -> list[float]:
    """A command as a replay entry: an acceleration alone means steering 0 (the lane held)."""
    if isinstance(command, list | tuple):
        return [float(command[0]), float(command[1])]
    return [float(command), 0.0]


def policy_checkpoints(scenario: Mapping[str, Any], ego: str) -> dict[str, str]:
    """sha256 of the checkpoint of every learned policy a replay depends on: the ego's run
    (``ego``) and the ``learned`` and ``adversary`` HDVs of the scenario (``hdv[i]``)."""
    from marl_ribppo.adversary.policy import file_sha256

    found: dict[str, Path] = {}
    if ego != "greedy":
        for name in ("checkpoint.pt", "sb3_model.zip"):
            if (Path(ego) / name).is_file():
                found["ego"] = Path(ego) / name
                break
    for i, table in enumerate(scenario.get("hdv", [])):
        run = table.get("params", {}).get("run") if table.get("policy") in LEARNED else None
        if run:
            for name in ("checkpoint.pt", "sb3_model.zip"):
                if (Path(run) / name).is_file():
                    found[f"hdv[{i}]"] = Path(run) / name
                    break
    return {key: file_sha256(path) for key, path in sorted(found.items())}


LEARNED = ("learned", "adversary")
"""HDV policies that read a trained checkpoint."""


def write_counterexample(path: Path, record: Mapping[str, Any]) -> Path:
    from marl_ribppo.rundir import write_json_atomically

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomically(path, record, indent=1, sort_keys=True)


def load_counterexample(path: str | Path) -> dict[str, Any]:
    """Read and validate a counterexample file; a `ConfigError` names what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: counterexample file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read counterexample file: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: malformed counterexample file (not JSON: {exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: malformed counterexample file (not a JSON object)")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ConfigError(f"{path}: malformed counterexample file: missing {', '.join(missing)}")
    tag = data["format"]
    suffix = (
        tag[len(FORMAT_PREFIX) :] if isinstance(tag, str) and tag.startswith(FORMAT_PREFIX) else ""
    )
    if not suffix.isdigit():
        raise ConfigError(f"{path}: unsupported format {tag!r}; expected {FORMAT!r}")
    if data["checksum"] != checksum(data):
        raise ConfigError(
            f"{path}: checksum mismatch: the file was edited after it was written (tampered)"
        )
    data = CX_FORMAT.read({**data, FORMAT_KEY: int(suffix)}, str(path))  # as version 2
    try:
        _check_fields(data)
        _check_scene(data)
    except (ConfigError, TypeError, ValueError, KeyError, IndexError) as exc:
        raise ConfigError(f"{path}: malformed counterexample file: {exc}") from None
    return data


def _number(data: Mapping[str, Any], key: str) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{key}: must be a finite number, got {value!r}")
    return float(value)


def _check_fields(data: Mapping[str, Any]) -> None:
    """The type and range of every field `replay` reads."""
    seed = data["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed: must be a non-negative integer, got {seed!r}")
    _number(data, "robustness")
    for key in ("ego", "spec", "trace_hash", "family", "scenario_name"):
        if not isinstance(data[key], str):
            raise ConfigError(f"{key}: must be a string, got {data[key]!r}")
    if data["shield"] not in ("on", "off"):
        raise ConfigError(f"shield: must be 'on' or 'off', got {data['shield']!r}")
    if not isinstance(data["scenario"], dict):
        raise ConfigError(f"scenario: must be a table, got {type(data['scenario']).__name__}")
    adversaries = data["adversaries"]
    if not (
        isinstance(adversaries, list)
        and adversaries
        and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in adversaries)
    ):
        raise ConfigError(f"adversaries: must be a list of HDV indices, got {adversaries!r}")
    if data["ego"] == "recorded":
        actions = data.get("ego_actions")
        if not (
            isinstance(actions, dict)
            and all(
                isinstance(actions.get(k), list)
                and all(isinstance(a, int) and 0 <= a < 5 for a in actions[k])
                for k in ("proposed", "executed")
            )
        ):
            raise ConfigError(
                "ego_actions: the recorded ego needs lists of proposed and executed meta-actions"
            )
    if (data["parameters"] is None) == (data["commands"] is None):
        raise ConfigError("exactly one of parameters and commands must be given")
    if data["parameters"] is not None and not isinstance(data["parameters"], dict):
        raise ConfigError(f"parameters: must be a table, got {data['parameters']!r}")
    if data["commands"] is not None:
        if not isinstance(data["commands"], list):
            raise ConfigError(f"commands: must be a list, got {data['commands']!r}")
        for i, entry in enumerate(data["commands"]):
            if not (
                isinstance(entry, list)
                and len(entry) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in entry)
                and math.isfinite(float(entry[0]))
            ):
                raise ConfigError(
                    f"commands[{i}]: expected [acceleration, steering], got {entry!r}"
                )
    get_spec(data["spec"])
    SpecParams.from_dict(data["spec_params"])


def _check_scene(data: Mapping[str, Any]) -> None:
    """The embedded scene does what ``family``, ``parameters`` (or ``commands``) and
    ``adversaries`` claim: the adversaries are the family's HDVs, configured at the point."""
    import copy

    from marl_ribppo.scenario import ScenarioError, load_scenario

    family = get_family(data["family"], data.get("adversary_run"), data.get("family_params"))
    recorded = data.get("checkpoints", {})
    now = policy_checkpoints(data["scenario"], data["ego"])
    for key, digest in recorded.items():
        if now.get(key) != digest:
            raise ConfigError(
                f"checkpoints.{key}: the checkpoint it replays with has changed since the "
                "counterexample was recorded (its sha256 differs)"
            )
    try:
        load_scenario(data["scenario"])
    except ScenarioError as exc:
        raise ConfigError(f"scenario: {exc}") from None
    hdvs = data["scenario"].get("hdv", [])
    adversaries = list(data["adversaries"])
    if family.build is not None:
        _check_built_scene(data, family, hdvs, adversaries)
        return
    policies = [h.get("policy") for h in hdvs]
    expected = [i for i, policy in enumerate(policies) if policy == family.policy]
    if data["commands"] is not None:  # the first adversary replays the commands
        expected = sorted([*[i for i, p in enumerate(policies) if p == "replay"][:1], *expected])
    if adversaries != expected[: family.n_adversaries] or len(adversaries) != family.n_adversaries:
        raise ConfigError(
            f"adversaries: {adversaries} are not the scene's {family.n_adversaries} HDV(s) "
            f"driven by family {family.id!r} ({expected[: family.n_adversaries]})"
        )
    if data["parameters"] is not None:
        point = family.point(data["parameters"])
    else:
        point = family.benign_point()
        first = hdvs[adversaries[0]]
        recorded = [[float(a), float(b)] for a, b in data["commands"]]
        replayed = first.get("params", {}).get("commands")
        if first.get("policy") != "replay" or replayed != recorded:
            raise ConfigError(
                f"commands: the scene's adversary hdv[{adversaries[0]}] does not replay the "
                "recorded commands"
            )
    assert family.configure is not None  # a family with build returned above
    for k, index in enumerate(adversaries):
        table = hdvs[index]
        if data["commands"] is not None and k == 0:
            continue
        configured = family.configure(copy.deepcopy(table), point, k)
        if table.get("policy") != family.policy or table != configured:
            raise ConfigError(
                f"parameters: the scene's hdv[{index}] is not family {family.id!r}'s adversary "
                f"at {dict(point)} (the file was edited)"
            )


def _check_built_scene(
    data: Mapping[str, Any], family: ManoeuvreFamily, hdvs: list[Any], adversaries: list[int]
) -> None:
    """A ``free`` scene: its HDVs are exactly what the recorded point builds."""
    assert family.build is not None
    if data["parameters"] is None:
        raise ConfigError(f"parameters: family {family.id!r} records a point, got none")
    point = family.point(data["parameters"])
    built = family.build(point, data["scenario"])
    if adversaries != built.rows:
        raise ConfigError(
            f"adversaries: {adversaries} are not the HDVs the point builds ({built.rows})"
        )
    if [_resolved_hdv(h) for h in hdvs] != [_resolved_hdv(h) for h in built.overrides["hdv"]]:
        raise ConfigError(
            f"parameters: the scene's HDVs are not family {family.id!r}'s at the recorded "
            "point (the file was edited)"
        )


def _resolved_hdv(table: Mapping[str, Any]) -> dict[str, Any]:
    """The fields of an HDV table that the ``free`` family sets, as the scenario stores them."""
    return {
        "lane": int(table["lane"]),
        "x": [float(v) for v in table["x"]],
        "speed": [float(v) for v in table["speed"]],
        "policy": table["policy"],
        "commands": [str(c) for c in table.get("params", {}).get("commands", [])],
    }


def request_of(record: Mapping[str, Any]) -> EvaluationRequest:
    """The evaluation request a counterexample record describes."""
    return EvaluationRequest(
        scenario=dict(record["scenario"]),
        seed=int(record["seed"]),
        ego=str(record["ego"]),
        spec=str(record["spec"]),
        spec_params=dict(record["spec_params"]),
        adversaries=tuple(int(i) for i in record["adversaries"]),
        ego_actions=record.get("ego_actions"),
    )


@dataclass(frozen=True)
class ReplayResult:
    """The outcome of replaying one counterexample file."""

    path: Path
    matches: bool
    """Whether the trace hash equals the recorded one."""
    trace_hash: str
    expected_hash: str
    robustness: float
    recorded_robustness: float
    trace: Trace
    simulator: str = "highway"
    """The simulator the file's scene names (the replay ran on it)."""

    @property
    def same_verdict(self) -> bool:
        """Whether the replayed robustness has the recorded sign (still a counterexample)."""
        return (self.robustness < 0.0) == (self.recorded_robustness < 0.0)


def replay_counterexample(path: str | Path, gif: str | Path | None = None) -> ReplayResult:
    """Re-run a counterexample file (optionally recording a GIF) and compare its hash."""
    path = Path(path)
    record = load_counterexample(path)
    request = request_of(record)
    from marl_ribppo.scenario import ScenarioError

    try:
        trace, frames = trace_of(request, render=gif is not None)
    except ScenarioError as exc:
        raise ConfigError(f"{path}: malformed counterexample file: {exc}") from None
    evaluation = evaluate_trace(trace, request.spec, SpecParams.from_dict(request.spec_params))
    if gif is not None:
        from marl_ribppo.gif import save_gif

        save_gif(gif, frames, 1.0 / trace.policy_period)
    return ReplayResult(
        path=path,
        matches=evaluation.trace_hash == record["trace_hash"],
        trace_hash=evaluation.trace_hash,
        expected_hash=str(record["trace_hash"]),
        robustness=evaluation.robustness,
        recorded_robustness=float(record["robustness"]),
        trace=trace,
        simulator=str(record["scenario"].get("simulator", "highway")),
    )


def replay(file: str | Path, gif: str | Path | None = None) -> bool:
    """Reproduce a counterexample; True when the trace hash matches the recorded one."""
    return replay_counterexample(file, gif).matches
