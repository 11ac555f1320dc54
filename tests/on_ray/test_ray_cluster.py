"""``falsify --backend ray --address`` against a Ray head started with ``ray start --head`` on
127.0.0.1: the CLI end to end, with the records of the process backend."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from marl_ribppo.remote import RAY_MINIMUM

ray = pytest.importorskip("ray", minversion=RAY_MINIMUM)  # a bare folder named ray has none

from marl_ribppo.cli import main as marl_main  # noqa: E402

pytestmark = pytest.mark.ray

RAY = str(Path(sys.executable).with_name("ray"))
FLAGS = ["--family", "cut_in", "--sampler", "random", "--budget", "6", "--seed", "2"]
FLAGS += ["--shield", "off", "--workers", "2", "--max-counterexamples", "1"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def default_signals():
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


@pytest.fixture
def head():
    """A one-node cluster of 2 CPUs (``ray start --head --block`` in a session of its own),
    stopped with everything it started by signalling that session."""
    port = free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    start = [RAY, "start", "--head", "--block", "--node-ip-address", "127.0.0.1"]
    start += ["--port", str(port), "--num-cpus", "2", "--include-dashboard", "false"]
    proc = subprocess.Popen(
        [*start, "--disable-usage-stats"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=default_signals,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert proc.poll() is None, "ray start --head exited"
                assert time.monotonic() < deadline, "the Ray head did not come up in 120 s"
                time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def lines(out):
    text = (out / "evaluations.jsonl").read_text()
    return sorted(text.splitlines(), key=lambda line: json.loads(line)["index"])


def test_falsify_on_a_cluster_address(head, tmp_path):
    assert marl_main(["falsify", *FLAGS, "--out", str(tmp_path / "p")]) == 0
    argv = ["falsify", *FLAGS, "--backend", "ray", "--address", head, "--out", str(tmp_path / "r")]
    assert marl_main(argv) == 0
    assert not ray.is_initialized()  # the campaign disconnected; the cluster stays up
    assert lines(tmp_path / "r") == lines(tmp_path / "p")
    assert sorted(p.name for p in (tmp_path / "r" / "counterexamples").iterdir()) == sorted(
        p.name for p in (tmp_path / "p" / "counterexamples").iterdir()
    )


def test_an_unreachable_address_is_one_line(tmp_path, capsys):
    port = free_port()  # nothing listens there
    argv = ["falsify", *FLAGS, "--backend", "ray", "--address", f"127.0.0.1:{port}"]
    assert marl_main([*argv, "--out", str(tmp_path / "x")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot start or reach 127.0.0.1" in err[0], err
    assert not (tmp_path / "x" / "evaluations.jsonl").exists()
