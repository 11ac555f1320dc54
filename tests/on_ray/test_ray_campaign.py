"""Falsification campaigns as Ray tasks on a local instance: the same records, counterexamples
and resumption as the process backend, and trained runs shipped by value.

Skipped where Ray is not installed; `.ci/ray.sh` runs them in a virtual environment with
the ``[ray]`` extra. (This folder is not called ``ray``: with ``tests/`` on ``sys.path`` a
folder of that name would shadow a missing Ray as a namespace package.)"""

import dataclasses
import json
import shutil

import pytest

from marl_ribppo.remote import RAY_MINIMUM

ray = pytest.importorskip("ray", minversion=RAY_MINIMUM)  # a bare folder named ray has none

from marl_ribppo.cli import main as marl_main  # noqa: E402
from verification.campaign import CampaignConfig, run_campaign  # noqa: E402
from verification.remote import CACHE_ENV  # noqa: E402

pytestmark = pytest.mark.ray

BASE = CampaignConfig(
    family="cut_in",
    sampler="cem",
    budget=12,
    seed=1,
    shield="off",
    workers=2,
    max_counterexamples=2,
    shrink_steps=2,
)


def records(out):
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    return sorted(map(json.loads, lines), key=lambda r: r["index"])


def files(out):
    return sorted(p.name for p in (out / "counterexamples").iterdir())


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A local Ray instance of 2 CPUs whose workers unpack runs into ``cache``."""
    where = tmp_path_factory.mktemp("node_cache")
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {CACHE_ENV: str(where)}},
    )
    yield where
    ray.shutdown()


@pytest.fixture(scope="module")
def by_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("process") / "c"
    run_campaign(dataclasses.replace(BASE, out=str(out)), log=None)
    return out


def test_a_ray_campaign_writes_what_the_process_backend_writes(cache, by_process, tmp_path):
    out = tmp_path / "ray"
    result = run_campaign(dataclasses.replace(BASE, out=str(out), backend="ray"), log=None)
    assert result.finished and result.evaluations == BASE.budget
    assert records(out) == records(by_process)
    assert files(out) == files(by_process)
    for name in files(out):  # counterexamples chosen by index, shrunk the same way
        ours = json.loads((out / "counterexamples" / name).read_text())
        theirs = json.loads((by_process / "counterexamples" / name).read_text())
        assert ours["trace_hash"] == theirs["trace_hash"]
    assert (out / "report.md").is_file()


def test_a_process_campaign_resumes_on_ray_to_the_same_record(cache, by_process, tmp_path):
    out = tmp_path / "resumed"
    out.mkdir()
    shutil.copy(by_process / "campaign.json", out / "campaign.json")
    lines = (by_process / "evaluations.jsonl").read_text().splitlines(keepends=True)
    (out / "evaluations.jsonl").write_text("".join(lines[:5]) + lines[5][:17])  # killed mid-line
    result = run_campaign(dataclasses.replace(BASE, out=str(out), backend="ray"), log=None)
    assert result.new_evaluations == BASE.budget - 5
    assert records(out) == records(by_process)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "ribppo"
    flags = ["--total-steps", "24", "--num-steps", "12", "--num-envs", "1", "--max-cycles", "10"]
    argv = ["train", "--algo", "ribppo-s", "--scenario", "normal", "--out", str(run), *flags]
    assert marl_main([*argv, "--update-epochs", "1"]) == 0
    return run


def test_a_trained_ego_is_shipped_by_value(cache, tiny_run, tmp_path):
    config = dataclasses.replace(
        BASE, sampler="random", budget=4, ego=str(tiny_run), max_counterexamples=0
    )
    local = run_campaign(dataclasses.replace(config, out=str(tmp_path / "p")), log=None)
    remote = run_campaign(
        dataclasses.replace(config, out=str(tmp_path / "r"), backend="ray"), log=None
    )
    assert local.evaluations == remote.evaluations == 4
    assert records(tmp_path / "r") == records(tmp_path / "p")
    (copy,) = [p for p in cache.glob("*/ribppo") if p.is_dir()]
    assert (copy / "checkpoint.pt").read_bytes() == (tiny_run / "checkpoint.pt").read_bytes()
    assert (copy / "config.toml").read_text() == (tiny_run / "config.toml").read_text()
