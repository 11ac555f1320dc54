"""Campaigns end to end with tiny budgets: files, resuming, refusals, replays, shrinking."""

import dataclasses
import json

import pytest

from marl_ribppo.config import ConfigError
from verification.campaign import CampaignConfig, run_campaign
from verification.families import get_family
from verification.replay import load_counterexample, replay, replay_counterexample
from verification.report import clopper_pearson, importance_estimate

# cut_in against the weakened stack fails often enough to give counterexamples cheaply.
BASE = CampaignConfig(
    family="cut_in",
    sampler="random",
    budget=12,
    seed=1,
    spec="not_at_fault",
    shield="off",
    workers=2,
    max_counterexamples=2,
    shrink_steps=3,
    progress_every=5,
)


def records(out):
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    return {r["index"]: r for r in map(json.loads, lines)}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "full"
    result = run_campaign(dataclasses.replace(BASE, out=str(out)), log=None)
    return out, result


def test_a_campaign_writes_its_record_counterexamples_and_report(finished):
    out, result = finished
    assert result.finished and result.evaluations == 12 and result.new_evaluations == 12
    recs = records(out)
    assert sorted(recs) == list(range(12))
    assert all(set(r["point"]) == {"gap", "speed_diff", "trigger_time"} for r in recs.values())
    failing = sorted(i for i, r in recs.items() if r["failed"])
    assert failing and result.first_failure == failing[0]
    assert result.failures == len(failing)
    assert len(result.counterexamples) == min(2, len(failing))
    assert json.loads((out / "campaign.json").read_text())["budget"] == 12
    report = (out / "report.md").read_text()
    assert "robustness.png" in report and "Clopper-Pearson".lower() in report.lower()
    assert (out / "robustness.png").stat().st_size > 1000
    assert list((out / "scenes").glob("*.png"))
    rate = result.failure_rate
    assert rate is not None and rate["mean"] == pytest.approx(len(failing) / 12)


def test_counterexamples_are_the_first_failures_by_index_whatever_the_workers(finished, tmp_path):
    """With 2 workers evaluations complete in any order; the files kept are still the first
    ``max_counterexamples`` failing indices, as with 1 worker."""
    config = dataclasses.replace(BASE, seed=4, shrink_steps=0)  # 3 failures in 12 (seed 4)
    names = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        run_campaign(dataclasses.replace(config, out=str(out), workers=workers), log=None)
        failing = sorted(i for i, r in records(out).items() if r["failed"])
        assert len(failing) > config.max_counterexamples  # the choice is a real one
        expected = [f"cx_{i:05d}.json" for i in failing[: config.max_counterexamples]]
        names[workers] = sorted(p.name for p in (out / "counterexamples").glob("cx_?????.json"))
        assert names[workers] == expected
    assert names[1] == names[2]


def test_every_counterexample_replays_with_the_same_hash(finished, tmp_path):
    out, result = finished
    files = sorted((out / "counterexamples").glob("*.json"))
    assert len(files) == 2 * len(result.counterexamples)  # each with its shrunk version
    for path in files:
        outcome = replay_counterexample(path)
        assert outcome.matches and outcome.robustness < 0, path
    gif = tmp_path / "cx.gif"
    assert replay(files[0], gif=gif) and gif.stat().st_size > 0


def test_shrinking_moves_towards_the_benign_end_and_still_fails(finished):
    _, result = finished
    family = get_family("cut_in")
    for path in result.shrunk:
        data = load_counterexample(path)
        origin = data["shrunk_from"]
        assert data["robustness"] < 0 and 0.0 <= origin["t"] <= 1.0
        for name, benign in family.benign_point().items():
            start, now = origin["point"][name], data["parameters"][name]
            expected = start + origin["t"] * (benign - start)
            assert now == pytest.approx(expected, abs=1e-9)


def test_counterexample_files_are_self_contained(finished):
    _, result = finished
    data = load_counterexample(result.counterexamples[0])
    assert data["scenario"]["hdv"][0]["policy"] == "cut_in"
    assert data["scenario"]["shield"]["mode"] == "off"
    assert not data["scenario"]["ego"]["front_gap_constraint"]
    assert {"python", "numpy", "highway-env", "cvxpy", "torch"} <= set(data["versions"])
    assert data["ego"] == "greedy" and data["shield"] == "off" and data["spec"] == "not_at_fault"
    assert len(data["trace_hash"]) == 64


