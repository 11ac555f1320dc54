"""The real ``marl-ribppo`` command, end to end with tiny budgets."""

import json
import subprocess
import sys

import pytest

from marl_ribppo.cli import main


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "marl_ribppo.cli", *args], capture_output=True, text=True
    )


def test_help_lists_commands():
    out = cli("--help")
    assert out.returncode == 0
    for command in ("simulate", "scenarios", "bench"):
        assert command in out.stdout


def test_simulate_prints_metrics_and_writes_json_and_gif(tmp_path):
    gif, js = tmp_path / "run.gif", tmp_path / "run.json"
    out = cli(
        "simulate",
        "--scenario",
        "cut_in",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--max-cycles",
        "6",
        "--gif",
        str(gif),
        "--json",
        str(js),
    )
    assert out.returncode == 0, out.stderr
    assert "distance_m" in out.stdout and "lane_changes" in out.stdout
    data = json.loads(js.read_text())
    assert [e["seed"] for e in data["episodes"]] == [3, 4]
    assert all(e["steps"] == 6 for e in data["episodes"])
    assert all(e["distance_m"] > 0 for e in data["episodes"])
    import imageio.v2 as imageio

    frames = imageio.mimread(gif)
    assert len(frames) == 7 and frames[0].std() > 10


def test_simulate_is_deterministic(tmp_path, capsys):
    assert (
        main(
            ["simulate", "--episodes", "1", "--seed", "5", "--ego", "random", "--max-cycles", "10"]
        )
        == 0
    )
    first = capsys.readouterr().out
    assert (
        main(
            ["simulate", "--episodes", "1", "--seed", "5", "--ego", "random", "--max-cycles", "10"]
        )
        == 0
    )
    assert capsys.readouterr().out == first


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["simulate", "--episodes", "0"], "--episodes must be >= 1"),
        (["simulate", "--hdv-policy", "teleport"], "unknown HDV policy 'teleport'"),
    ],
)
def test_bad_arguments_are_one_line_errors(args, message):
    out = cli(*args)
    assert out.returncode != 0
    assert message in out.stderr and "Traceback" not in out.stderr


def test_bench_env_runs_and_prints_ratios(tmp_path):
    js = tmp_path / "bench.json"
    out = cli("bench", "env", "--steps", "5", "--repeats", "1", "--json", str(js))
    assert out.returncode == 0, out.stderr
    assert "highway-v0, every vehicle controlled" in out.stdout and "ratio" in out.stdout
    table = json.loads(js.read_text())
    assert set(table["steps_per_s"]) == {
        "ours_all_agents",
        "highway_env_all_controlled",
        "ours_scripted_hdvs",
        "highway_env_one_controlled",
    }
    assert all(v > 0 for v in table["steps_per_s"].values())
