"""The falsify / replay sub-commands as another CLI wires them, and the benchmark helpers."""

import argparse
import contextlib
import io
import json

import pytest

from marl_ribppo.cli import main
from marl_ribppo.config import ConfigError
from verification import cli
from verification.replay import checksum


def parser():
    p = argparse.ArgumentParser(prog="host")
    sub = p.add_subparsers(dest="command", required=True)
    cli.add_falsify_parser(sub)
    cli.add_replay_parser(sub)
    return p


def call(argv):
    args = parser().parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    argv = ["falsify", "--family", "cut_in", "--sampler", "random", "--budget", "8"]
    argv += ["--workers", "1", "--seed", "1", "--out", str(out), "--shield", "off"]
    argv += ["--max-counterexamples", "1"]
    assert call(argv) == 0
    return out


def test_falsify_writes_a_campaign_and_replay_reproduces_it(campaign, capsys):
    files = sorted((campaign / "counterexamples").glob("cx_?????.json"))
    assert files, "the weakened stack should fail within 8 cut-ins"
    assert call(["replay", str(files[0])]) == 0
    assert "trace hash matches" in capsys.readouterr().out


def test_replay_exits_1_when_the_trace_differs(campaign, tmp_path):
    path = sorted((campaign / "counterexamples").glob("cx_?????.json"))[0]
    data = json.loads(path.read_text())
    data["trace_hash"] = "0" * 64  # a consistent file whose recorded trace is another
    data["checksum"] = checksum(data)
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    assert call(["replay", str(edited)]) == 1


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--family", "cutin"], "did you mean 'cut_in'"),
        (["--family", "cut_in", "--sampler", "sobolev"], "did you mean 'sobol'"),
        (["--family", "cut_in", "--spec", "no_colision"], "did you mean 'no_collision'"),
        (["--family", "cut_in", "--budget", "0"], "--budget (campaign.budget): must be in [1,"),
        (["--family", "cut_in", "--shield", "of"], "did you mean 'off'"),
        (["--family", "cut_in", "--sampler", "cvxpy"], "no longitudinal adversary"),
        (["--family", "free", "--family-param", "slots=7"], "free.slots: must be in [1, 6]"),
        (["--family", "free", "--family-param", "steps=21"], "longer than the episode"),
        (["--family", "free", "--family-param", "min_gap=-0.5"], "overlap the ego"),
        (["--family", "free", "--family-param", "slot=2"], "unknown key 'slot'"),
        (["--family", "free", "--sampler", "bayes"], "144 dimensions, more than the 32"),
        (["--family", "free", "--sampler", "cvxpy"], "no longitudinal adversary"),
        (["--family", "cut_in", "--family-param", "slots=2"], "only --family free"),
    ],
)
def test_bad_input_is_one_error_line_and_exit_2(tmp_path, capsys, flags, message):
    out = tmp_path / "bad"
    assert call(["falsify", *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("marl-ribppo: error: ") and message in err[0]
    assert not out.exists()


def test_a_tampered_or_malformed_replay_file_exits_2(campaign, tmp_path, capsys):
    path = sorted((campaign / "counterexamples").glob("cx_?????.json"))[0]
    data = json.loads(path.read_text())
    data["seed"] += 1
    tampered = tmp_path / "t.json"
    tampered.write_text(json.dumps(data))
    assert call(["replay", str(tampered)]) == 2
    assert "tampered" in capsys.readouterr().err
    assert call(["replay", str(tmp_path / "missing.json")]) == 2
    assert "not found" in capsys.readouterr().err


def test_python_dash_m_verification_runs_the_same_commands(campaign, capsys):
    path = sorted((campaign / "counterexamples").glob("cx_?????.json"))[0]
    assert cli.main(["replay", str(path)]) == 0
    assert cli.main(["falsify", "--family", "nope", "--out", "x"]) == 2


def test_the_benchmark_table_formats_what_it_measured():
    table = cli.bench_falsify(
        family="cut_in",
        spec="not_at_fault",
        samplers=("random", "cem"),
        seeds=(1,),
        budget=8,
        throughput_evaluations=4,
    )
    assert set(table["evaluations_per_second"]) == {"1", "2"}
    assert set(table["numpy_evaluations_per_second"]) == {"1", "2"}
    assert table["samplers"]["random"]["evaluations_to_first"][0] <= 9
    text = cli.format_falsify_table(table)
    assert "evaluations per second" in text and "random" in text and "cem" in text
    assert "on the numpy simulator (batched): 1 worker" in text
    assert table["by_family"] == {"cut_in": table["samplers"]}
    assert "family cut_in," in text.splitlines()[0]  # one family: the table as before
    assert "summary" not in text and "best" not in text


def rows(**means):
    return {
        name: {"evaluations_to_first": [m, m], "mean": float(m), "found": 2}
        for name, m in means.items()
    }


def test_the_benchmark_table_puts_every_family_beside_random():
    table = {
        "family": "tailgate",
        "families": ["tailgate", "cut_in"],
        "spec": "no_collision",
        "shield": "off",
        "budget": 300,
        "seeds": [0, 1],
        "evaluations_per_second": None,
        "by_family": {
            "tailgate": rows(random=40, cem=4, cvxpy=301),
            "cut_in": rows(random=2, cem=1),
        },
    }
    text = cli.format_falsify_table(table)
    lines = text.splitlines()
    assert lines[0].startswith("falsification benchmark: families tailgate, cut_in, spec")
    assert "evaluations per second" not in text  # not measured
    assert "family tailgate:" in lines and "family cut_in:" in lines
    assert any(line.split()[:2] == ["cvxpy", ">300,"] for line in lines)
    summary = lines.index("mean evaluations to the first counterexample (vs random):")
    assert lines[summary + 1].split() == ["sampler", "tailgate", "cut_in"]
    assert lines[summary + 2].split() == ["random", "40.0", "(1.0x)", "2.0", "(1.0x)"]
    assert lines[summary + 3].split() == ["cem", "4.0", "(10.0x)", "1.0", "(2.0x)"]
    assert lines[summary + 4].split() == ["cvxpy", "301.0", "(0.1x)", "-"]
    assert lines[summary + 5].split() == ["best", "cem", "10.0x", "cem", "2.0x"]


def test_families_are_named_like_everywhere_else(capsys):
    pool = ("cut_in", "brake_check", "tailgate", "squeeze", "target_lane_cut")  # not free
    assert cli.parse_families(None) == cli.bench_families() == cli.parse_families("all") == pool
    assert cli.parse_families("tailgate, cut_in") == ("tailgate", "cut_in")
    with pytest.raises(ConfigError, match="did you mean 'tailgate'"):
        cli.parse_families("tailgat")
    with pytest.raises(ConfigError, match="give one or more families"):
        cli.parse_families(",")
    assert main(["bench", "falsify", "--families", "tailgat"]) == 2
    assert "unknown family 'tailgat'; did you mean 'tailgate'" in capsys.readouterr().err
    assert main(["bench", "env", "--families", "cut_in"]) == 2
    assert "--families: 'bench env' does not read it (only falsify)" in capsys.readouterr().err
    assert main(["bench", "falsify", "--steps", "5"]) == 2
    assert "--steps: 'bench falsify' does not read it (only env, risk" in capsys.readouterr().err
    assert main(["bench", "shield", "--scenario", "normal"]) == 2
    assert "--scenario: 'bench shield' does not read it" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="a scenario goes with one family"):
        cli.bench_falsify(families=("cut_in", "tailgate"), scenario="cut_in")


NUMPY_FALSIFY = ["falsify", "--family", "cut_in", "--sampler", "random", "--budget", "8"]
NUMPY_FALSIFY += ["--seed", "1", "--shield", "off", "--max-counterexamples", "1"]


@pytest.fixture(scope="module")
def numpy_campaign(tmp_path_factory):
    """A campaign on the numpy simulator, through the real ``marl-ribppo`` entry point."""
    out = tmp_path_factory.mktemp("numpy") / "run"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main([*NUMPY_FALSIFY, "--simulator", "numpy", "--out", str(out)])
    assert code == 0
    return out, stdout.getvalue()


def test_falsify_on_numpy_reruns_every_counterexample_on_highway_env(numpy_campaign):
    out, printed = numpy_campaign
    assert json.loads((out / "campaign.json").read_text())["simulator"] == "numpy"
    files = sorted((out / "counterexamples").glob("cx_*.json"))
    assert len(files) == 2  # the counterexample and its shrunk version
    for path in files:
        assert json.loads(path.read_text())["scenario"]["simulator"] == "numpy"
    rerun = json.loads((out / "highway_rerun.json").read_text())
    assert [r["file"] for r in rerun] == [f"counterexamples/{p.name}" for p in files]
    for r in rerun:
        assert r["simulator"] == "numpy" and r["satisfied"] is False
        # the simulators agree: the same verdict and trace (states rounded to 1e-6), and the
        # robustness to the last few bits (where numpy's vectorised kernels, AVX-512 ones
        # for instance, round differently from the scalar maths highway-env runs on)
        assert r["highway_satisfied"] is False and r["same_trace"] is True
        assert r["highway_robustness"] == pytest.approx(r["robustness"], rel=0, abs=1e-9)
    line = "re-run on highway-env: 2 of 2 counterexamples fail there too"
    assert line in printed
    report = (out / "report.md").read_text()
    assert "| simulator | `numpy` |" in report and line in report
    assert "| highway-env |" in report and "(fails) |" in report


def test_a_numpy_counterexample_replays_on_numpy(numpy_campaign, capsys):
    out, _ = numpy_campaign
    path = sorted((out / "counterexamples").glob("cx_?????.json"))[0]
    assert call(["replay", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "trace hash matches" in printed and "on the numpy simulator" in printed


def test_resuming_with_another_simulator_is_refused_untouched(numpy_campaign, campaign, capsys):
    out, _ = numpy_campaign
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for flags in (["--simulator", "highway"], []):  # the scenario's own simulator: highway
        assert main([*NUMPY_FALSIFY, *flags, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "holds a different campaign" in err[0]
        assert "simulator 'numpy' -> 'highway'" in err[0]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # and a highway-env campaign refuses numpy
    argv = ["falsify", "--family", "cut_in", "--sampler", "random", "--budget", "8"]
    argv += ["--workers", "1", "--seed", "1", "--out", str(campaign), "--shield", "off"]
    argv += ["--max-counterexamples", "1"]
    assert json.loads((campaign / "campaign.json").read_text())["simulator"] == "highway"
    assert call([*argv, "--simulator", "numpy"]) == 2
    assert "simulator 'highway' -> 'numpy'" in capsys.readouterr().err