def test_an_interrupted_campaign_resumes_to_the_same_record(finished, tmp_path):
    out, _ = finished
    part = tmp_path / "part"
    config = dataclasses.replace(BASE, out=str(part))
    first = run_campaign(config, log=None, max_new=5)
    assert not first.finished and first.evaluations == 5 and first.report is None
    # a half-written last line, as a kill during a write leaves it
    with (part / "evaluations.jsonl").open("a") as fh:
        fh.write('{"index": 5, "robu')
    second = run_campaign(dataclasses.replace(config, workers=1), log=None)
    assert second.finished and second.new_evaluations == 7
    mine, theirs = records(part), records(out)
    assert sorted(mine) == sorted(theirs)
    for i in mine:
        assert mine[i]["point"] == theirs[i]["point"]
        assert mine[i]["trace_hash"] == theirs[i]["trace_hash"]
    assert sorted(p.name for p in (part / "counterexamples").iterdir()) == sorted(
        p.name for p in (out / "counterexamples").iterdir()
    )


@pytest.mark.parametrize(
    ("sampler", "family", "spec", "shield"),
    [
        ("hypothesis", "cut_in", "not_at_fault", "off"),
        ("cem", "cut_in", "not_at_fault", "off"),
        ("cvxpy", "brake_check", "min_gap", "on"),
    ],
)
def test_adaptive_samplers_resume_by_replaying_their_history(
    tmp_path, sampler, family, spec, shield
):
    config = CampaignConfig(
        family=family,
        sampler=sampler,
        budget=7,
        seed=2,
        spec=spec,
        shield=shield,
        max_counterexamples=0,
        out=str(tmp_path / "a"),
    )
    whole = run_campaign(config, log=None)
    split = dataclasses.replace(config, out=str(tmp_path / "b"))
    run_campaign(split, log=None, max_new=3)
    resumed = run_campaign(split, log=None)
    assert resumed.evaluations == whole.evaluations
    a, b = records(tmp_path / "a"), records(tmp_path / "b")
    assert [a[i]["trace_hash"] for i in sorted(a)] == [b[i]["trace_hash"] for i in sorted(b)]


def test_another_campaign_in_the_same_directory_is_refused_untouched(finished):
    out, _ = finished
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    other = dataclasses.replace(BASE, out=str(out), budget=20)
    with pytest.raises(ConfigError, match=r"holds a different campaign \(budget 12 -> 20\)"):
        run_campaign(other, log=None)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert before == after


def test_bad_configurations_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="did you mean 'cut_in'"):
        CampaignConfig(family="cut-in", out=str(tmp_path)).validate()
    with pytest.raises(ConfigError, match="no longitudinal adversary"):
        CampaignConfig(family="cut_in", sampler="cvxpy", out=str(tmp_path)).validate()
    with pytest.raises(ConfigError, match="budget"):
        CampaignConfig(budget=0)


def test_the_ray_backend_needs_ray(tmp_path):
    pytest.importorskip("numpy")
    try:
        import ray

        installed = hasattr(ray, "init")  # not a bare folder named ray on sys.path
    except ImportError:
        installed = False
    if installed:  # pragma: no cover - only where Ray is installed
        pytest.skip("Ray is installed")
    config = dataclasses.replace(BASE, out=str(tmp_path / "ray"), backend="ray", budget=1)
    with pytest.raises(ConfigError, match="Ray is not installed|found a folder, not Ray"):
        run_campaign(config, log=None)


def test_a_folder_named_ray_is_not_taken_for_ray(tmp_path, monkeypatch):
    import sys
    import types

    from marl_ribppo.remote import connect_ray

    # What `import ray` gives when a bare folder such as Ray's session folder /tmp/ray is
    # on sys.path and Ray is not installed: an empty namespace package.
    folder = types.ModuleType("ray")
    folder.__path__ = [str(tmp_path / "ray")]
    monkeypatch.setitem(sys.modules, "ray", folder)
    with pytest.raises(ConfigError, match="found a folder, not Ray") as err:
        connect_ray(1)
    assert str(tmp_path / "ray") in str(err.value)


