"""The falsify / replay sub-commands as another CLI wires them, and the benchmark helpers."""

import argparse
import json

import pytest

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
        (["--family", "cut_in", "--budget", "0"], "--budget must be >= 1"),
        (["--family", "cut_in", "--shield", "of"], "did you mean 'off'"),
        (["--family", "cut_in", "--sampler", "cvxpy"], "no longitudinal adversary"),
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
    assert table["samplers"]["random"]["evaluations_to_first"][0] <= 9
    text = cli.format_falsify_table(table)
    assert "evaluations per second" in text and "random" in text and "cem" in text
