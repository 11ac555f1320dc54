"""Messages users read: counts printed as integers, no SDL chatter on a successful --gif."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from marl_ribppo import TrafficState
from marl_ribppo.scenario import ScenarioError, load_scenario


def test_lane_counts_print_as_integers() -> None:
    with pytest.raises(ScenarioError) as scene:
        load_scenario("normal", lane_count=2)
    assert "[0, 1] for 2 lanes, got 2" in str(scene.value)
    with pytest.raises(ValueError) as state:
        TrafficState(x=[0.0, 20.0], y=[4.0, 4.0], vx=[20.0, 20.0], lane=[1, 3], lane_count=3)
    assert "3" in str(state.value) and "3.0" not in str(state.value)


def test_a_gif_without_xdg_runtime_dir_prints_no_sdl_warning(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    gif = tmp_path / "episode.gif"
    argv = ["simulate", "--episodes", "1", "--max-cycles", "2", "--gif", str(gif)]
    proc = subprocess.run(
        [sys.executable, "-m", "marl_ribppo.cli", *argv],
        env=env,
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert gif.is_file() and gif.stat().st_size > 0
    assert "XDG_RUNTIME_DIR" not in proc.stdout + proc.stderr