def test_a_ray_older_than_the_minimum_is_refused_by_name(monkeypatch):
    import sys
    import types

    from marl_ribppo.remote import RAY_MINIMUM, connect_ray, version_tuple

    assert version_tuple("2.40.0rc1") == (2, 40, 0) and version_tuple("2.9") == (2, 9)
    assert version_tuple("2.9.3") < version_tuple(RAY_MINIMUM) <= version_tuple("2.61.0")
    old = types.ModuleType("ray")
    old.__version__ = "2.9.3"  # type: ignore[attr-defined]
    old.init = lambda *a, **k: pytest.fail("an old Ray must not be started")  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ray", old)
    with pytest.raises(ConfigError, match=f"Ray 2.9.3 is older than {RAY_MINIMUM}"):
        connect_ray(1)


def test_the_ray_minimum_is_the_ray_extras_lower_bound():
    import re
    import tomllib
    from pathlib import Path

    from marl_ribppo.remote import RAY_MINIMUM

    root = Path(__file__).resolve().parents[2]
    extras = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    bounds = [
        m.group(1)
        for extra in ("ray", "rllib")
        for req in extras["optional-dependencies"][extra]
        if (m := re.fullmatch(r"ray(?:\[\w+\])?>=([\d.]+),<\d+", req.replace(" ", "")))
    ]
    assert len(bounds) == 2 and set(bounds) == {RAY_MINIMUM}


def test_tampered_and_malformed_files_are_refused(finished, tmp_path):
    _, result = finished
    data = json.loads(result.counterexamples[0].read_text())
    data["parameters"]["gap"] += 1.0
    tampered = tmp_path / "tampered.json"
    tampered.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="tampered"):
        replay(tampered)
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ConfigError, match="malformed"):
        replay(broken)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"format": "marl-ribppo-counterexample/1"}))
    with pytest.raises(ConfigError, match="missing"):
        replay(partial)


def test_failure_rate_estimators():
    exact = clopper_pearson(0, 10)
    assert exact["mean"] == 0.0 and exact["ci_low"] == 0.0
    assert exact["ci_high"] == pytest.approx(1 - 0.025 ** (1 / 10))  # the closed form at 0
    # Uniform proposals have weight 1: the estimate is the plain failure fraction.
    est = importance_estimate([True, False, False, False], [0.0] * 4)
    assert est["mean"] == pytest.approx(0.25) and est["effective_samples"] == pytest.approx(4.0)


def test_a_campaign_whose_scenario_file_changed_is_not_resumed(tmp_path):
    import tomli_w

    from marl_ribppo.scenario import load_scenario

    scenario = tmp_path / "scene.toml"
    data = load_scenario("cut_in").to_dict()
    scenario.write_text(tomli_w.dumps(data))
    out = tmp_path / "campaign"

    def config() -> CampaignConfig:
        return CampaignConfig(
            family="cut_in",
            sampler="random",
            budget=2,
            seed=0,
            out=str(out),
            scenario=str(scenario),
            workers=1,
            max_counterexamples=0,
        )

    run_campaign(config(), log=None, max_new=1)  # interrupted after one evaluation
    saved = json.loads((out / "campaign.json").read_text())
    assert len(saved["scenario_sha256"]) == 64
    data["ego"]["speed"] = [21.0, 22.0]  # an edit that changes every evaluation
    scenario.write_text(tomli_w.dumps(data))
    before = (out / "evaluations.jsonl").read_text()
    with pytest.raises(ConfigError, match="the scenario's content changed since the campaign"):
        run_campaign(config(), log=None)
    assert (out / "evaluations.jsonl").read_text() == before  # nothing touched
    # a campaign recorded before the digest existed resumes as before
    saved.pop("scenario_sha256")
    (out / "campaign.json").write_text(json.dumps(saved))
    assert run_campaign(config(), log=None).evaluations == 2


def test_a_version_1_digest_leaves_out_the_keys_added_later_at_their_default():
    """A version-1 campaign (recorded before ``ego.speed_step_from`` and ``start`` existed)
    resumes: its digest was of the scenario without those keys, and its rule leaves them
    out at their defaults; version 2 digests the whole scenario."""
    import copy
    import hashlib

    from marl_ribppo.scenario import load_scenario, scenario_digest
    from verification.campaign import _scenario_digest_v1

    data = load_scenario("cut_in").to_dict()
    assert data["ego"]["speed_step_from"] == "target" and data["start"] == "any"
    legacy = copy.deepcopy(data)
    del legacy["ego"]["speed_step_from"], legacy["start"]
    recorded = hashlib.sha256(json.dumps(legacy, sort_keys=True).encode("utf-8")).hexdigest()
    assert _scenario_digest_v1(data) == recorded
    assert _scenario_digest_v1({**data, "start": "plausible"}) != recorded
    data["ego"]["speed_step_from"] = "speed"  # another scenario: another digest
    assert _scenario_digest_v1(data) != recorded
    whole = hashlib.sha256(json.dumps(data, sort_keys=True).encode("utf-8")).hexdigest()
    assert scenario_digest(data) == whole


