"""The scripts docs/ quotes run, and print what the docs say they print."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_fixed_policies_prints_one_line_per_policy(monkeypatch, capsys) -> None:
    script = ROOT / "docs" / "adversarial" / "fixed_policies.py"
    monkeypatch.setattr(sys, "argv", [str(script), "adversary", "greedy", "1"])
    runpy.run_path(str(script), run_name="__main__")
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0:2] for line in lines] == [
        *(["always", str(a)] for a in range(5)),
        ["random", "episodes"],
    ]
    for a, line in enumerate(lines[:5]):
        # A held action is the only one taken; the 20 s scene at 2 Hz is 40 steps unless
        # the episode ends early.
        taken = line.split("actions ")[1]
        assert taken.startswith(f"{{{a}: ") and taken.count(":") == 1
        assert "ego_at_fault" in line and "adversary_crashed" in line


def test_always_faster_prints_its_collisions_and_speed(monkeypatch, capsys) -> None:
    script = ROOT / "docs" / "study" / "always_faster.py"
    module = runpy.run_path(str(script), run_name="script")
    collisions, speed = module["main"](1)
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line == f"always FASTER: {collisions} of 1 episodes collide, mean speed {speed:.3f}"
    assert collisions in (0, 1) and 0.0 < speed <= 40.0
