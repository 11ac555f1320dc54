"""``marl-ribppo experiment SPEC --out DIR``: every run of a study, resumably, then the
aggregate.

DIR holds ``study.json`` (the spec and its identity; another spec in the same DIR is
refused), ``scenarios/`` (the scenarios with the spec's ``env_overrides`` applied, as TOML
files every run reads, when there are overrides), ``runs/<scenario>/<algo>/seed_<k>/``
(each a run directory of ``marl-ribppo train``, plus ``eval.json`` and ``timing.json``),
``results.json`` and ``results.md``.

Resuming. A run whose ``eval.json`` exists is done and skipped. A run with a checkpoint
resumes from it (a killed run continues at its last checkpoint); a run with a full
checkpoint but no evaluation is only evaluated. A run that raises writes ``error.txt``
(the traceback), is listed under ``results.json["failed"]``, and the other runs go on; run
again, it is retried. One line of progress per run start and end goes to stderr, with the
study's count and the time left (`estimate_left`: from the wall clock in ``timing.json`` of
the runs finished so far, by this invocation or an earlier one, shared among the workers).

``--workers W`` runs W runs at a time in worker processes (each with its own
``num_envs`` environment processes); the default, 1, runs them in this process.

``--backend ray`` runs each run as a Ray task instead, W at a time, on a local instance or
on the cluster at ``--address``. A task carries its inputs by value: the spec, the run's
scenario file when the spec overrides the scenario, and the run directory so far (its
checkpoint, to resume from); it trains and evaluates in a scratch directory of its node
and returns the run directory, which the driver writes into ``DIR/runs/...`` file by file
(`marl_ribppo.remote`). ``DIR`` is the same as with processes. A run interrupted on a node
starts again from what the driver last held (for a new run, from scratch).
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
import traceback
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from marl_ribppo.config import ConfigError
from marl_ribppo.study.spec import Run, StudySpec, spec_from_mapping

STUDY_FILE = "study.json"
EVAL_FILE = "eval.json"
TIMING_FILE = "timing.json"
SESSION_KEY = "session_started"  # timing.json while a run trains: when its session began
ERROR_FILE = "error.txt"


@dataclass(frozen=True)
class StudyResult:
    out: Path
    runs: int
    done: int
    failed: list[str]
    results: Path | None
    seconds: float


def _check_study_dir(out: Path, spec: StudySpec) -> bool:
    """True when DIR holds this study already; a `ConfigError` when it holds another."""
    path = out / STUDY_FILE
    if not path.is_file():
        if (out / "runs").exists():
            raise ConfigError(f"{out}: has runs/ but no {STUDY_FILE}; use another --out")
        return False
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
        identity = saved["identity"]
    except (ValueError, KeyError, TypeError):
        raise ConfigError(f"{path}: malformed study file") from None
    if identity != spec.identity():
        old = saved.get("spec", {})
        new = spec.to_dict()
        diffs = [k for k in sorted(set(old) | set(new)) if k != "name" and old.get(k) != new.get(k)]
        raise ConfigError(
            f"{out}: holds another study (differs in {', '.join(diffs) or 'its identity'}); "
            "resume it with the same spec or choose another --out"
        )
    recorded = saved.get(SCENARIO_DIGESTS)
    if isinstance(recorded, dict):  # (a study.json from before digests were kept has none)
        now = scenario_digests(spec)
        changed = [s for s in spec.scenarios if s in recorded and recorded[s] != now[s]]
        if changed:
            raise ConfigError(
                f"{out}: scenario {changed[0]!r} changed since the study started (sha256 "
                f"{str(recorded[changed[0]])[:12]} -> {now[changed[0]][:12]}); its finished "
                "runs trained on the old one: restore it, or start the study in another --out"
            )
    return True


SCENARIO_DIGESTS = "scenario_sha256"
"""study.json's key for the digest of each scenario as its runs train on it."""


def scenario_digests(spec: StudySpec) -> dict[str, str]:
    """sha256 of each of the spec's scenarios, resolved with its ``env_overrides``
    (`marl_ribppo.scenario.scenario_digest`, the digest campaigns keep)."""
    from marl_ribppo.scenario import load_scenario, scenario_digest

    return {
        s: scenario_digest(load_scenario(s, **spec.env_overrides).to_dict()) for s in spec.scenarios
    }