def test_a_batched_numpy_campaign_records_what_highway_env_records(tmp_path):
    """On the numpy simulator a worker runs its evaluations as one batch (`run_requests`);
    the simulators agree to the bit, and so do the two campaigns, evaluation by evaluation."""

    def records(simulator: str, workers: int, sampler: str) -> list[dict]:
        out = tmp_path / f"{simulator}_{workers}_{sampler}"
        config = CampaignConfig(
            family="cut_in",
            sampler=sampler,
            budget=20,
            seed=3,
            out=str(out),
            shield="off",
            spec="no_collision",
            workers=workers,
            max_counterexamples=0,
            simulator=simulator,
        )
        run_campaign(config, log=None)
        lines = (out / "evaluations.jsonl").read_text().splitlines()
        keep = ("index", "point", "robustness", "trace_hash", "failed")
        rows = [{k: json.loads(line).get(k) for k in keep} for line in lines]
        return sorted(rows, key=lambda r: r["index"])  # written in completion order

    for sampler in ("random", "cem"):
        reference = records("highway", 1, sampler)
        assert len(reference) == 20
        assert records("numpy", 1, sampler) == reference
    assert records("numpy", 2, "cem") == reference
    assert any(r["failed"] for r in reference) and not all(r["failed"] for r in reference)


def test_a_campaign_recorded_before_the_sloped_margin_goes_on_with_the_clearance(tmp_path):
    def config(out, **spec_params):
        return CampaignConfig(
            family="tailgate",
            sampler="random",
            budget=4,
            seed=1,
            out=str(out),
            shield="off",
            spec="no_collision",
            workers=1,
            max_counterexamples=0,
            spec_params=spec_params,
        )

    def robustness(out):
        lines = (out / "evaluations.jsonl").read_text().splitlines()
        return sorted((r["index"], r["robustness"]) for r in map(json.loads, lines))

    reference = tmp_path / "clearance"
    run_campaign(config(reference, robustness="clearance"), log=None)
    sloped = tmp_path / "sloped"
    run_campaign(config(sloped), log=None)
    assert json.loads((sloped / "campaign.json").read_text())["robustness_margin"] == "sloped"
    assert robustness(sloped) != robustness(reference)  # the margins differ on these scenes
    old = tmp_path / "old"
    run_campaign(config(old, robustness="clearance"), log=None, max_new=2)
    saved = json.loads((old / "campaign.json").read_text())
    # as campaigns were recorded before the margin existed (format version 1)
    for key in ("format_version", "robustness_margin", "scenario_sha256"):
        saved.pop(key)
    saved["spec_params"] = {}
    (old / "campaign.json").write_text(json.dumps(saved))
    run_campaign(config(old), log=None)  # resumed without naming a margin
    assert robustness(old) == robustness(reference)
    with pytest.raises(ConfigError, match="holds a different campaign"):
        run_campaign(config(old, robustness="sloped"), log=None)


def test_a_campaign_starts_no_more_workers_than_its_budget(tmp_path, monkeypatch):
    from verification import campaign as camp

    started = []
    real = camp.WorkerPool.__init__

    def spy(self, workers, backend, address=None):
        started.append(workers)
        real(self, workers, backend, address)

    monkeypatch.setattr(camp.WorkerPool, "__init__", spy)
    config = camp.CampaignConfig(
        family="cut_in", budget=2, workers=24, out=str(tmp_path / "c"), simulator="numpy"
    )
    result = camp.run_campaign(config, log=None)
    assert result.evaluations == 2 and started == [2]


@pytest.mark.parametrize(
    "argv",
    [
        ["falsify", "--family", "cut_in", "--budget", "2", "--backend", "ray", "--out", "{out}"],
        ["experiment", "paper", "--backend", "ray", "--out", "{out}"],
        ["robust-train", "--backend", "ray", "--out", "{out}"],
    ],
)
def test_backend_ray_without_ray_is_one_error_before_anything_is_written(
    argv, tmp_path, monkeypatch, capsys
):
    import builtins

    from marl_ribppo.cli import main

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    out = tmp_path / "out"
    assert main([a.format(out=out) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Ray is not installed" in err[0]
    assert not out.exists()
