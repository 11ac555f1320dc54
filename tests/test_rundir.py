"""Directory locks, provenance records, and worker processes that die with their parent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from marl_ribppo.config import ConfigError
from marl_ribppo.rundir import (
    check_output_dir,
    check_output_file,
    check_outputs_apart,
    locked,
    record_provenance,
)


def _default_signals() -> None:
    """The child starts with default dispositions, whatever this process inherited."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def test_the_lock_is_reentrant_within_a_process(tmp_path: Path) -> None:
    with locked(tmp_path / "d") as first, locked(tmp_path / "d") as second:
        assert first == second
        data = json.loads((tmp_path / "d" / ".lock").read_text())
        assert data["pid"] == os.getpid()
    with locked(tmp_path / "d"):  # released after the outer block: taken again at once
        pass


def test_a_second_process_is_refused_with_the_holders_pid(tmp_path: Path) -> None:
    code = (
        "import sys; from pathlib import Path; from marl_ribppo.rundir import locked\n"
        "try:\n"
        "    with locked(Path(sys.argv[1])):\n"
        "        print('took it')\n"
        "except Exception as exc:\n"
        "    print(type(exc).__name__, exc)\n"
    )
    with locked(tmp_path / "d"):
        out = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / "d")],
            capture_output=True,
            text=True,
            preexec_fn=_default_signals,
        )
    assert out.stdout.startswith("DirectoryLocked"), out.stdout + out.stderr
    assert f"in use by process {os.getpid()}" in out.stdout


def test_provenance_appends_one_entry_per_invocation(tmp_path: Path) -> None:
    record_provenance(tmp_path, "run")
    record_provenance(tmp_path, "run")
    entries = json.loads((tmp_path / "provenance.json").read_text())
    assert len(entries) == 2
    assert entries[0]["kind"] == "run" and entries[0]["command"] == sys.argv
    assert entries[0]["versions"]["marl-ribppo"] != "not installed"
    commit = entries[0]["git_commit"]
    assert commit is None or len(commit.split("+")[0]) == 40


