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
    from marl_ribppo.bench import envpool_available

    # EnvPool's rows and our like-for-like rows beside them only where it imports
    like_for_like = {"numpy_kinematic_b1", "numpy_kinematic_b64", "envpool_b1", "envpool_b64"}
    assert set(table["steps_per_s"]) == {
        "ours_all_agents",
        "highway_env_all_controlled",
        "ours_scripted_hdvs",
        "highway_env_one_controlled",
        "numpy_b1",
        "numpy_b64",
        "numpy_b64_ipm",
    } | (like_for_like if envpool_available() else set())
    assert all(v > 0 for v in table["steps_per_s"].values())
    assert "numpy B = 64" in out.stdout and "(scene-steps/s)" in out.stdout
    assert set(table["ratios"]) == set(table["targets"])
    from marl_ribppo.sim.kernels import backend_name

    assert table["kernels"] == backend_name()  # the CLI's process chose as this one does
    assert f"numpy simulator kernels: {table['kernels']}" in out.stdout
    # EnvPool is an optional install: without it, its rows are said to be left out
    # (tests/test_bench.py covers them with a stand-in)
    if not envpool_available():
        assert table["envpool"] is None
        assert "EnvPool: not importable (pip install envpool)" in out.stdout


def test_plot_risk_field_writes_a_png(tmp_path):
    out = tmp_path / "fields.png"
    result = cli("plot", "risk-field", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_obs_saves_the_channels(tmp_path):
    out = tmp_path / "obs.png"
    result = cli("render-obs", "--scenario", "dense", "--step", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert out.stat().st_size > 10_000
    result = cli("render-obs", "--scenario", "long_100m", "--step", "500", "--out", str(out))
    assert result.returncode != 0 and "episode ended before --step" in result.stderr


def test_bench_risk_runs(tmp_path):
    js = tmp_path / "risk.json"
    out = cli("bench", "risk", "--steps", "5", "--repeats", "1", "--json", str(js))
    assert out.returncode == 0, out.stderr
    assert "GrayscaleObservation" in out.stdout
    table = json.loads(js.read_text())
    assert table["shapes"]["ours_4ch_128x64"] == [4, 64, 128]
    assert table["risk_map"]["maps_per_s"] > 0


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys; import marl_ribppo.cli as c; c.build_parser();"
        "heavy = [m for m in ('torch', 'highway_env', 'cvxpy', 'matplotlib', 'stable_baselines3') if m in sys.modules];"
        "print(heavy); assert not heavy"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


SIMULATOR_COMMANDS = [
    ["simulate"],
    ["train", "--out", "x"],
    ["evaluate", "run"],
    ["falsify", "--family", "cut_in", "--out", "x"],
    ["experiment", "paper", "--out", "x"],
    ["robust-train", "--out", "x"],
    ["adversary", "train", "--out", "x"],
    ["matrix", "--egos", "greedy"],
]


@pytest.mark.parametrize("argv", SIMULATOR_COMMANDS, ids=lambda a: " ".join(a[:2]))
def test_every_env_building_command_takes_a_simulator_flag(argv, capsys):
    from marl_ribppo.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(argv).simulator is None  # as the scenario says
    assert parser.parse_args([*argv, "--simulator", "numpy"]).simulator == "numpy"
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args([*argv, "--simulator", "bullet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--simulator" in err and "'highway', 'numpy'" in err


def test_simulate_runs_on_the_numpy_simulator_with_the_same_metrics(capsys):
    argv = ["simulate", "--episodes", "1", "--seed", "5", "--ego", "random", "--max-cycles", "10"]
    assert main(argv) == 0
    highway = capsys.readouterr().out
    assert main([*argv, "--simulator", "numpy"]) == 0
    assert capsys.readouterr().out == highway


def test_experiment_simulator_joins_the_study_wide_scenario_overrides():
    from marl_ribppo.cli import _with_simulator
    from marl_ribppo.study.spec import load_spec

    spec = load_spec("paper")
    assert _with_simulator(spec, None) is spec
    assert _with_simulator(spec, "highway") is spec  # its scenarios run on highway-env already
    numpy = _with_simulator(spec, "numpy")
    assert numpy.env_overrides == {**spec.env_overrides, "simulator": "numpy"}
    assert numpy.identity() != spec.identity()  # a study directory of the other is refused
    assert _with_simulator(numpy, "numpy") is numpy


def test_commands_come_from_the_entry_point_group(monkeypatch, capsys):
    """Sub-commands of other packages plug in through `marl_ribppo.commands` (the verifier's
    four do); a group without the bench target is one error naming it."""
    from importlib import metadata

    from marl_ribppo import cli as lib_cli

    real = metadata.entry_points

    def added(**kwargs):
        found = list(real(**kwargs))
        if kwargs.get("group") == lib_cli.COMMAND_GROUP:
            found.append(metadata.EntryPoint("hello", f"{__name__}:_add_hello", kwargs["group"]))
        if kwargs.get("group") == "marl_ribppo.bench":
            return []
        return found

    monkeypatch.setattr(metadata, "entry_points", added)
    assert {"falsify", "replay", "matrix", "robust-train", "hello"} <= set(
        lib_cli.plugins(lib_cli.COMMAND_GROUP)
    )
    assert lib_cli.main(["hello"]) == 0
    assert capsys.readouterr().out == "hello\n"
    assert lib_cli.main(["bench", "falsify"]) == 2
    assert "'falsify': no installed package provides it" in capsys.readouterr().err


def _add_hello(sub):
    p = sub.add_parser("hello", help="say hello")
    p.set_defaults(func=lambda args: print("hello") or 0)


def test_an_interrupted_run_inside_a_command_exits_130(monkeypatch, capsys):
    """`experiment` (or any command) interrupted while a run trains: the run's checkpoint is
    saved and the command exits 130 with one line, as every command does on Ctrl-C."""
    from marl_ribppo import cli as lib_cli
    from marl_ribppo.ppo.results import TrainingInterrupted

    def interrupted(args):
        raise TrainingInterrupted(128)

    parser = lib_cli.build_parser()
    monkeypatch.setattr(lib_cli, "build_parser", lambda: parser)
    sub = next(a for a in parser._actions if a.dest == "command")
    sub.choices["experiment"].set_defaults(func=interrupted)
    assert lib_cli.main(["experiment", "spec.toml", "--out", "unused"]) == 130
    assert capsys.readouterr().err == "interrupted: interrupted at step 128; checkpoint saved\n"


@pytest.mark.parametrize(
    "argv",
    [
        ("train", "--config", "{bad}", "--out", "{tmp}/r"),
        ("adversary", "train", "--config", "{bad}", "--out", "{tmp}/r"),
        ("experiment", "{bad}", "--out", "{tmp}/r"),
        ("robust-train", "--config", "{bad}", "--out", "{tmp}/r"),
    ],
)
def test_a_config_file_that_is_not_utf8_is_one_error_naming_it(argv, tmp_path, capsys):
    from marl_ribppo.cli import main as lib_main

    bad = tmp_path / "latin1.toml"
    bad.write_bytes('algo = "caf\xe9"\n'.encode("latin-1"))
    args = [a.format(bad=bad, tmp=tmp_path) for a in argv]
    assert lib_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}: not UTF-8 text" in err[0]
    assert not (tmp_path / "r").exists()
