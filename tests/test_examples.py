"""Every script under docs/examples runs with a tiny budget and reports what it learned on.

The RLlib and AgileRL examples need virtual environments of their own (their pins clash
with this package's); `.ci/` runs them there."""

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