def scenario_files(spec: StudySpec, out: Path) -> dict[str, str]:
    """What each run names as its scenario: the spec's name, or, with ``env_overrides``, a
    TOML file of the overridden scenario under ``DIR/scenarios/``."""
    if not spec.env_overrides:
        return {s: s for s in spec.scenarios}
    import tomli_w

    from marl_ribppo.scenario import load_scenario

    folder = out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    for scenario in spec.scenarios:
        config = load_scenario(scenario, **spec.env_overrides)
        path = folder / f"{Path(scenario).stem}.toml"
        path.write_text(tomli_w.dumps(config.to_dict()), encoding="utf-8")
        files[scenario] = str(path.resolve())
    return files


MAX_WORKERS = 64
"""The most runs `run_study` trains at a time (``--workers``), as `verification.matrix`'s
and robust training's campaign workers; each holds its own environments and learner."""


def run_study(
    spec: StudySpec,
    out: Path,
    *,
    workers: int = 1,
    log: TextIO | None = None,
    max_runs: int | None = None,
    backend: str = "process",
    address: str | None = None,
) -> StudyResult:
    """Run (or resume) every run of ``spec`` into ``out``, then aggregate (module doc).

    ``max_runs`` stops after that many runs were attempted, as an interruption would.
    """
    from marl_ribppo.rundir import (
        STUDY_DIR,
        check_out_kind,
        check_output_dir,
        locked,
        record_provenance,
    )
    from marl_ribppo.study.aggregate import write_results

    if isinstance(workers, bool) or not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers must be in [1, {MAX_WORKERS}], got {workers}")
    if backend not in ("process", "ray"):
        raise ConfigError(f"--backend: {backend!r} is not one of process, ray")
    if address is not None and backend != "ray":
        raise ConfigError("--address: only with --backend ray")
    if backend == "ray":
        from marl_ribppo.remote import require_ray

        require_ray()  # before the study directory is written
    stream = log if log is not None else sys.stderr
    t0 = time.perf_counter()
    check_output_dir(out, "--out")
    check_out_kind(out, STUDY_DIR)
    resumed = _check_study_dir(out, spec)
    with locked(out, "study"):
        record_provenance(out, "experiment")
        if not resumed:
            payload = {
                "identity": spec.identity(),
                "spec": spec.to_dict(),
                SCENARIO_DIGESTS: scenario_digests(spec),
            }
            (out / STUDY_FILE).write_text(json.dumps(payload, indent=2) + "\n")
        names = scenario_files(spec, out)
        runs = spec.runs()
        todo = [r for r in runs if not (out / r.relative_dir / EVAL_FILE).is_file()]
        if max_runs is not None:
            todo = todo[:max_runs]
        progress = _Progress(runs, len(runs) - len(todo), stream, out, workers)
        if backend == "ray":
            _run_ray(spec, out, todo, names, workers, progress, address)
        elif workers == 1:
            for run in todo:
                progress.start(run)
                progress.end(run, execute_run(spec.to_dict(), str(out), run, names[run.scenario]))
        elif todo:
            # no more processes than runs left to train
            _run_pool(spec, out, todo, names, min(workers, len(todo)), progress)
        results = write_results(spec, out)
    return _study_result(spec, out, results, t0)


def report_study(spec: StudySpec, out: Path) -> StudyResult:
    """Rewrite ``results.json`` and ``results.md`` from the runs finished so far, training
    nothing (``experiment --report-only``); ``out`` must hold this study."""
    from marl_ribppo.rundir import locked
    from marl_ribppo.study.aggregate import write_results

    t0 = time.perf_counter()
    if not _check_study_dir(out, spec):
        raise ConfigError(f"{out}: holds no study ({STUDY_FILE} missing); nothing to report")
    with locked(out, "study"):
        results = write_results(spec, out)
    return _study_result(spec, out, results, t0)


def _study_result(spec: StudySpec, out: Path, results: Path, t0: float) -> StudyResult:
    """What the study directory holds now: runs done and failed, the aggregate's path."""
    runs = spec.runs()
    failed = [r.name for r in runs if (out / r.relative_dir / ERROR_FILE).is_file()]
    done = sum(1 for r in runs if (out / r.relative_dir / EVAL_FILE).is_file())
    return StudyResult(out, len(runs), done, failed, results, time.perf_counter() - t0)


def _run_pool(
    spec: StudySpec,
    out: Path,
    todo: Sequence[Run],
    names: dict[str, str],
    workers: int,
    progress: _Progress,
) -> None:
    import multiprocessing

    from marl_ribppo.rundir import die_with_parent

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=die_with_parent) as pool:
        pending: dict[Future[str | None], Run] = {}
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < workers:
                run = queue.pop(0)
                progress.start(run)
                future = pool.submit(
                    execute_run, spec.to_dict(), str(out), run, names[run.scenario]
                )
                pending[future] = run
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                progress.end(pending.pop(future), future.result())


