"""Every script under docs/examples runs with a tiny budget and reports what it learned on.

The RLlib, AgileRL, skrl and Tianshou examples need virtual environments of their own
(RLlib pins gymnasium, AgileRL pettingzoo; skrl and Tianshou are not dependencies of the
package); they are skipped without their library, and `.ci/ray.sh`, `.ci/agilerl.sh` and
`.ci/clients.sh` run them there."""

from __future__ import annotations

import math
import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
pytestmark = pytest.mark.interop


def run_example(name: str, argv: list[str], monkeypatch) -> dict[str, float]:
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *argv])
    module = runpy.run_path(str(EXAMPLES / name), run_name="example")
    return module["main"](argv)


def test_sb3_supersuit_trains_one_policy_for_every_agent(monkeypatch, capsys):
    pytest.importorskip("supersuit")
    result = run_example(
        "sb3_supersuit.py", ["--total-steps", "64", "--n-steps", "32"], monkeypatch
    )
    assert result["timesteps"] >= 64
    assert result["ego_mean_speed"] > 0 and result["collisions"] >= 0
    assert capsys.readouterr().out.startswith("timesteps ")


def test_cleanrl_style_loop_masks_agents_that_left(monkeypatch, capsys):
    result = run_example(
        "cleanrl_ppo.py", ["--total-steps", "48", "--num-steps", "16"], monkeypatch
    )
    assert result["steps"] == 48
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[1] for line in lines] == ["16", "32", "48"]
    if result["episodes"]:
        assert math.isfinite(result["ego_return"])


def test_torchrl_mappo_trains_the_hdv_group(monkeypatch, capsys):
    pytest.importorskip("torchrl")
    argv = ["--total-frames", "64", "--frames-per-batch", "32"]
    result = run_example("torchrl_mappo.py", argv, monkeypatch)
    assert result["frames"] == 64
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[1] for line in lines] == ["32", "64"]


def test_rllib_trains_an_ego_policy_and_a_shared_hdv_policy(monkeypatch, capsys):
    pytest.importorskip("ray.rllib")  # its own virtual environment: .ci/ray.sh
    result = run_example("rllib_ppo.py", ["--iterations", "1", "--batch", "200"], monkeypatch)
    assert result["iterations"] == 1
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("iteration 1 agent steps ")
    assert int(line.split()[4]) >= 200 and "ego return" in line and "hdv return" in line


def test_agilerl_ippo_runs_with_black_death(monkeypatch, capsys):
    pytest.importorskip("agilerl")  # its own virtual environment: .ci/agilerl.sh
    argv = ["--total-steps", "32", "--learn-step", "16"]
    result = run_example("agilerl_ippo.py", argv, monkeypatch)
    assert result["steps"] == 32
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[1] for line in lines] == ["16", "32"]


@pytest.mark.parametrize("algo", ["ippo", "mappo"])
def test_skrl_trains_every_agent_with_black_death(algo, monkeypatch, capsys):
    skrl = pytest.importorskip("skrl")  # its own virtual environment: .ci/clients.sh
    # skrl's logger writes to the stderr of its import, which pytest's capture may close
    # before skrl's exit hook logs again: point it at the process's own stderr
    for handler in skrl.logger.handlers:
        handler.setStream(sys.__stderr__)
    result = run_example("skrl_ippo.py", ["--algo", algo, "--timesteps", "1000"], monkeypatch)
    assert result["timesteps"] == 1000
    assert result["agents"] == ["ego_0", "hdv_0", "hdv_1", "hdv_2", "hdv_3"]
    assert f"{algo}: trained 1000 steps on normal" in capsys.readouterr().out


def test_tianshou_runs_each_episode_while_the_ego_drives(monkeypatch, capsys):
    pytest.importorskip("tianshou")  # its own virtual environment: .ci/clients.sh
    result = run_example("tianshou_marl.py", ["--episodes", "8", "--seed", "0"], monkeypatch)
    assert result["episodes"] == 8 and len(result["ends"]) == 8
    # each episode ends at the step the ego is done (a crash or the time limit), never
    # at an HDV's crash; and HDVs did crash before the ego in some of them
    assert all(steps == ego_done for steps, ego_done, _ in result["ends"])
    assert any(hdv is not None and hdv < steps for steps, _, hdv in result["ends"])


def test_benchmarl_mappo_runs_an_iteration_on_a_custom_task(monkeypatch, capsys):
    pytest.importorskip("benchmarl")  # its own virtual environment: .ci/benchmarl.sh
    # imported by name, not run from its path: BenchMARL pickles the example's task class
    monkeypatch.syspath_prepend(str(EXAMPLES))
    import benchmarl_mappo

    result = benchmarl_mappo.main(["--iterations", "1", "--frames", "200"])
    assert result["iterations"] == 1 and result["frames"] == 200
    assert result["groups"] == {"ego": ["ego_0"], "hdv": ["hdv_0", "hdv_1", "hdv_2", "hdv_3"]}
    assert "benchmarl mappo: 1 iteration(s), 200 frames on normal" in capsys.readouterr().out
