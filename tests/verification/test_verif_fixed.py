"""Counterexamples a change has fixed (counterexamples_fixed/README.md), the recorded ego
that replays them, and ``replay --check-spec``."""

import argparse
import json
from pathlib import Path

import pytest

from marl_ribppo.config import ConfigError
from marl_ribppo.egos import RecordedEgo, make_ego
from marl_ribppo.scenario import load_scenario
from marl_ribppo.shield import SafetyShield
from verification import cli
from verification.evaluate import run_episode
from verification.pytest_plugin import counterexample_tests
from verification.replay import checksum, load_counterexample

HERE = Path(__file__).parent
FIXED = HERE / "counterexamples_fixed"
FAILING = HERE / "counterexamples"

test_fixed_counterexamples = counterexample_tests(FIXED, fixed=True)


def call(argv):
    p = argparse.ArgumentParser(prog="host")
    sub = p.add_subparsers(dest="command", required=True)
    cli.add_replay_parser(sub)
    args = p.parse_args(argv)
    return args.func(args)


def test_the_fixed_folder_holds_the_pileups_and_the_straddle_cases():
    names = sorted(p.stem for p in FIXED.glob("*.json"))
    assert names == [
        "beyond_lane_squeeze_cx00951",
        "pileup_seed0_cx00046",
        "pileup_seed1_cx00053",
        "pileup_seed2_cx00055",
        "rear_gap_cut_in_cx00203",
        "straddle_lane_change",
        "straddle_no_mover",
        "straddle_wide_angle",
        "wreck_straddle_squeeze_cx00464",
    ]
    for path in FIXED.glob("*.json"):
        record = load_counterexample(path)
        assert record["ego"] == "recorded" and record["robustness"] < 0.0
        assert record["detail"]["ego_at_fault"] is True


@pytest.mark.parametrize(
    ("name", "paper_shield"),
    [
        (
            "rear_gap_cut_in_cx00203",
            {"lane_keeping": "headway", "rear_check": False, "beyond_check": False},
        ),
        ("beyond_lane_squeeze_cx00951", {"lane_keeping": "headway", "beyond_check": False}),
    ],
)
def test_without_the_check_that_fixed_it_the_recorded_failure_comes_back(name, paper_shield):
    """The rear and lane-beyond checks are what fixed these two: with them off (and the
    headway lane keeping of the stack they were recorded with), the recorded ego's episode
    is the recorded one again, to the trace hash, and fails."""
    import dataclasses

    from marl_ribppo.config import deep_merge
    from verification.evaluate import evaluate_trace, trace_of
    from verification.replay import request_of
    from verification.specs import SpecParams

    record = load_counterexample(FIXED / f"{name}.json")
    request = request_of(record)
    scenario = deep_merge(request.scenario, {"shield": {"params": paper_shield}})
    request = dataclasses.replace(request, scenario=scenario)
    trace, _ = trace_of(request)
    evaluation = evaluate_trace(trace, request.spec, SpecParams.from_dict(request.spec_params))
    assert evaluation.trace_hash == record["trace_hash"]
    assert evaluation.robustness == pytest.approx(record["robustness"])
    assert evaluation.detail["rule"] == record["detail"]["rule"]


def test_check_spec_passes_a_fixed_file_that_no_longer_replays_exactly(capsys):
    path = FIXED / "straddle_no_mover.json"
    assert call(["replay", str(path)]) == 1  # the episode changed ...
    assert "DIFFERS" in capsys.readouterr().out
    assert call(["replay", "--check-spec", str(path)]) == 0  # ... and the spec now holds
    assert "spec holds" in capsys.readouterr().out


def test_check_spec_fails_a_counterexample_that_still_fails(capsys):
    path = sorted(FAILING.glob("*.json"))[0]
    assert call(["replay", "--check-spec", str(path)]) == 1
    assert "spec FAILS" in capsys.readouterr().out


def _greedy_episode():
    record = load_counterexample(FIXED / "straddle_no_mover.json")
    config = load_scenario(record["scenario"])
    trace, _ = run_episode(config, 0, make_ego("greedy"), adversaries=(0,))
    return config, trace


def test_a_recorded_greedy_episode_replays_to_the_same_trace():
    config, trace = _greedy_episode()
    ego = RecordedEgo(
        list(trace.proposed), list(trace.executed), SafetyShield(config.shield_params)
    )
    again, _ = run_episode(config, 0, ego, adversaries=(0,))
    assert again.hash() == trace.hash()
    assert ego.diverged_at is None  # every recorded proposal was executed as recorded


def test_the_recorded_ego_hands_over_to_the_greedy_script_where_the_shield_disagrees():
    config, trace = _greedy_episode()
    executed = list(trace.executed)
    k = 2
    executed[k] = (executed[k] + 1) % 5  # today's shield will not execute this
    ego = RecordedEgo(list(trace.proposed), executed, SafetyShield(config.shield_params))
    run_episode(config, 0, ego, adversaries=(0,))
    assert ego.diverged_at == k


def test_a_recorded_ego_needs_consistent_actions(tmp_path):
    with pytest.raises(ConfigError, match="needs the recorded ego_actions"):
        make_ego("recorded")
    with pytest.raises(ConfigError, match="2 proposed and 1 executed"):
        RecordedEgo([1, 1], [1])
    record = load_counterexample(FIXED / "straddle_no_mover.json")
    record["ego_actions"]["executed"][0] = 7
    record["checksum"] = checksum(record)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(record))
    with pytest.raises(ConfigError, match="ego_actions"):
        load_counterexample(bad)
