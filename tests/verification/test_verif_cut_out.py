"""The cut-out regression: a leader changes lanes and reveals a stopped vehicle.

``cut_out/cut_out_run.json`` is the scene of scenarios/cut_out.toml as a point of the
``free`` family, driven by the README's ``run`` ego (its proposed and executed meta-actions
recorded; docs/verification/cut_out.py wrote it). The stack it was recorded with approved
FASTER while the stopped vehicle came out from behind the leader, and the ego hit it
(``rear_end``, margin -4.74 m). With the safety model (`marl_ribppo.safety`: the judge's
RSS distance against every vehicle in the guarded lanes, the fail-safe brake) the replayed
episode ends without a collision: the spec holds.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from verification.pytest_plugin import check_fixed_counterexample
from verification.replay import load_counterexample

FILE = Path(__file__).parent / "cut_out" / "cut_out_run.json"


def test_the_cut_out_was_recorded_as_the_egos_collision():
    record = load_counterexample(FILE)
    assert record["family"] == "free" and record["ego"] == "recorded"
    assert record["detail"]["rule"] == "rear_end"
    assert record["robustness"] == pytest.approx(-4.74, abs=0.01)


def test_the_ego_is_not_at_fault_in_the_cut_out():
    check_fixed_counterexample(FILE)
