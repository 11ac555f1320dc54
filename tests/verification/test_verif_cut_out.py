"""The cut-out regression: a leader changes lanes and reveals a stopped vehicle.

``cut_out/cut_out_run.json`` is the scene of scenarios/cut_out.toml as a point of the
``free`` family, driven by the README's ``run`` ego (its proposed and executed meta-actions
recorded; docs/verification/cut_out.py wrote it). Today's stack approves FASTER while the
stopped vehicle comes out from behind the leader, and the ego hits it (``rear_end``, margin
-4.74 m). The file must replay exactly; the test that the spec holds is a strict expected
failure until the shield guards every vehicle in the ego's path (the safety-model issue).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from verification.pytest_plugin import check_counterexample, check_fixed_counterexample
from verification.replay import load_counterexample

FILE = Path(__file__).parent / "cut_out" / "cut_out_run.json"


def test_the_cut_out_replays_to_its_recorded_collision():
    record = load_counterexample(FILE)
    assert record["family"] == "free" and record["ego"] == "recorded"
    assert record["detail"]["rule"] == "rear_end"
    assert record["robustness"] == pytest.approx(-4.74, abs=0.01)
    check_counterexample(FILE)


@pytest.mark.xfail(strict=True, reason="the shield approves FASTER towards the revealed vehicle")
def test_the_ego_is_not_at_fault_in_the_cut_out():
    check_fixed_counterexample(FILE)
