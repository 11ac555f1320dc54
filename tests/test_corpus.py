"""The corpus of malformed inputs (`tests/malformed_inputs.py`), each case checked the same way:

- the exit code (2 for bad input; 1 for ``scenarios validate`` of an invalid file) or the
  exception type;
- one line of message that contains the case's name of the problem;
- no traceback;
- nothing written or changed on disk (the working directory included).

The fault cases (`FAULT_CASES`) make the file system fail in-process (a read-only file
system, a full disk, monkeypatched: chmod does not stop root): one ``error:`` line, the last
one, and what was already written (a checkpoint, a campaign's records) left as it was.

Everything runs in-process through ``marl_ribppo.cli.main``; the locks need a second
process, which `test_a_locked_directory_names_its_holder` starts.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from malformed_inputs import (
    CHECKPOINT_CASES,
    CLI_CASES,
    DIRECTORY_CASES,
    FALSIFY,
    FAULT_CASES,
    FILE_CASES,
    REPLAY_CASES,
    SCENARIO_CASES,
    CheckpointCase,
    CliCase,
    DirectoryCase,
    FaultCase,
    FileCase,
    ReplayCase,
    ScenarioCase,
    Snapshot,
    _api_cases,
    edited_counterexample,
    make_files,
    scenario_text,
)

from marl_ribppo.cli import main

ROOT = Path(__file__).resolve().parent
SHIPPED_CX = sorted((ROOT / "verification" / "counterexamples").glob("*.json"))
TINY = ["--num-steps", "8", "--num-envs", "1", "--update-epochs", "1", "--num-minibatches", "1"]


def one_error_line(err: str, names: str) -> None:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert names in lines[0], (names, lines[0])


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


def test_the_corpus_has_its_sizes() -> None:
    assert len(SCENARIO_CASES) >= 20
    assert len(_api_cases()) >= 20
    assert len(CLI_CASES) >= 20
    assert len(CHECKPOINT_CASES) >= 10
    assert len(REPLAY_CASES) >= 10
    assert len(DIRECTORY_CASES) >= 10
    assert len(FILE_CASES) >= 20
    assert len(FAULT_CASES) >= 10


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary working directory (nothing a case does may land in the real one)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


# --------------------------------------------------------------------------- scenario files


@pytest.mark.parametrize("case", SCENARIO_CASES, ids=lambda c: c.id)
def test_malformed_scenario_files(case: ScenarioCase, workdir: Path, capsys) -> None:
    path = workdir / "bad.toml"
    path.write_text(scenario_text(case))
    before = Snapshot.of(workdir)
    code, err = run_cli(["scenarios", "validate", str(path)], capsys)
    assert code == 1  # a negative verdict on the file
    one_error_line(err, case.names)
    assert Snapshot.of(workdir) == before


# --------------------------------------------------------------------------- API calls


@pytest.mark.parametrize("case", _api_cases(), ids=lambda c: c.id)
def test_malformed_api_calls(case, workdir: Path) -> None:
    before = Snapshot.of(workdir)
    with pytest.raises(case.error) as info:
        case.call()
    message = str(info.value)
    assert "\n" not in message and case.names in message, message
    assert Snapshot.of(workdir) == before


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A tiny trained run, a tiny campaign, and a shipped counterexample file."""
    root = tmp_path_factory.mktemp("corpus")
    run = root / "run"
    argv = ["train", "--algo", "ppo", "--total-steps", "16", "--out", str(run), *TINY]
    assert main(argv) == 0
    campaign = root / "campaign"
    assert main([*FALSIFY, "--out", str(campaign)]) == 0
    file = root / "a_file"
    file.write_text("not a directory")
    return {"run": run, "campaign": campaign, "cx": SHIPPED_CX[0], "file": file}


def fill(argv: tuple[str, ...], tmp: Path, fixtures: dict[str, Path]) -> list[str]:
    """``argv`` with ``{tmp}``, ``{run}``, ``{cx}``, ``{campaign}`` and ``{file}`` filled in."""
    values = {"tmp": str(tmp), "run": str(fixtures["run"]), "cx": str(fixtures["cx"])}
    values["campaign"] = str(fixtures["campaign"])
    values["file"] = str(fixtures["file"])
    return [a.format(**values) for a in argv]


# --------------------------------------------------------------------------- CLI flags


def refused_untouched(
    argv: tuple[str, ...], code: int, names: str, workdir: Path, fixtures, capsys
) -> None:
    """``argv`` exits ``code`` with one error line naming ``names``, and changes nothing in
    the working directory or the shared run and campaign."""
    watched = [workdir, fixtures["run"], fixtures["campaign"]]
    before = [Snapshot.of(p) for p in watched]
    got, err = run_cli(fill(argv, workdir, fixtures), capsys)
    assert got == code
    one_error_line(err, names)
    assert [Snapshot.of(p) for p in watched] == before


@pytest.mark.parametrize("case", CLI_CASES, ids=lambda c: c.id)
def test_malformed_command_lines(case: CliCase, workdir: Path, fixtures, capsys) -> None:
    refused_untouched(case.argv, case.code, case.names, workdir, fixtures, capsys)


def test_the_cli_knows_its_commands() -> None:
    from marl_ribppo.cli import COMMANDS, build_parser

    parser = build_parser()
    assert set(parser._subparsers._group_actions[0].choices) == set(COMMANDS)


# --------------------------------------------------------------------------- files


@pytest.mark.parametrize("case", FILE_CASES, ids=lambda c: c.id)
def test_malformed_files_and_outputs(case: FileCase, workdir: Path, fixtures, capsys) -> None:
    make_files(case, workdir)
    refused_untouched(case.argv, case.code, case.names, workdir, fixtures, capsys)


