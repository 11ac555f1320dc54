"""`marl-ribppo experiment` end to end with a tiny spec: runs, resuming after a kill, the
aggregate's keys, failures recorded per run, refused specs, and the figures."""

from __future__ import annotations

import io
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from marl_ribppo.cli import main
from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.evaluate import METRICS
from marl_ribppo.study.runner import SESSION_KEY, recover_timing, run_study
from marl_ribppo.study.spec import load_spec, spec_from_mapping

TINY = """
name = "tiny"
algorithms = ["ppo", "ribppo-s"]
scenarios = ["normal"]
seeds = [0, 1]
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

[env_overrides.ego]
speed_step_from = "speed"
"""


def write_spec(tmp_path: Path, text: str = TINY) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_a_tiny_study_killed_and_resumed(tmp_path: Path, capsys, monkeypatch) -> None:
    spec_path = write_spec(tmp_path)
    out = tmp_path / "study"
    spec = load_spec(spec_path)
    assert [r.name for r in spec.runs()] == [
        "normal/ppo/seed_0",
        "normal/ppo/seed_1",
        "normal/ribppo-s/seed_0",
        "normal/ribppo-s/seed_1",
    ]
    # Interrupted between runs: one run done.
    first = run_study(spec, out, max_runs=1)
    assert first.done == 1 and not first.failed
    # Killed in the middle of the second run, once it has a checkpoint.
    proc = subprocess.Popen(
        [sys.executable, "-m", "marl_ribppo.cli", "experiment", str(spec_path), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=_default_sigint,
    )
    second = out / "runs" / "normal" / "ppo" / "seed_1"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (second / "checkpoint.pt").is_file():
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (second / "checkpoint.pt").is_file()
    # The killed session left its start behind, and the resume counts it up to the
    # checkpoint it kept.
    began = json.loads((second / "timing.json").read_text())[SESSION_KEY]
    kept = (second / "checkpoint.pt").stat().st_mtime - began
    assert kept > 0
    capsys.readouterr()
    assert main(["experiment", str(spec_path), "--out", str(out)]) == 0
    timing = json.loads((second / "timing.json").read_text())
    assert SESSION_KEY not in timing and timing["train_seconds"] >= kept
    assert "4/4 runs done, 0 failed" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert set(results) == {"normal", "failed", "study"}
    assert results["failed"] == []
    assert set(results["normal"]) == {"ppo", "ribppo-s"}
    for algo in ("ppo", "ribppo-s"):
        cell = results["normal"][algo]
        assert set(cell) == {*METRICS, "wall_clock_s"}
        for metric in cell.values():
            assert set(metric) == {"mean", "ci_low", "ci_high", "seeds", "per_seed"}
            assert metric["seeds"] == 2 and set(metric["per_seed"]) == {"0", "1"}
            assert metric["ci_low"] <= metric["mean"] <= metric["ci_high"]
    for run in spec.runs():
        data = json.loads((out / run.relative_dir / "eval.json").read_text())
        assert data["episodes"] == 2 and data["seed"] == 7 and data["policy"] == "greedy"
    assert "| ppo | 2 |" in (out / "results.md").read_text()
    # The overridden scenario every run trained on.
    config = (out / "runs/normal/ppo/seed_0/config.toml").read_text()
    assert "scenarios/normal.toml" in config
    scenario = (out / "scenarios" / "normal.toml").read_text()
    assert "duration = 8.0" in scenario and 'speed_step_from = "speed"' in scenario
    # Figures from the tiny study; the rollouts drive the long scenarios with the spec's
    # overrides, as the runs drove normal.
    import marl_ribppo.env.gym_env as gym_module

    built, real = [], gym_module.gym_env
    monkeypatch.setattr(
        gym_module, "gym_env", lambda *a, **k: built.append(real(*a, **k)) or built[-1]
    )
    capsys.readouterr()
    figs = ["plot", "study", str(out), "--out", str(tmp_path / "figs"), "--example-seeds", "3"]
    assert main(figs) == 0
    ego = [(e.par_env.config.name, e.par_env.config.ego.speed_step_from) for e in built]
    assert ego == [("long_100m", "speed"), ("long_200m", "speed")]  # one env each, 3 resets
    assert {e.par_env.config.duration for e in built} == {8.0}
    monkeypatch.undo()
    printed = capsys.readouterr().out
    notes = re.findall(
        r"(fig1[23]_long_[12]00m): reset seed (\d); .* in (\d) of reset seeds 0-2", printed
    )
    assert [name for name, _, _ in notes] == ["fig12_long_100m", "fig13_long_200m"]
    assert notes[0][1] != notes[1][1]  # two different scenes
    for name in ("fig8_variants", "fig9_variants_reward", "fig12_long_100m", "fig13_long_200m"):
        path = tmp_path / "figs" / f"{name}.png"
        assert path.is_file() and path.stat().st_size > 5000, name
    assert "skipped fig10" not in printed  # RIBPPO-S alone still makes the baselines panel
    # A study rebuilt from its small files has no checkpoints: Figs. 12-13 are skipped
    # with the reason, or drawn from the run named by --rollout.
    seed_0 = out / "runs/normal/ribppo-s/seed_0"
    (seed_0 / "checkpoint.pt").rename(tmp_path / "kept.pt")
    assert main(["plot", "study", str(out), "--out", str(tmp_path / "figs2")]) == 0
    printed = capsys.readouterr().out
    assert printed.count("has no checkpoint (a study's small files keep none)") == 2
    assert (tmp_path / "figs2" / "fig9_variants_reward.png").is_file()
    assert not (tmp_path / "figs2" / "fig12_long_100m.png").exists()
    seed_1 = str(out / "runs/normal/ribppo-s/seed_1")
    figs3 = tmp_path / "figs3"
    assert main(["plot", "study", str(out), "--out", str(figs3), "--rollout", seed_1]) == 0
    assert (figs3 / "fig12_long_100m.png").stat().st_size > 5000
    assert main(["plot", "study", str(out), "--rollout", str(seed_0)]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["plot", "study", str(out), "--rollout", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err
    # A rollout takes the overrides of its run's own study: none for a run outside a study,
    # and a malformed study file is one error.
    import shutil

    from marl_ribppo.study.plots import run_env_overrides

    overrides = {"duration": 8.0, "ego": {"speed_step_from": "speed"}}
    assert run_env_overrides(Path(seed_1)) == overrides
    shutil.copytree(seed_1, tmp_path / "loose")
    assert run_env_overrides(tmp_path / "loose") == {}
    (out / "study.json").write_text("{")
    assert main(["plot", "study", str(out), "--out", str(figs3), "--rollout", seed_1]) == 2
    assert "malformed study file" in capsys.readouterr().err


def test_a_run_that_crashes_is_recorded_and_the_rest_go_on(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    import marl_ribppo.ppo.runs as runs

    spec_path = write_spec(tmp_path)
    spec = load_spec(spec_path)
    original = runs.train_run

    def flaky(config, run_dir, resume=False, quiet=False):
        if config.algo == "ribppo-s" and config.seed == 1:
            raise RuntimeError("simulated crash")
        return original(config, run_dir, resume=resume, quiet=quiet)

    monkeypatch.setattr(runs, "train_run", flaky)
    out = tmp_path / "study"
    result = run_study(spec, out)
    assert result.failed == ["normal/ribppo-s/seed_1"] and result.done == 3
    error = (out / "runs/normal/ribppo-s/seed_1/error.txt").read_text()
    assert "simulated crash" in error and "Traceback" in error
    results = json.loads((out / "results.json").read_text())
    assert results["failed"] == [
        {"run": "normal/ribppo-s/seed_1", "error": "RuntimeError: simulated crash"}
    ]
    assert results["normal"]["ribppo-s"]["return_raw"]["seeds"] == 1
    # Through the CLI the failed run is retried, fails again, and the verdict is exit 1.
    capsys.readouterr()
    assert main(["experiment", str(spec_path), "--out", str(out)]) == 1
    assert "failed: normal/ribppo-s/seed_1" in capsys.readouterr().out
    provenance = json.loads((out / "provenance.json").read_text())
    assert [entry["kind"] for entry in provenance] == ["experiment", "experiment"]
    assert {"marl-ribppo", "torch", "cvxpy"} <= set(provenance[-1]["versions"])
    monkeypatch.setattr(runs, "train_run", original)
    retried = run_study(spec, out)  # run again: the failed run is retried
    assert retried.failed == [] and retried.done == 4


@pytest.mark.parametrize(
    ("text", "names"),
    [
        (TINY.replace('"ribppo-s"', '"ribpo-s"'), "unknown algorithm 'ribpo-s'; did you mean"),
        (TINY.replace('["normal"]', '["nromal"]'), "unknown scenario 'nromal'; did you mean"),
        ("colour = 3\n" + TINY, "spec.colour: unknown key 'colour'"),
        (
            TINY.replace("duration = 8.0", "duration = 8.0\ncolour = 3"),
            "spec.env_overrides: normal.toml: colour: unknown key",
        ),
        (TINY + "colour = 3\n", "spec.env_overrides: normal.toml: ego.colour: unknown key"),
        (TINY.replace('= "speed"', '= "sped"'), "ego.speed_step_from: must be one of"),
        (TINY.replace("[train]", "[train]\nalgo = 'ppo'"), "spec.train.algo"),
        (TINY.replace("num_envs = 1", "num_envs = 0"), "num_envs"),
        (TINY.replace("duration = 8.0", "duration = -8.0"), "duration"),
        (TINY.replace("seeds = [0, 1]", "seeds = [-1]"), "seeds"),
        (TINY.replace("seeds = [0, 1]", "seeds = []"), "spec.seeds: give at least one"),
        (TINY.replace('["ppo", "ribppo-s"]', "[]"), "spec.algorithms: give at least one"),
        (TINY.replace("seeds = [0, 1]", "seeds = [1, 1]"), "spec.seeds: 1 given more than once"),
        (TINY.replace('"ribppo-s"]', '"ppo"]'), "spec.algorithms: ppo given more than once"),
        (
            TINY.replace('["normal"]', '["normal", "scenarios/normal.toml"]'),
            "share the name 'normal'",
        ),
        (TINY.replace("eval_seed = 7", "eval_seed = 7\neval_policy = 'argmax'"), "eval_policy"),
    ],
)
def test_bad_specs_are_one_line_errors(tmp_path: Path, text: str, names: str, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["experiment", str(path), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]
    assert not (tmp_path / "s").exists()


def test_a_study_directory_of_another_spec_is_refused_untouched(tmp_path: Path, capsys) -> None:
    spec = load_spec(write_spec(tmp_path))
    out = tmp_path / "study"
    run_study(spec, out, max_runs=0)
    before = (out / "study.json").read_text()
    other = write_spec(tmp_path, TINY.replace("total_steps = 32", "total_steps = 48"))
    assert main(["experiment", str(other), "--out", str(out)]) == 2
    assert "holds another study (differs in total_steps)" in capsys.readouterr().err
    assert (out / "study.json").read_text() == before


def test_the_paper_spec_ships_inside_the_package() -> None:
    spec = load_spec("paper")
    runs = spec.runs()
    normal = [r for r in runs if r.scenario == "normal"]
    dense = [r for r in runs if r.scenario == "dense"]
    assert len(normal) == 5 * 5 + 4 * 3 and len(dense) == 3 * 3
    assert spec.train["front_gap"] == "off"  # the paper's MPC tracks the speed only
    assert spec.train_config(runs[0]).front_gap == "off"
    # the ego's FASTER / SLOWER step from its speed, as highway-env's MDPVehicle, and the
    # shield's lane keeping counts the closing speed
    assert spec.env_overrides == {
        "ego": {"speed_step_from": "speed"},
        "shield": {"params": {"lane_keeping": "closing"}},
    }
    with pytest.raises(ConfigError, match="paper"):
        load_spec("papper")


def test_the_front_gap_spec_is_the_paper_spec_with_the_constraint_on() -> None:
    paper = load_spec("paper").to_dict()
    front_gap = load_spec(Path(__file__).parents[2] / "docs/study/ribppo_front_gap_on.toml")
    other = front_gap.to_dict()
    assert other["train"] == {**paper["train"], "front_gap": "on"}
    for key in ("env_overrides", "total_steps", "eval_episodes", "eval_seed", "eval_policy"):
        assert other[key] == paper[key], key
    assert [r.name for r in front_gap.runs()] == [f"normal/ribppo-s/seed_{k}" for k in range(5)]


def test_specs_round_trip() -> None:
    spec = load_spec("paper")
    again = spec_from_mapping(spec.to_dict())
    assert again.identity() == spec.identity()


def test_an_address_without_the_ray_backend_is_refused(tmp_path: Path, capsys) -> None:
    argv = ["experiment", str(write_spec(tmp_path)), "--out", str(tmp_path / "x")]
    assert main([*argv, "--address", "127.0.0.1:1"]) == 2
    assert "--address: only with --backend ray" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main([*argv, "--backend", "rayy"]) == 2
    assert "--backend: 'rayy' is not one of process, ray" in capsys.readouterr().err


def test_workers_beyond_the_documented_maximum_are_refused_before_anything_is_written(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import marl_ribppo.study.runner as runner

    argv = ["experiment", str(write_spec(tmp_path)), "--out", str(tmp_path / "x")]
    assert main([*argv, "--workers", "65"]) == 2
    assert "--workers must be in [1, 64], got 65" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    # within it, no more processes start than there are runs left
    started = []
    monkeypatch.setattr(runner, "_run_pool", lambda spec, out, todo, names, w, p: started.append(w))
    monkeypatch.setattr(runner, "_study_result", lambda spec, out, results, t0: results)
    import marl_ribppo.study.aggregate as aggregate

    monkeypatch.setattr(aggregate, "write_results", lambda spec, out: {})
    run_study(load_spec(write_spec(tmp_path)), tmp_path / "y", workers=64, log=io.StringIO())
    assert started == [4]  # 2 algorithms x 2 seeds


def test_a_study_evaluates_with_the_sampled_policy_when_its_spec_says_so(tmp_path: Path) -> None:
    text = TINY.replace('["ppo", "ribppo-s"]', '["ppo"]').replace("seeds = [0, 1]", "seeds = [0]")
    spec_path = write_spec(
        tmp_path, text.replace("eval_seed = 7", "eval_seed = 7\neval_policy = 'sample'")
    )
    out = tmp_path / "study"
    spec = load_spec(spec_path)
    assert spec.eval_policy == "sample"
    assert run_study(spec, out).done == 1
    data = json.loads((out / "runs/normal/ppo/seed_0/eval.json").read_text())
    assert data["policy"] == "sample"
    assert json.loads((out / "results.json").read_text())["study"]["eval_policy"] == "sample"
    assert "(sample policy)" in (out / "results.md").read_text()
    # the identity holds the evaluation policy: the greedy spec is another study
    greedy = load_spec(write_spec(tmp_path, text))
    assert greedy.identity() != spec.identity()


def test_report_only_rewrites_the_aggregate_and_trains_nothing(tmp_path: Path, capsys) -> None:
    spec_path = write_spec(tmp_path)
    out = tmp_path / "study"
    run_study(load_spec(spec_path), out, max_runs=0)
    (out / "results.md").unlink()
    capsys.readouterr()
    assert main(["experiment", str(spec_path), "--out", str(out), "--report-only"]) == 0
    assert "0/4 runs done" in capsys.readouterr().out
    assert (out / "results.md").is_file() and not (out / "runs" / "normal" / "ppo").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["experiment", str(spec_path), "--out", str(empty), "--report-only"]) != 0
    assert "holds no study (study.json missing)" in capsys.readouterr().err


@pytest.mark.parametrize(
    "left",
    [b"", b"step,key,value\r\n8,charts/episodic_ret"],
    ids=["killed_before_the_first_flush", "killed_mid_row"],
)
def test_a_run_killed_in_its_first_rollout_resumes_and_reports(
    tmp_path: Path, left: bytes, capsys
) -> None:
    """What ``kill -9`` in a run's first rollout leaves: the run's config and session start,
    and a metrics.csv with no row (or half of one)."""
    from marl_ribppo.ppo.config import dump_toml
    from marl_ribppo.study.runner import scenario_files
    from marl_ribppo.study.spec import Run

    text = TINY.replace('["ppo", "ribppo-s"]', '["ppo"]').replace("seeds = [0, 1]", "seeds = [0]")
    spec_path = write_spec(tmp_path, text)
    spec = load_spec(spec_path)
    out = tmp_path / "study"
    run_study(spec, out, max_runs=0)
    (run,) = spec.runs()
    run_dir = out / run.relative_dir
    run_dir.mkdir(parents=True)
    scenario = scenario_files(spec, out)[run.scenario]
    config = spec.train_config(Run(scenario, run.algo, run.seed))
    (run_dir / "config.toml").write_text(dump_toml(config.to_dict()))
    (run_dir / "timing.json").write_text(json.dumps({SESSION_KEY: time.time()}))
    (run_dir / "metrics.csv").write_bytes(left)
    capsys.readouterr()
    assert main(["experiment", str(spec_path), "--out", str(out), "--report-only"]) == 0
    assert "0/1 runs done, 0 failed" in capsys.readouterr().out
    assert main(["experiment", str(spec_path), "--out", str(out)]) == 0
    assert "1/1 runs done, 0 failed" in capsys.readouterr().out
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    assert lines[0] == "step,key,value" and lines.count("step,key,value") == 1
    assert all(len(line.split(",")) == 3 for line in lines[1:]) and len(lines) > 1
    assert "| ppo | 1 |" in (out / "results.md").read_text()
    assert main(["experiment", str(spec_path), "--out", str(out), "--report-only"]) == 0
    # A run damaged by an older logger (rows appended without the header) still reports.
    (run_dir / "metrics.csv").write_text("\n".join(lines[1:]) + "\n")
    (out / "results.md").unlink()
    assert main(["experiment", str(spec_path), "--out", str(out), "--report-only"]) == 0
    assert "## Training on normal" in (out / "results.md").read_text()


def test_the_time_left_comes_from_the_finished_runs_timing(tmp_path: Path) -> None:
    from marl_ribppo.study.runner import estimate_left

    spec = load_spec(write_spec(tmp_path))  # normal/{ppo,ribppo-s}/seed_{0,1}
    out = tmp_path / "study"
    runs = spec.runs()
    assert estimate_left(out, runs, 2) is None  # nothing finished: no pace yet

    def finish(name: str, train: float, evaluation: float) -> None:
        run_dir = out / "runs" / name
        run_dir.mkdir(parents=True)
        (run_dir / "eval.json").write_text("{}")
        timing = {"train_seconds": train, "eval_seconds": evaluation}
        (run_dir / "timing.json").write_text(json.dumps(timing))

    finish("normal/ppo/seed_0", 100.0, 20.0)
    # ribppo-s has no finished run: its two take the mean of every finished run, 120 s each,
    # as ppo/seed_1 does: 360 s over 2 workers
    assert estimate_left(out, runs, 2) == pytest.approx(180.0)
    finish("normal/ribppo-s/seed_0", 290.0, 10.0)
    # left: ppo/seed_1 (120) and ribppo-s/seed_1 (300)
    assert estimate_left(out, runs, 2) == pytest.approx(210.0)
    assert estimate_left(out, runs, 1) == pytest.approx(420.0)
    assert estimate_left(out, runs, 8) == pytest.approx(210.0)  # two runs: two at a time
    # a failed run is not waited for
    (out / "runs/normal/ribppo-s/seed_1").mkdir(parents=True)
    (out / "runs/normal/ribppo-s/seed_1/error.txt").write_text("boom")
    assert estimate_left(out, runs, 2) == pytest.approx(120.0)


def test_intervals_across_seeds_stop_where_a_metric_cannot_go() -> None:
    from marl_ribppo.study.aggregate import _across_seeds, metric_bounds

    # Collisions 0, 0, 3 per 100 episodes: mean 1, sample sd sqrt(3), t(0.975, 2) = 4.3027;
    # the half-width 4.3027 x sqrt(3) / sqrt(3) = 4.3027 would take the low end to -3.3.
    per_seed = {0: 0.0, 1: 0.0, 2: 3.0}
    cut = _across_seeds(per_seed, metric_bounds("collisions_per_100_episodes"))
    assert cut["mean"] == pytest.approx(1.0)
    assert cut["ci_low"] == 0.0 and cut["ci_high"] == pytest.approx(1.0 + 4.302653, rel=1e-6)
    assert cut["seeds"] == 3 and cut["per_seed"] == {"0": 0.0, "1": 0.0, "2": 3.0}
    # A return may be negative: its interval is the plain t interval.
    signed = _across_seeds(per_seed, metric_bounds("return_raw"))
    assert signed["ci_low"] == pytest.approx(1.0 - 4.302653, rel=1e-6)
    # Two seeds at 0 and 67 collisions per 100 episodes: mean 33.5, sd 67 / sqrt(2),
    # t(0.975, 1) = 12.706; the half-width 12.706 x 33.5 = 425.7 would pass 100.
    two = _across_seeds({0: 0.0, 1: 67.0}, metric_bounds("collisions_per_100_episodes"))
    assert two["mean"] == pytest.approx(33.5)
    assert (two["ci_low"], two["ci_high"]) == (0.0, 100.0)
    rate = _across_seeds({0: 0.0, 1: 0.67}, metric_bounds("collision_rate"))
    assert (rate["ci_low"], rate["ci_high"]) == (0.0, 1.0)
    assert metric_bounds("speed_var") == (0.0, float("inf"))


def test_the_training_tables_average_each_tenth_over_the_evaluated_seeds(tmp_path: Path) -> None:
    from marl_ribppo.study.aggregate import format_training, training_curves

    spec = load_spec(write_spec(tmp_path))  # total_steps 32: tenths end at 3.2, 6.4, ... 32
    out = tmp_path / "study"
    rows = {
        # (step, raw return, collision) of each training episode's end
        "ppo/seed_0": [(1, 10.0, 0.0), (2, 20.0, 1.0), (30, 50.0, 0.0)],
        "ppo/seed_1": [(3, 40.0, 0.0), (32, 70.0, 1.0)],
        "ribppo-s/seed_0": [(5, 5.0, 0.0)],  # not evaluated: left out
    }
    for run, episodes in rows.items():
        run_dir = out / "runs" / "normal" / run
        run_dir.mkdir(parents=True)
        lines = ["step,key,value"]
        for step, ret, hit in episodes:
            lines += [f"{step},charts/episodic_return_raw,{ret}", f"{step},safety/collision,{hit}"]
        (run_dir / "metrics.csv").write_text("\n".join(lines) + "\n")
        if run.startswith("ppo"):
            (run_dir / "eval.json").write_text("{}")
    curves = training_curves(spec, out)
    assert set(curves) == {"normal"} and set(curves["normal"]) == {"ppo"}
    cell = curves["normal"]["ppo"]
    ret = cell["charts/episodic_return_raw"]
    # first tenth [0, 3.2): seed 0 has 15 (10, 20), seed 1 has 40; the last (28.8, 32]: 50, 70
    assert ret[0] == pytest.approx((15.0 + 40.0) / 2) and ret[9] == pytest.approx(60.0)
    assert all(v != v for v in ret[1:9])  # no episode ended there: NaN
    assert cell["safety/collision"][0] == pytest.approx((0.5 + 0.0) / 2)
    assert cell["seeds"] == 2
    text = format_training(curves, spec.total_steps)
    assert "| algorithm | seeds | to 3 | to 6 |" in text and "| to 32 |" in text
    assert "| ppo | 2 | 27.50 | - |" in text and text.count("| ppo | 2 |") == 2
    assert "| ppo | 2 | 0.250 | - |" in text


def _metric(per_seed: dict[str, float]) -> dict[str, Any]:
    values = list(per_seed.values())
    mean = sum(values) / len(values)
    return {
        "mean": mean,
        "ci_low": mean - 1,
        "ci_high": mean + 1,
        "seeds": len(values),
        "per_seed": per_seed,
    }


def _cell(ret: float, speed: float, collisions: list[float]) -> dict[str, Any]:
    seeds = [str(i) for i in range(len(collisions))]
    return {
        "return_raw": _metric({s: ret for s in seeds}),
        "mean_speed": _metric({s: speed for s in seeds}),
        "speed_var": _metric({s: 2.0 for s in seeds}),
        "collisions_per_100_episodes": _metric(dict(zip(seeds, collisions, strict=True))),
    }


def test_the_comparison_with_the_paper_ranks_as_the_paper_does_or_says_it_does_not() -> None:
    from marl_ribppo.study.paper import compare_with_paper, order_verdict, ranking

    assert ranking({"a": 1.0, "b": 3.0, "c": 2.0}, True) == [["b"], ["c"], ["a"]]
    assert ranking({"a": 1.0, "b": 3.0, "c": 2.0}, False) == [["a"], ["c"], ["b"]]
    assert ranking({"a": 0.0, "b": 2.0, "c": 0.0}, False) == [["a", "c"], ["b"]]
    paper = {"a": 0.04, "b": 0.1, "c": 0.06}  # lower is better: a > c > b
    assert order_verdict({"a": 0.0, "b": 5.0, "c": 1.0}, paper, False) == "the paper's order"
    assert (
        order_verdict({"a": 0.0, "b": 5.0, "c": 0.0}, paper, False)
        == "the paper's order but for ties (a = c)"
    )
    assert order_verdict({"a": 0.0, "b": 0.5, "c": 1.0}, paper, False) == "not the paper's order"
    # a reversed pair outweighs a tie elsewhere
    assert order_verdict({"a": 1.0, "b": 1.0, "c": 2.0}, paper, False) == "not the paper's order"
    results = {
        "study": {"eval_episodes": 50},
        "normal": {
            # the paper: return ribppo-s 35 > ppo-s 27 > ppo 20, as here
            "ribppo-s": _cell(60.0, 23.5, [0.0, 0.0]),
            "ppo-s": _cell(50.0, 21.0, [2.0, 4.0]),  # 1 and 2 collisions of 50
            "ppo": _cell(40.0, 22.0, [6.0, 0.0]),
        },
    }
    text = compare_with_paper(results)
    lines = {ln.split(":")[0]: ln for ln in text.splitlines() if ln.startswith("- by ")}
    assert lines["- by return (raw R_t)"].endswith("**the paper's order**")
    # ours ribppo-s 23.5 > ppo 22 > ppo-s 21; the paper ribppo-s 23 > ppo-s 20 > ppo 19
    assert lines["- by mean speed [m/s]"].endswith("**not the paper's order**")
    # ours 0 < 3 (ppo-s) = 3 (ppo); the paper 0.04 < 0.06 (ppo) < 0.1 (ppo-s)
    by_collisions = lines["- by collisions / 100 episodes"]
    assert (
        "ours ribppo-s (0.00) > ppo-s (3.00) = ppo (3.00); paper ribppo-s (0.04) > ppo"
        in by_collisions
    )
    assert by_collisions.endswith("**the paper's order but for ties (ppo = ppo-s)**")
    assert "| ribppo-s | 2 | 60.00 [59.00, 61.00] | 35 |" in text
    assert "Fewer than two of ribppo-s, dqn, a2c, ddpg, sb3-ppo" in text
    assert "23.50 m/s" in text and "0 collisions in 100 episodes: **met**." in text
    results["normal"]["ribppo-s"] = _cell(60.0, 23.5, [2.0, 0.0])
    assert "1 collision in 100 episodes: **not met**." in compare_with_paper(results)
    assert "No finished runs on `dense` yet." in compare_with_paper(results, "dense")


def test_a_killed_session_is_counted_up_to_its_last_checkpoint(tmp_path: Path) -> None:
    import os

    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"")
    os.utime(run / "checkpoint.pt", (1_100.0, 1_100.0))
    (run / "timing.json").write_text(json.dumps({"train_seconds": 5.0, SESSION_KEY: 1_000.0}))
    assert recover_timing(run) == {"train_seconds": 105.0}
    # A session that saved nothing kept nothing: its time goes to the one that redoes it.
    (run / "timing.json").write_text(json.dumps({"train_seconds": 5.0, SESSION_KEY: 1_200.0}))
    assert recover_timing(run) == {"train_seconds": 5.0}
    # A finished session's timing is read as written.
    (run / "timing.json").write_text(json.dumps({"train_seconds": 5.0, "eval_seconds": 1.0}))
    assert recover_timing(run) == {"train_seconds": 5.0, "eval_seconds": 1.0}


def test_the_rollout_figures_show_the_first_lane_change_not_shown_before() -> None:
    from types import SimpleNamespace

    from marl_ribppo.study.plots import changes_lane, choose_example_seed

    def states(*lanes: int) -> list[Any]:
        return [SimpleNamespace(lane=[lane, 0]) for lane in lanes]

    assert changes_lane(states(1, 1, 2, 2)) and changes_lane(states(1, 0, 1))
    assert not changes_lane(states(1, 1, 1)) and not changes_lane(states(2))
    changes = [False, True, False, True]
    assert choose_example_seed(changes, []) == 1
    assert choose_example_seed(changes, [1]) == 3
    assert choose_example_seed(changes, [1, 3]) == 0  # no lane change left: the first unshown
    assert choose_example_seed([False, False], [0]) == 1


def test_a_curve_band_stays_within_what_its_metric_can_take() -> None:
    import numpy as np

    from marl_ribppo.study.plots import band

    mean, spread = np.array([0.05, 0.9, 20.0]), np.array([0.1, 0.2, 1.0])
    low, high = band("safety/collision", mean, spread)
    assert np.allclose(low, [0.0, 0.7, 1.0]) and np.allclose(high, [0.15, 1.0, 1.0])
    assert low[0] == 0.0 and high[1] == high[2] == 1.0  # cut exactly at the bounds
    low, high = band("charts/episodic_return_raw", mean, spread)  # a return may be negative
    assert np.allclose(low, [-0.05, 0.7, 19.0]) and np.allclose(high, [0.15, 1.1, 21.0])
    assert np.allclose(band("charts/speed_var", mean, spread)[0], [0.0, 0.7, 19.0])
    assert np.allclose(band("charts/mean_speed", mean, spread)[0], [-0.05, 0.7, 19.0])


def test_a_scenario_file_edited_between_sessions_is_refused_on_resume(tmp_path: Path) -> None:
    import json

    from marl_ribppo.config import ConfigError
    from marl_ribppo.scenario import load_scenario, scenario_digest

    scene = tmp_path / "road.toml"
    scene.write_text('name = "road"\nlane_count = 3\nduration = 8.0\n')
    spec_path = write_spec(
        tmp_path, TINY.replace('scenarios = ["normal"]', f'scenarios = ["{scene}"]')
    )
    spec = load_spec(spec_path)
    out = tmp_path / "study"
    run_study(spec, out, max_runs=0)
    saved = json.loads((out / "study.json").read_text())
    overrides = spec.env_overrides
    assert saved["scenario_sha256"] == {
        str(scene): scenario_digest(load_scenario(str(scene), **overrides).to_dict())
    }
    run_study(spec, out, max_runs=0)  # unchanged: resumes
    before = (out / "study.json").read_text()
    scene.write_text('name = "road"\nlane_count = 2\nduration = 8.0\n')
    with pytest.raises(
        ConfigError, match=r"scenario '.*road.toml' changed since the study started"
    ):
        run_study(spec, out, max_runs=0)
    assert (out / "study.json").read_text() == before
    # a study.json written before the digests were kept resumes (nothing to compare)
    saved.pop("scenario_sha256")
    (out / "study.json").write_text(json.dumps(saved))
    assert run_study(spec, out, max_runs=0).runs == 4


def test_a_crash_whose_error_file_cannot_be_written_is_still_reported(
    tmp_path: Path, monkeypatch
) -> None:
    """The disk that failed the run (full, or made read-only) fails error.txt as well: the
    run is reported with both reasons, and the handler raises nothing of its own."""
    import errno

    import marl_ribppo.ppo.runs as runs
    from marl_ribppo.study.runner import ERROR_FILE, execute_run
    from marl_ribppo.study.spec import Run

    def full(config, run_dir, resume=False, quiet=False):
        raise OSError(errno.ENOSPC, "No space left on device", str(run_dir / "checkpoint.pt"))

    real_write = Path.write_text

    def write_text(self, *args, **kwargs):
        if self.name == ERROR_FILE:
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real_write(self, *args, **kwargs)

    monkeypatch.setattr(runs, "train_run", full)
    monkeypatch.setattr(Path, "write_text", write_text)
    spec = load_spec(write_spec(tmp_path))
    summary = execute_run(
        spec.to_dict(), str(tmp_path / "study"), Run("normal", "ppo", 0), "normal"
    )
    assert summary == (
        "OSError: [Errno 28] No space left on device: "
        f"'{tmp_path / 'study/runs/normal/ppo/seed_0/checkpoint.pt'}' "
        "(error.txt not written: No space left on device)"
    )
