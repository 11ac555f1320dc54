"""The calibration functions re-make the numbers of docs/shield.md (small budgets here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from marl_ribppo.calibration import (
    lane_change_risk_curve,
    lane_change_scene,
    measure_lane_change,
    veto_rates,
)
from marl_ribppo.shield import SafetyShield, ShieldParams, ShieldReason
from marl_ribppo.shield.plot import fig7_scene, plot_shield


def test_default_duration_is_the_least_squares_fit_to_the_controller() -> None:
    """The rule of docs/shield.md: T = least-squares fit at 25 m/s, to the nearest 0.05 s."""
    m = measure_lane_change(speed=25.0, horizon=2.5)
    assert m["progress"][0] == 0.0 and m["progress"][-1] == pytest.approx(1.0, abs=0.01)
    assert 0.0 < m["t50"] < m["t90"] < m["t95"] < m["t99"]
    assert round(m["least_squares"] / 0.05) * 0.05 == pytest.approx(ShieldParams().duration)
    assert 1.1 < m["t95"] < 1.7  # docs/architecture.md: the controller completes in about 1.2-1.7 s


def test_calibration_points() -> None:
    shield = SafetyShield()
    # (b) closing at 5 m/s from 10 m behind in the target lane: vetoed (centre or gap 10 m).
    for gap in (5.0, 10.0):
        d = shield.check(lane_change_scene(gap_behind=gap, closing_speed=5.0), 0)
        assert d.reason is ShieldReason.LANE_CHANGE_RISK
    # (c) an empty target lane passes.
    assert shield.check(lane_change_scene(), 0).allowed
    curve = lane_change_risk_curve([5.0, 40.0], closing_speeds=(10.0,))
    assert curve[10.0][0] > shield.params.r_safe > curve[10.0][1]


def test_veto_rates_smoke() -> None:
    r = veto_rates("normal", episodes=1, seed=3)
    assert r["steps"] == sum(r["proposed"].values()) > 0
    assert r["vetoed"]["SLOWER"] == 0
    assert sum(r["by_reason"].values()) == sum(r["vetoed"].values())
    assert 0.0 <= r["veto_rate"] <= 1.0


def test_plot_shield_writes_a_png(tmp_path: Path) -> None:
    out = plot_shield(tmp_path / "img" / "shield.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    scene = fig7_scene()
    # the default scene is borderline safe, as Fig. 7's (with the paper's headway rule)
    d = SafetyShield(ShieldParams(lane_keeping="headway")).check(scene, 0)
    assert d.allowed and d.risk == pytest.approx(0.9 * ShieldParams().r_safe, rel=1e-6)
