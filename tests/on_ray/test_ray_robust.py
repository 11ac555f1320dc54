"""robust-train's campaigns on Ray: a tiny round whose campaign runs as Ray tasks against
the round's freshly trained ego (shipped by value), and the same directory resumed on the
process backend."""

import json
from pathlib import Path

import pytest

from marl_ribppo.remote import RAY_MINIMUM

pytest.importorskip("ray", minversion=RAY_MINIMUM)  # a bare folder named ray has none

from marl_ribppo.cli import main

pytestmark = pytest.mark.ray

TINY = """
rounds = 1
steps_per_round = 32
adversary_steps = 64
campaign_budget = 4
workers = 2
eval_episodes = 2
[train]
num_envs = 1
num_steps = 8
update_epochs = 1
num_minibatches = 1
max_cycles = 10
[adversary_train]
num_envs = 1
num_steps = 32
max_cycles = 10
"""


def test_a_tiny_round_with_its_campaign_on_ray(tmp_path: Path) -> None:
    spec = tmp_path / "robust.toml"
    spec.write_text(TINY)
    out = tmp_path / "rob"
    argv = ["robust-train", "--config", str(spec), "--out", str(out)]
    assert main([*argv, "--backend", "ray"]) == 0
    campaign = out / "round_1" / "campaign"
    lines = (campaign / "evaluations.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["index"] for line in lines) == [0, 1, 2, 3]
    assert json.loads((campaign / "campaign.json").read_text())["ego"].endswith("ego")
    saved = json.loads((out / "robust.json").read_text())
    assert "backend" not in saved and "address" not in saved  # runtime settings
    # The finished run is the same run on the process backend: nothing to redo.
    before = (campaign / "evaluations.jsonl").read_text()
    assert main(argv) == 0
    assert (campaign / "evaluations.jsonl").read_text() == before
