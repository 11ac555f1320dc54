"""One registry per extension point: a spec, a family and a sampler registered at run time
are choices of the CLI, run in a campaign, and join the lists derived from the registries
(robust training's pool, the matrix's default opponents, the benchmark's defaults)."""

import dataclasses
import json

import pytest

from marl_ribppo.cli import build_parser, main
from marl_ribppo.config import ConfigError
from marl_ribppo.registry import Registry
from verification import cli as vcli
from verification.families import FAMILIES, pool_families, register_family
from verification.robust import Opponent, pool_for
from verification.samplers import SAMPLERS, RandomSampler, register_sampler
from verification.specs import SPECS, get_spec, register_spec


def test_a_registry_refuses_a_taken_name_and_names_the_nearest():
    reg = Registry("widget", "widgets", {"alpha": 1})
    reg.register("alpha", 1)  # the same object again is a no-op
    with pytest.raises(ValueError, match="widget name 'alpha' is taken"):
        reg.register("alpha", 2)
    for bad in ("two words", "a,b", "", "-x"):
        with pytest.raises(ValueError, match="name must be letters"):
            reg.register(bad, 3)
    reg.register("ribppo-s", 4)
    with pytest.raises(ConfigError, match="unknown widget 'alpah'; did you mean 'alpha'"):
        reg.lookup("alpah")
    with pytest.raises(ConfigError, match="did you mean 'beta'"):
        reg.lookup("bta", extra=("beta",))
    reg.unregister("alpha")
    assert reg.names() == ("ribppo-s",)


class DummySampler(RandomSampler):
    name = "dummy_random"


def dummy_spec(trace, params=None):
    return get_spec("no_collision")(trace, params)


@pytest.fixture
def dummies():
    family = dataclasses.replace(FAMILIES["tailgate"], id="dummy_tail", description="a copy")
    register_family(family)
    register_sampler(DummySampler)
    register_spec("dummy_spec", dummy_spec)
    try:
        yield family
    finally:
        FAMILIES.unregister("dummy_tail")
        SAMPLERS.unregister("dummy_random")
        SPECS.unregister("dummy_spec")


def test_registered_dummies_are_everywhere_the_registries_are_read(dummies, tmp_path, capsys):
    # the lists derived from the registries
    assert pool_families()[-1] == "dummy_tail" and "free" not in pool_families()
    assert vcli.bench_families() == pool_families()
    assert "dummy_random" in vcli.bench_samplers()
    assert vcli.default_opponents() == ("idm", *pool_families())
    assert Opponent("families", "dummy_tail") in pool_for(tmp_path, 1)
    # the CLI's help and choices
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    text = sub.choices["falsify"].format_help()
    assert "dummy_random" in text and "dummy_spec" in text and "dummy_tail" in text
    out = tmp_path / "campaign"
    argv = ["falsify", "--family", "dummy_tail", "--sampler", "dummy_random"]
    argv += ["--spec", "dummy_spec", "--budget", "3", "--simulator", "numpy", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    saved = json.loads((out / "campaign.json").read_text())
    assert (saved["family"], saved["sampler"], saved["spec"]) == (
        "dummy_tail",
        "dummy_random",
        "dummy_spec",
    )
    assert len((out / "evaluations.jsonl").read_text().splitlines()) == 3


def test_unregistered_names_are_one_error_naming_the_nearest(capsys, tmp_path):
    argv = ["falsify", "--family", "tailgat", "--budget", "2", "--out", str(tmp_path / "c")]
    assert main(argv) == 2
    assert "did you mean 'tailgate'" in capsys.readouterr().err
    argv = ["falsify", "--family", "tailgate", "--sampler", "cme", "--out", str(tmp_path / "c")]
    assert main(argv) == 2
    assert "did you mean 'cem'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_a_family_may_not_take_the_adversary_id():
    with pytest.raises(ValueError, match="reserved"):
        register_family(dataclasses.replace(FAMILIES["tailgate"], id="adversary"))
