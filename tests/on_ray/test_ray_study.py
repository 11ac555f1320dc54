"""``experiment --backend ray``: each run a Ray task that carries the spec, the overridden
scenario file and the run directory by value; the study directory the process backend
writes, and a resume after a kill that lost one run."""

import json
import shutil
from pathlib import Path

import pytest

from marl_ribppo.remote import RAY_MINIMUM

pytest.importorskip("ray", minversion=RAY_MINIMUM)  # a bare folder named ray has none

from marl_ribppo.cli import main

pytestmark = pytest.mark.ray

TINY = """
name = "tiny"
algorithms = ["ppo", "ribppo-s"]
scenarios = ["normal"]
seeds = [0]
total_steps = 32
eval_episodes = 2
eval_seed = 7

[train]
num_envs = 1
num_steps = 8
update_epochs = 1
num_minibatches = 1
checkpoint_every = 1
max_cycles = 12

[env_overrides]
duration = 8.0
"""
RUNS = ("normal/ppo/seed_0", "normal/ribppo-s/seed_0")


def evaluation(out: Path, run: str) -> dict:
    """The run's evaluation; its scenario path must be the study directory's own file."""
    data = json.loads((out / "runs" / run / "eval.json").read_text())
    assert data.pop("scenario") == str((out / "scenarios" / "normal.toml").resolve())
    return data


def test_a_study_on_ray_writes_what_processes_write(tmp_path: Path) -> None:
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    local, remote = tmp_path / "p", tmp_path / "r"
    assert main(["experiment", str(spec), "--out", str(local)]) == 0
    argv = ["experiment", str(spec), "--out", str(remote), "--backend", "ray", "--workers", "2"]
    assert main(argv) == 0
    for run in RUNS:
        assert evaluation(remote, run) == evaluation(local, run)
        config = (remote / "runs" / run / "config.toml").read_text()
        assert str((remote / "scenarios" / "normal.toml").resolve()) in config  # the driver's
        assert "marl_ribppo_study_" not in config
        assert (remote / "runs" / run / "checkpoint.pt").is_file()
    assert (
        json.loads((remote / "results.json").read_text())["normal"].keys()
        == json.loads((local / "results.json").read_text())["normal"].keys()
    )
    # A run lost (its directory removed) runs again on Ray; the finished one is kept.
    shutil.rmtree(remote / "runs" / RUNS[1])
    kept = (remote / "runs" / RUNS[0] / "eval.json").stat().st_mtime_ns
    assert main(argv) == 0
    assert (remote / "runs" / RUNS[0] / "eval.json").stat().st_mtime_ns == kept
    assert evaluation(remote, RUNS[1]) == evaluation(local, RUNS[1])