def _run_ray(
    spec: StudySpec,
    out: Path,
    todo: Sequence[Run],
    names: dict[str, str],
    workers: int,
    progress: _Progress,
    address: str | None,
) -> None:
    from marl_ribppo.remote import connect_ray, in_flight, pack_run, write_into

    ray, started = connect_ray(workers, address)
    try:
        task = ray.remote(num_cpus=1)(execute_run_remote)

        def submit(run: Run) -> Any:
            run_dir = out / run.relative_dir
            scenario = names[run.scenario]
            text = Path(scenario).read_text(encoding="utf-8") if scenario != run.scenario else None
            packed = pack_run(run_dir) if run_dir.is_dir() else None
            progress.start(run)
            return task.remote(spec.to_dict(), run, scenario, text, packed)

        for run, (error, result) in in_flight(ray, todo, submit, workers):
            if result is not None:
                write_into(result, out / run.relative_dir)
            progress.end(run, error)
    finally:
        if started:
            ray.shutdown()


def execute_run_remote(
    spec_data: dict[str, Any],
    run: Run,
    scenario: str,
    scenario_text: str | None,
    packed: Any,
) -> tuple[str | None, Any]:
    """A Ray task: `execute_run` in a scratch directory of this node, from the run directory
    ``packed`` (None for a new run) and, when the run reads a scenario file, its text; the
    error (None on success) and the run directory, packed. The driver's path of the scenario
    file stands in the returned files, the node's in the files the run reads here."""
    import shutil
    import tempfile

    from marl_ribppo.remote import pack_run, write_into

    scratch = Path(tempfile.mkdtemp(prefix="marl_ribppo_study_"))
    try:
        run_dir = scratch / run.relative_dir
        local = scenario
        if scenario_text is not None:
            path = scratch / "scenarios" / Path(scenario).name
            path.parent.mkdir(parents=True)
            path.write_text(scenario_text, encoding="utf-8")
            local = str(path)
        if packed is not None:
            write_into(packed, run_dir)
            _replace_path(run_dir, scenario, local)
        error = execute_run(spec_data, str(scratch), run, local)
        if not run_dir.is_dir():
            return error, None
        _replace_path(run_dir, local, scenario)
        return error, pack_run(run_dir)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _replace_path(run_dir: Path, old: str, new: str) -> None:
    """``old`` by ``new`` in the run's TOML and JSON files (quoted as a string in both)."""
    if old == new:
        return
    before, after = json.dumps(old), json.dumps(new)
    for path in run_dir.rglob("*"):
        if path.suffix in (".toml", ".json") and path.is_file():
            text = path.read_text(encoding="utf-8")
            if before in text:
                path.write_text(text.replace(before, after), encoding="utf-8")


def estimate_left(out: Path, runs: Sequence[Run], workers: int) -> float | None:
    """Seconds until the runs of ``runs`` that are neither done nor failed are done, or None
    while no run has finished.

    Each left run is expected to take the mean wall clock (training plus evaluation, from
    ``timing.json``) of the finished runs of its scenario and algorithm, else of its
    algorithm, else of every finished run; ``workers`` of them run at a time. A run in
    flight counts whole. The finished runs' times were measured under the study's own load,
    so their sum over ``workers`` is the wall clock to expect.
    """
    seconds: dict[tuple[str, str], list[float]] = {}
    left = []
    for run in runs:
        run_dir = out / run.relative_dir
        if (run_dir / EVAL_FILE).is_file():
            timing = _read_timing(run_dir)
            total = timing.get("train_seconds", 0.0) + timing.get("eval_seconds", 0.0)
            if total > 0:
                seconds.setdefault((run.scenario, run.algo), []).append(total)
        elif not (run_dir / ERROR_FILE).is_file():
            left.append(run)
    if not seconds:
        return None
    everything = [t for ts in seconds.values() for t in ts]
    by_algo: dict[str, list[float]] = {}
    for (_, algo), ts in seconds.items():
        by_algo.setdefault(algo, []).extend(ts)
    total = 0.0
    for run in left:
        ts = seconds.get((run.scenario, run.algo)) or by_algo.get(run.algo) or everything
        total += sum(ts) / len(ts)
    return total / max(1, min(workers, len(left)))


