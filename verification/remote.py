"""Evaluations as Ray tasks that carry their inputs by value.

A campaign's request already holds its scenario as a dict; what it still names by path are
trained runs: the ego (``request.ego``, a run directory) and the learned HDVs of the
scenario (``policy = "learned"`` or ``"adversary"`` with ``params.run``). `pack_runs`
reads each such directory into a `PackedRun` (its files' bytes and their sha256), which the
driver puts into Ray's object store once. On the node that runs a task, `unpack_run` writes
the files under ``$MARL_RIBPPO_RUN_CACHE/<sha256>/<name>/`` (default
``<tmp>/marl_ribppo_runs``; once per node: the digest
names the contents, and the directory appears by an atomic rename) and the task evaluates a
copy of the request whose paths point there. Nodes therefore need the package installed,
not the driver's disk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marl_ribppo.config import ConfigError
from marl_ribppo.rundir import LOCK_FILE
from verification.evaluate import Evaluation, EvaluationRequest, run_request

MAX_RUN_BYTES = 256 * 1024 * 1024
"""Refuse to ship a run directory larger than this (a log folder left in it, say)."""
CACHE_ENV = "MARL_RIBPPO_RUN_CACHE"
"""Where a node unpacks the runs it is sent (default: ``<tmp>/marl_ribppo_runs``)."""
SKIPPED = (LOCK_FILE, "events.out.tfevents")
"""Files a run directory holds that no policy reads (the lock, TensorBoard events)."""


@dataclass(frozen=True)
class PackedRun:
    """A run directory by value: its name, the sha256 of its contents, and its files."""

    name: str
    digest: str
    files: tuple[tuple[str, bytes], ...]


def pack_run(path: str | Path) -> PackedRun:
    """The files of the run directory ``path`` (recursively, `SKIPPED` left out)."""
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(f"{path}: not a run directory")
    files: list[tuple[str, bytes]] = []
    total = 0
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if any(part.startswith(SKIPPED) for part in rel.split("/")):
            continue
        data = file.read_bytes()
        total += len(data)
        if total > MAX_RUN_BYTES:
            raise ConfigError(
                f"{path}: more than {MAX_RUN_BYTES >> 20} MiB to ship to the Ray workers; "
                "move what no policy reads out of the run directory"
            )
        files.append((rel, data))
    digest = hashlib.sha256()
    for rel, data in files:
        digest.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
    return PackedRun(root.resolve().name, digest.hexdigest(), tuple(files))


def unpack_run(packed: PackedRun, root: str | Path | None = None) -> Path:
    """Where ``packed`` lies on this node, written there first if it is not yet."""
    if root is None:
        root = os.environ.get(CACHE_ENV) or Path(tempfile.gettempdir()) / "marl_ribppo_runs"
    base = Path(root)
    final = base / packed.digest / packed.name
    if final.is_dir():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".unpack-", dir=final.parent))
    try:
        for rel, data in packed.files:
            target = staging / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        try:
            os.rename(staging, final)
        except OSError:
            if not final.is_dir():  # not another task's rename of the same contents
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final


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
