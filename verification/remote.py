"""Evaluations as Ray tasks that carry their inputs by value.

A campaign's request already holds its scenario as a dict; what it still names by path are
trained runs: the ego (``request.ego``, a run directory) and the learned HDVs of the
scenario (``policy = "learned"`` or ``"adversary"`` with ``params.run``). `pack_runs`
reads each such directory into a `marl_ribppo.remote.PackedRun` (its files' bytes and their
sha256), which the driver puts into Ray's object store once. On the node that runs a task,
`unpack_run` writes the files under ``$MARL_RIBPPO_RUN_CACHE/<sha256>/<name>/`` (default
``<tmp>/marl_ribppo_runs``; once per node and contents) and the task evaluates a copy of
the request whose paths point there. Nodes therefore need the package installed,
not the driver's disk.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from marl_ribppo.remote import CACHE_ENV, PackedRun, pack_run, unpack_run
from verification.evaluate import Evaluation, EvaluationRequest, run_request


def _hdv_runs(scenario: Mapping[str, Any]) -> Iterator[tuple[int, str]]:
    for i, hdv in enumerate(scenario.get("hdv", ()) or ()):
        params = hdv.get("params") if isinstance(hdv, Mapping) else None
        if isinstance(params, Mapping) and isinstance(params.get("run"), str):
            yield i, params["run"]


def run_paths(request: EvaluationRequest) -> list[str]:
    """The run directories ``request`` names: its ego and its learned HDVs."""
    paths = [run for _, run in _hdv_runs(request.scenario)]
    if Path(request.ego).is_dir():
        paths.append(request.ego)
    return sorted(set(paths))


def pack_runs(request: EvaluationRequest) -> dict[str, PackedRun]:
    """Every run directory ``request`` names, packed, by the path it names it with."""
    return {path: pack_run(path) for path in run_paths(request)}


def localised(request: EvaluationRequest, local: Mapping[str, str]) -> EvaluationRequest:
    """``request`` with each run path replaced by ``local[path]``."""
    scenario = dict(request.scenario)
    hdvs = [dict(h) for h in scenario.get("hdv", ()) or ()]
    for i, run in _hdv_runs(request.scenario):
        if run in local:
            hdvs[i]["params"] = {**hdvs[i]["params"], "run": local[run]}
    if hdvs:
        scenario["hdv"] = hdvs
    ego = local.get(request.ego, request.ego)
    return dataclasses.replace(request, scenario=scenario, ego=ego)


def run_packed(request: EvaluationRequest, runs: Mapping[str, PackedRun]) -> Evaluation:
    """Run ``request`` with its runs unpacked on this node (the Ray task's body)."""
    local = {path: str(unpack_run(packed)) for path, packed in runs.items()}
    return run_request(localised(request, local))


__all__ = [
    "CACHE_ENV",
    "PackedRun",
    "localised",
    "pack_run",
    "pack_runs",
    "run_packed",
    "run_paths",
    "unpack_run",
]
