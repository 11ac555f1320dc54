"""The learner interface: every algorithm dispatches through its registered learner, and a
learner registered at run time trains, resumes and loads with no other file touched."""

import json
from pathlib import Path

import pytest

from marl_ribppo.cli import main
from marl_ribppo.ppo.config import ALGOS, VARIANTS, TrainConfig, Variant
from marl_ribppo.ppo.learners import LEARNERS, TrainResult, learner_for, register_learner
from marl_ribppo.ppo.policy import POLICIES


def test_every_algorithm_has_a_registered_learner_and_policy_loader():
    assert ALGOS == tuple(VARIANTS)
    for algo in ALGOS:
        learner = learner_for(TrainConfig(algo=algo))
        assert learner is LEARNERS[VARIANTS[algo].learner]
        assert VARIANTS[algo].learner in POLICIES
    assert learner_for(TrainConfig(algo="ribppo-s")).shield_mode == "mask"
    assert learner_for(TrainConfig(algo="dqn")).shield_mode == "replace"


def test_the_adversary_is_a_registered_learner_but_not_an_ego_one():
    from marl_ribppo.adversary.learner import AdversaryPPO
    from marl_ribppo.config import ConfigError

    assert isinstance(LEARNERS["adversary"], AdversaryPPO)
    VARIANTS.register("adv-as-ego", Variant("kinematics", "mlp", False, False, learner="adversary"))
    try:
        with pytest.raises(ConfigError, match="learner 'adversary' does not train an ego"):
            learner_for(TrainConfig(algo="adv-as-ego"))
    finally:
        VARIANTS.unregister("adv-as-ego")
    with pytest.raises(ConfigError, match="adversary: this learner trains on its scenario only"):
        LEARNERS["adversary"].train(None, Path("."), env_fns=[])


class Constant:
    """A policy that always picks IDLE."""

    def __init__(self, run_dir, config, mode="greedy"):
        self.steps = json.loads((Path(run_dir) / "dummy.json").read_text())["steps"]

    def reset(self, seed):
        pass

    def act(self, obs, info):
        return 1


class DummyLearner:
    """Counts steps into a JSON file instead of training."""

    shield_mode = "replace"

    def train(self, config, run_dir, resume=False, extra_overrides=None, env_fns=None):
        (run_dir / "dummy.json").write_text(json.dumps({"steps": config.total_steps}))
        return TrainResult(run_dir, config.total_steps, 1, 0)

    def load(self, run_dir, config, mode="greedy"):
        return Constant(run_dir, config, mode)

    def completed_steps(self, run_dir, config):
        return int(json.loads((run_dir / "dummy.json").read_text())["steps"])


@pytest.fixture
def dummy():
    register_learner("dummy", DummyLearner())
    POLICIES.register("dummy", Constant)
    VARIANTS.register("dummy-idle", Variant("kinematics", "mlp", False, False, learner="dummy"))
    try:
        yield
    finally:
        VARIANTS.unregister("dummy-idle")
        POLICIES.unregister("dummy")
        LEARNERS.unregister("dummy")


def test_a_learner_registered_at_run_time_trains_resumes_and_evaluates(dummy, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "--algo", "dummy-idle", "--total-steps", "7", "--simulator", "numpy"]
    assert main([*argv, "--out", str(run)]) == 0
    assert json.loads((run / "dummy.json").read_text()) == {"steps": 7}
    assert main(["train", "--resume", str(run), "--total-steps", "9"]) == 0
    assert json.loads((run / "dummy.json").read_text()) == {"steps": 9}
    # resuming to fewer steps than the checkpoint holds is refused through the learner
    assert main(["train", "--resume", str(run), "--total-steps", "8"]) == 2
    assert "has done 9 steps already" in capsys.readouterr().err
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(run), "--episodes", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["algo"] == "dummy-idle"


def test_an_unknown_algorithm_names_the_nearest(capsys, tmp_path):
    assert main(["train", "--algo", "ribpo-s", "--out", str(tmp_path / "r")]) == 2
    assert "unknown algorithm 'ribpo-s'; did you mean 'ribppo-s'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
