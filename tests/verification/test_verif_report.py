"""The counterexample scene picture names what it draws."""

import numpy as np

from verification.report import plot_trace, trace_legend


def test_the_legend_names_the_ego_each_adversary_and_the_collision(make_trace, tmp_path):
    x = np.array([[0.0, 20.0, 40.0, 60.0], [10.0, 25.0, 50.0, 70.0], [20.0, 22.0, 60.0, 80.0]])
    crashed = np.zeros_like(x, bool)
    crashed[2, :2] = True  # the ego and hdv[0] collide at the last state
    trace = make_trace(x, [4.0, 4.0, 0.0, 8.0], 20.0, crashed=crashed, adversaries=(1, 3))
    labels = [label for label, _ in trace_legend(trace)]
    assert labels == [
        "ego",
        "adversary hdv[0]",
        "adversary hdv[2]",
        "other HDVs",
        "collision (crashed bodies outlined black)",
    ]
    colours = [c for _, c in trace_legend(trace)]
    assert len(set(colours)) == len(colours)  # every entry tells its vehicles apart
    out = plot_trace(trace, tmp_path / "scene.png", "hand-built")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_trace_without_a_crash_or_bystanders_lists_only_its_vehicles(make_trace):
    trace = make_trace(np.array([[0.0, 20.0], [10.0, 30.0]]), [4.0, 0.0], 20.0, adversaries=(1,))
    assert [label for label, _ in trace_legend(trace)] == ["ego", "adversary hdv[0]"]