class _Progress:
    """One line per run start and end: the study's count and the time left (`estimate_left`)."""

    def __init__(
        self, runs: Sequence[Run], done: int, stream: TextIO, out: Path, workers: int
    ) -> None:
        self.total, self.done, self.stream = len(runs), done, stream
        self.out, self.runs, self.workers = out, runs, workers
        self.failed = 0

    def start(self, run: Run) -> None:
        self._say(f"experiment: [{self.done}/{self.total}] starting {run.name}")

    def end(self, run: Run, error: str | None) -> None:
        if error is None:
            self.done += 1
            verdict = "done"
        else:
            self.failed += 1
            verdict = f"FAILED ({error})"
        left = estimate_left(self.out, self.runs, self.workers)
        eta = "" if left is None else f"; about {left / 60:.0f} min left"
        self._say(
            f"experiment: [{self.done}/{self.total}] {run.name} {verdict}; {self.failed} failed"
            + eta
        )

    def _say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)


def execute_run(spec_data: dict[str, Any], out: str, run: Run, scenario: str) -> str | None:
    """Train (or resume) and evaluate one run; None on success, else the error's summary
    (the traceback goes to the run's ``error.txt``). Runs in a worker process too."""
    from marl_ribppo.ppo.evaluate import evaluate, write_json
    from marl_ribppo.ppo.results import TrainingInterrupted
    from marl_ribppo.ppo.runs import completed_steps, holds_run, train_run

    spec = spec_from_mapping(spec_data)
    run_dir = Path(out) / run.relative_dir
    error_file = run_dir / ERROR_FILE
    timing = recover_timing(run_dir)
    session: float | None = None
    try:
        config = spec.train_config(Run(scenario, run.algo, run.seed))
        started = time.perf_counter()
        if not holds_run(run_dir) or completed_steps(run_dir, config) < config.total_steps:
            # Marked first, so that a kill with no chance to write (SIGKILL, SIGTERM)
            # still leaves what the next resume needs to count this session.
            run_dir.mkdir(parents=True, exist_ok=True)
            session = time.time()
            _write_timing(run_dir, {**timing, SESSION_KEY: session})
            train_run(config, run_dir, resume=holds_run(run_dir), quiet=True)
            session = None
            timing["train_seconds"] = (
                timing.get("train_seconds", 0.0) + time.perf_counter() - started
            )
        started = time.perf_counter()
        report = evaluate(run_dir, spec.eval_episodes, seed=spec.eval_seed, policy=spec.eval_policy)
        timing["eval_seconds"] = time.perf_counter() - started
        report["run"] = run.name
        write_json(report, run_dir / EVAL_FILE)
        error_file.unlink(missing_ok=True)
        return None
    except (KeyboardInterrupt, TrainingInterrupted):
        if session is not None:  # counted by the resume, from the checkpoint just saved
            timing[SESSION_KEY] = session
        raise  # an interruption, not a failure: the run resumes from its checkpoint
    except Exception as exc:  # a crashed run is recorded; the study goes on
        summary = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            error_file.write_text(traceback.format_exc(), encoding="utf-8")
        except OSError as write_error:  # the disk that failed the run fails this too
            summary += f" ({ERROR_FILE} not written: {write_error.strerror or write_error})"
        return summary
    finally:
        if run_dir.is_dir():
            with contextlib.suppress(OSError):  # timing is a convenience, never the error
                _write_timing(run_dir, timing)


def _read_timing(run_dir: Path) -> dict[str, float]:
    try:
        data = json.loads((run_dir / TIMING_FILE).read_text(encoding="utf-8"))
        return {k: float(v) for k, v in data.items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def _write_timing(run_dir: Path, timing: dict[str, float]) -> None:
    from marl_ribppo.rundir import write_json_atomically

    write_json_atomically(run_dir / TIMING_FILE, timing, indent=1)


def recover_timing(run_dir: Path) -> dict[str, float]:
    """The run's timing, with the training time of a session that was killed before it could
    write it: from the session's start (``SESSION_KEY``, in wall-clock seconds) to the last
    write of the trained files, the progress the resume keeps (what came after it is
    trained again, and counted in the session that does)."""
    timing = _read_timing(run_dir)
    began = timing.pop(SESSION_KEY, None)
    if began is not None:
        from marl_ribppo.ppo.runs import TRAINED_FILES

        written = [(run_dir / f).stat().st_mtime for f in TRAINED_FILES if (run_dir / f).is_file()]
        if written and max(written) > began:
            timing["train_seconds"] = timing.get("train_seconds", 0.0) + max(written) - began
    return timing