# --------------------------------------------------------------------------- faults


def _kept(snapshot: Snapshot, prefixes: tuple[str, ...]) -> dict[str, tuple[int, int, bytes]]:
    return {k: v for k, v in snapshot.files.items() if k.startswith(prefixes)}


@pytest.mark.parametrize("case", FAULT_CASES, ids=lambda c: c.id)
def test_file_system_faults(
    case: FaultCase, workdir: Path, fixtures, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    argv = list(case.prepare(workdir, fixtures))
    watched = [fixtures["run"], fixtures["campaign"]]
    before, others = Snapshot.of(workdir), [Snapshot.of(p) for p in watched]
    with monkeypatch.context() as mp:
        case.patch(mp)
        code, err = run_cli(argv, capsys)
    after = Snapshot.of(workdir)
    assert code == 2, err
    assert "Traceback" not in err, err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1 and errors[0] == lines[-1], err
    assert case.names in errors[0], (case.names, errors[0])
    assert _kept(after, case.kept) == _kept(before, case.kept)
    assert not [k for k in set(after.files) - set(before.files) if ".tmp" in k], after.files
    assert [Snapshot.of(p) for p in watched] == others


# --------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("case", CHECKPOINT_CASES, ids=lambda c: c.id)
def test_broken_checkpoints(case: CheckpointCase, workdir: Path, fixtures, capsys) -> None:
    run = workdir / "run"
    shutil.copytree(fixtures["run"], run)
    case.damage(run)
    before = Snapshot.of(workdir)
    code, err = run_cli([a.format(run=run) for a in case.command], capsys)
    assert code == 2
    one_error_line(err, case.names)
    assert Snapshot.of(workdir) == before


def test_a_learned_hdv_from_a_nan_checkpoint_is_refused(workdir: Path, fixtures, capsys) -> None:
    from malformed_inputs import _edit_checkpoint, _nan_weights

    run = workdir / "run"
    shutil.copytree(fixtures["run"], run)
    _edit_checkpoint(_nan_weights)(run)
    scenario = workdir / "learned.toml"
    scenario.write_text(
        f'name = "l"\n[[hdv]]\nlane = 0\nx = 30.0\npolicy = "learned"\nparams = {{ run = "{run}" }}\n'
    )
    before = Snapshot.of(workdir)
    code, err = run_cli(["simulate", "--scenario", str(scenario), "--episodes", "1"], capsys)
    assert code == 2
    one_error_line(err, "NaN")
    assert Snapshot.of(workdir) == before


# --------------------------------------------------------------------------- replay files


@pytest.mark.parametrize("case", REPLAY_CASES, ids=lambda c: c.id)
def test_malformed_counterexample_files(case: ReplayCase, workdir: Path, capsys) -> None:
    original = json.loads(SHIPPED_CX[0].read_text())
    path = workdir / "cx.json"
    path.write_text(json.dumps(edited_counterexample(original, case)))
    before = Snapshot.of(workdir)
    code, err = run_cli(["replay", str(path)], capsys)
    assert code == 2
    one_error_line(err, case.names)
    assert Snapshot.of(workdir) == before


def test_unreadable_counterexample_files(workdir: Path, capsys) -> None:
    for text, names in (("{not json", "not JSON"), ("[1, 2]", "not a JSON object")):
        path = workdir / "cx.json"
        path.write_text(text)
        code, err = run_cli(["replay", str(path)], capsys)
        assert code == 2
        one_error_line(err, names)
    code, err = run_cli(["replay", str(workdir / "missing.json")], capsys)
    assert code == 2
    one_error_line(err, "not found")


# --------------------------------------------------------------------------- directories


@pytest.mark.parametrize("case", DIRECTORY_CASES, ids=lambda c: c.id)
def test_malformed_run_and_campaign_directories(
    case: DirectoryCase, workdir: Path, fixtures, capsys
) -> None:
    argv = list(case.prepare(workdir, fixtures))
    before = Snapshot.of(workdir)
    code, err = run_cli(argv, capsys)
    assert code == 2
    one_error_line(err, case.names)
    assert Snapshot.of(workdir) == before


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


HOLD = """
import sys, time
from pathlib import Path
from marl_ribppo.rundir import locked
with locked(Path(sys.argv[1]), "test"):
    print("held", flush=True)
    time.sleep(120)
"""


@pytest.mark.parametrize("kind", ["campaign", "run"])
def test_a_locked_directory_names_its_holder(kind: str, workdir: Path, fixtures, capsys) -> None:
    target = workdir / kind
    shutil.copytree(fixtures[kind], target)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(target)],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        before = Snapshot.of(workdir)
        if kind == "campaign":
            argv = [*FALSIFY, "--out", str(target)]
        else:
            argv = ["train", "--resume", str(target), "--total-steps", "32"]
        code, err = run_cli(argv, capsys)
        assert code == 2
        one_error_line(err, f"in use by process {holder.pid}")
        assert Snapshot.of(workdir) == before
    finally:
        holder.kill()
        holder.wait()
    # The holder died without releasing anything: its lock is simply taken over.
    if kind == "campaign":
        assert main([*FALSIFY, "--out", str(target)]) == 0
    else:
        assert main(["train", "--resume", str(target), "--total-steps", "24"]) == 0
    entries = json.loads((target / "provenance.json").read_text())
    assert entries[-1]["pid"] == os.getpid()
    assert {"command", "versions", "git_commit", "time", "host"} <= set(entries[-1])