def test_output_paths_are_checked_before_any_work(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        check_output_dir(tmp_path / "file", "--out")
    with pytest.raises(ConfigError, match="is a directory"):
        check_output_file(tmp_path, "--json")
    check_output_dir(tmp_path / "new" / "dir", "--out")
    check_output_file(tmp_path / "new.json", "--json")


def test_an_output_may_not_overwrite_what_the_command_reads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text("x")
    scene = tmp_path / "scene.toml"
    scene.write_text("y")
    reads = [("ego run", run), ("scenario file", scene)]
    monkeypatch.chdir(tmp_path)
    # inside the run, however it is spelled: relative, through a link, a new file
    (tmp_path / "link").symlink_to(run)
    os.link(scene, tmp_path / "hard.toml")
    for out in (Path("run/config.toml"), tmp_path / "link" / "config.toml", run / "new" / "a"):
        with pytest.raises(ConfigError, match=r"^--json: .* lies inside the ego run .*run, wh"):
            check_outputs_apart([("--json", out)], reads)
    for out in (Path("scene.toml"), tmp_path / "hard.toml"):
        with pytest.raises(ConfigError, match=r"is the scenario file, which this command reads"):
            check_outputs_apart([("--out", None), ("--out", out)], reads)
    with pytest.raises(ConfigError, match=r"^--out: b is also the --json output"):
        check_outputs_apart([("--json", tmp_path / "b"), ("--out", Path("b"))], reads)
    # beside the run, or in a folder whose name merely starts like it: fine
    check_outputs_apart([("--json", tmp_path / "run.json"), ("--out", tmp_path / "run2/x")], reads)
    check_outputs_apart([("--json", None)], reads)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(condition, seconds: float = 120.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.2)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("job", ["falsify", "train"])
def test_workers_die_with_a_killed_parent(job: str, tmp_path: Path) -> None:
    if job == "falsify":
        args = ["falsify", "--family", "cut_in", "--budget", "100000", "--workers", "2"]
        args += ["--out", str(tmp_path / "c"), "--shield", "off"]
    else:
        args = ["train", "--algo", "ppo", "--total-steps", "1000000", "--num-envs", "2"]
        args += ["--out", str(tmp_path / "r"), "--num-steps", "8", "--update-epochs", "1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "marl_ribppo.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )
    try:
        assert _wait_for(lambda: len(_children(proc.pid)) >= 2), "the workers never started"
        workers = _children(proc.pid)
        assert _wait_for(lambda: (tmp_path / ("c" if job == "falsify" else "r")).exists())
        time.sleep(1.0)  # let the workers get busy
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert _wait_for(lambda: not any(_alive(w) for w in workers), 60.0), workers
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.stderr is not None
    assert "Traceback" not in proc.stderr.read()


def _fake_runs(tmp_path: Path) -> tuple[Path, Path]:
    """An ego run and an adversary run as far as their config.toml goes (what the kind is
    read from): every command below refuses them before it reads anything else."""
    import tomli_w

    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.ppo.config import TrainConfig

    ego, adversary = tmp_path / "ego_run", tmp_path / "adv_run"
    for directory, config in ((ego, TrainConfig()), (adversary, AdversaryConfig())):
        directory.mkdir()
        (directory / "config.toml").write_text(tomli_w.dumps(config.to_dict()))
    return ego, adversary


def test_a_run_of_the_other_kind_is_named_with_the_command_that_reads_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from marl_ribppo.cli import main
    from marl_ribppo.rundir import ADVERSARY_RUN, EGO_RUN, run_kind

    ego, adversary = _fake_runs(tmp_path)
    assert (run_kind(ego), run_kind(adversary), run_kind(tmp_path)) == (
        EGO_RUN,
        ADVERSARY_RUN,
        None,
    )
    before = sorted(p.name for p in tmp_path.rglob("*"))
    cases = [
        (["evaluate", str(adversary), "--episodes", "1"], f"{adversary}: holds an adversary run"),
        (["adversary", "evaluate", str(ego), "--episodes", "1"], f"{ego}: holds an ego run"),
        (
            [
                "falsify",
                "--family",
                "cut_in",
                "--ego",
                str(adversary),
                "--budget",
                "1",
                "--out",
                str(tmp_path / "f"),
            ],
            "holds an adversary run",
        ),
        (
            ["matrix", "--egos", str(adversary), "--opponents", "idm", "--episodes", "1"],
            "holds an adversary run",
        ),
        (
            ["adversary", "train", "--ego", str(adversary), "--out", str(tmp_path / "a")],
            "holds an adversary run",
        ),
        (
            ["adversary", "train", "--ego", "greedy", "--out", str(ego)],
            f"--out {ego}: holds an ego run (marl-ribppo train), not an adversary run",
        ),
        (
            ["train", "--out", str(adversary)],
            f"--out {adversary}: holds an adversary run (marl-ribppo adversary train)",
        ),
    ]
    for argv, message in cases:
        try:
            code = main(argv)
        except SystemExit as exc:  # an argparse error is not what is tested here
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and message in err and err.count("\n") == 1, (argv, err)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_outputs_that_cannot_be_written_are_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from marl_ribppo.cli import main
    from marl_ribppo.rundir import check_writable

    (tmp_path / "loop_a").symlink_to(tmp_path / "loop_b")
    (tmp_path / "loop_b").symlink_to(tmp_path / "loop_a")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    cases = {
        str(tmp_path / "loop_a"): "is a symbolic link that loops",
        str(tmp_path / "loop_a" / "run"): "is a symbolic link that loops",
        str(tmp_path / "dangling"): "is a symbolic link that points to nothing",
        str(tmp_path / ("x" * 300)): "is 300 bytes, longer than a file name may be (255)",
    }
    for out, message in cases.items():
        for argv in (["train", "--out", out], ["falsify", "--family", "cut_in", "--out", out]):
            assert main([*argv, "--total-steps", "64"] if argv[0] == "train" else argv) == 2
            err = capsys.readouterr().err
            assert message in err and err.count("\n") == 1, (argv, err)
    json_out = str(tmp_path / "dangling")
    assert main(["matrix", "--egos", "greedy", "--opponents", "idm", "--json", json_out]) == 2
    assert "points to nothing" in capsys.readouterr().err
    # a read-only file system (statvfs's flag), and a directory this user may not write
    import os as _os

    real = _os.statvfs
    flags = type("F", (), {"f_flag": _os.ST_RDONLY})
    monkeypatch.setattr(_os, "statvfs", lambda p: flags if Path(p) == tmp_path else real(p))
    with pytest.raises(ConfigError, match="is on a read-only file system"):
        check_writable(tmp_path / "run", "--out")
    monkeypatch.setattr(_os, "statvfs", real)
    monkeypatch.setattr(_os, "access", lambda p, mode: Path(p) != tmp_path)
    with pytest.raises(ConfigError, match=r"is not writable \(permission denied\)"):
        check_writable(tmp_path / "run" / "deeper", "--out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling", "loop_a", "loop_b"]


def test_an_os_error_met_while_writing_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full disk is found only when writing: torch's writer error becomes an OSError
    naming the checkpoint (the one on disk untouched), and every command prints one line."""
    import errno

    import torch

    from marl_ribppo import cli
    from marl_ribppo.ppo.checkpoint import save_checkpoint

    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"global_step": 1})
    before = path.read_bytes()

    def full(*args: object, **kwargs: object) -> None:
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 76352")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError, match="is the disk full") as caught:
        save_checkpoint(path, {"global_step": 2})
    assert caught.value.filename == str(path) and path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary left

    def no_space(args: object) -> int:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "metrics.csv"))

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    args = parser.parse_args(["train"])
    monkeypatch.setattr(args, "func", no_space, raising=False)
    monkeypatch.setattr(parser, "parse_args", lambda argv: args)
    assert cli.main(["train"]) == 2
    err = capsys.readouterr().err
    assert err == f"marl-ribppo: error: {tmp_path / 'metrics.csv'}: No space left on device\n"


def _sigterm_disposition(_: int) -> bool:
    return signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_a_worker_gets_sigterms_default_back_whatever_its_parent_installed() -> None:
    """A SIGTERM handler installed in the parent (torchrl's memory-map storages install one)
    is inherited by forked workers; without the default action a pool's ``terminate`` and
    the parent-death signal would not end them."""
    import multiprocessing

    from marl_ribppo.rundir import die_with_parent

    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        context = multiprocessing.get_context("fork")
        for initializer, default in ((None, False), (die_with_parent, True)):
            pool = context.Pool(1, initializer=initializer)
            try:
                assert pool.map(_sigterm_disposition, [0]) == [default]
            finally:
                pool.close()  # the workers leave on the sentinel, not by a signal
                pool.join()
    finally:
        signal.signal(signal.SIGTERM, previous)
    die_with_parent()  # in the main process: nothing changes
    assert signal.getsignal(signal.SIGTERM) is previous
