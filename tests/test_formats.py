"""Format versions of the records the commands write (`marl_ribppo.formats`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from marl_ribppo.config import ConfigError
from marl_ribppo.formats import FORMAT_KEY, FORMATS, RecordFormat


def test_a_record_is_brought_up_one_migration_per_version() -> None:
    steps: list[int] = []

    def up(v: int):  # type: ignore[no-untyped-def]
        def migrate(data: dict) -> dict:  # type: ignore[type-arg]
            steps.append(v)
            return {**data, f"added_by_{v}": True}

        return migrate

    fmt = RecordFormat("thing", 3, {1: up(1), 2: up(2)})
    assert fmt.read({"a": 1}, "f") == {"a": 1, "added_by_1": True, "added_by_2": True}
    assert steps == [1, 2]  # no key: version 1, each migration once, in order
    assert fmt.read({FORMAT_KEY: 2, "a": 1}, "f") == {"a": 1, "added_by_2": True}
    assert fmt.read(fmt.stamp({"a": 1}), "f") == {"a": 1}
    assert fmt.stamp({"a": 1}) == {FORMAT_KEY: 3, "a": 1}
    with pytest.raises(ValueError, match="no migration from version 2"):
        RecordFormat("broken", 3, {1: up(1)})


@pytest.mark.parametrize(
    ("version", "message"),
    [
        (4, "f: thing format version 4, newer than the 3 this marl-ribppo reads; upgrade"),
        (0, "f: format_version 0 is not a format version"),
        ("2", "f: format_version '2' is not a format version"),
        (True, "f: format_version True is not a format version"),
    ],
)
def test_a_version_this_code_cannot_read_is_one_error_naming_it(version, message) -> None:
    fmt = RecordFormat("thing", 3, {1: dict, 2: dict})
    with pytest.raises(ConfigError, match=message):
        fmt.read({FORMAT_KEY: version}, "f")


def test_every_directory_kind_has_its_format() -> None:
    import marl_ribppo.adversary.config  # each registers its format
    import marl_ribppo.ppo.config  # noqa: F401
    import verification.campaign
    import verification.replay
    import verification.robust  # noqa: F401

    versions = {name: fmt.version for name, fmt in FORMATS.items()}
    assert versions == {
        "adversary-run": 1,
        "campaign": 2,
        "counterexample": 2,
        "ego-run": 2,
        "robust-training-run": 2,
    }


def test_directories_of_a_newer_version_are_refused_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import tomli_w

    from marl_ribppo.cli import main
    from marl_ribppo.ppo.config import TrainConfig

    campaign = tmp_path / "campaign"
    campaign.mkdir()
    (campaign / "campaign.json").write_text(json.dumps({FORMAT_KEY: 9, "family": "cut_in"}))
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text(tomli_w.dumps({FORMAT_KEY: 9, **TrainConfig().to_dict()}))
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    cases = [
        (
            ["falsify", "--family", "cut_in", "--budget", "1", "--out", str(campaign)],
            "campaign format version 9, newer than the 2",
        ),
        (["evaluate", str(run), "--episodes", "1"], "ego run format version 9, newer than the 2"),
        (
            ["train", "--config", str(run / "config.toml"), "--out", str(tmp_path / "new")],
            "ego run format version 9",
        ),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_a_runs_config_copied_as_a_template_trains(tmp_path: Path) -> None:
    """A run's config.toml carries its format version; given as --config it is read as a
    config file (the version checked and dropped, nothing migrated)."""
    import tomli_w

    from marl_ribppo.ppo.config import RUN_FORMAT, TrainConfig, load_train_toml

    path = tmp_path / "config.toml"
    path.write_text(tomli_w.dumps(RUN_FORMAT.stamp(TrainConfig(total_steps=96).to_dict())))
    assert load_train_toml(path)["total_steps"] == 96
    assert FORMAT_KEY not in load_train_toml(path)
    # as a run's saved config of version 1 it gets version 1's defaults (legacy_defaults)
    old = TrainConfig(algo="ppo").to_dict()
    del old["front_gap"], old["norm_reward"]
    path.write_text(tomli_w.dumps(old))
    saved = load_train_toml(path, legacy=True)
    assert (saved["front_gap"], saved["norm_reward"]) == ("off", False)
