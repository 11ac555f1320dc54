"""`marl-ribppo robust-train`: two tiny rounds, killed in the second and resumed, then grown
by a third; the mixture's pool grows with each round; a directory of another configuration
is refused."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from marl_ribppo.cli import main
from verification.robust import MixtureEnv, Opponent, config_from_mapping, pool_for

TINY = """
rounds = 2
steps_per_round = 32
adversary_steps = 64
campaign_budget = 4
workers = 1
eval_episodes = 2
[train]
num_envs = 1
num_steps = 8
update_epochs = 1
num_minibatches = 1
checkpoint_every = 1
max_cycles = 10
[adversary_train]
num_envs = 1
num_steps = 32
max_cycles = 10
[scene.mpc]
front_prediction = "constant_speed"
"""


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_two_tiny_rounds_killed_and_resumed(tmp_path: Path, capsys) -> None:
    spec = tmp_path / "robust.toml"
    spec.write_text(TINY)
    out = tmp_path / "rob"
    argv = ["robust-train", "--config", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "marl_ribppo.cli", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=_default_sigint,
    )
    target = out / "round_2" / "ego" / "checkpoint.pt"
    try:
        # However long a loaded machine takes: until round 2's ego has a checkpoint (the
        # child ending on its own first is a failure).
        while not ((out / "round_1" / "DONE").is_file() and target.is_file()):
            assert proc.poll() is None, "robust-train ended before it could be killed"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (out / "round_1" / "DONE").is_file() and not (out / "round_2" / "DONE").is_file()
    capsys.readouterr()
    assert main(argv) == 0
    assert "2/2 rounds done" in capsys.readouterr().out
    for k in (1, 2):
        folder = out / f"round_{k}"
        for part in (
            "ego/checkpoint.pt",
            "adversary/checkpoint.pt",
            "campaign/report.md",
            "eval.json",
        ):
            assert (folder / part).is_file(), (k, part)
        report = json.loads((folder / "eval.json").read_text())
        assert set(report) == {"idm", "adversary"}
    # Round 2's ego continued round 1's: its step counter holds both rounds' budgets.
    from marl_ribppo.ppo.checkpoint import load_checkpoint

    assert load_checkpoint(out / "round_2" / "ego" / "checkpoint.pt")["global_step"] == 64
    # Round 2 trained against round 1's adversary and counterexamples too.
    pool = pool_for(out, 2)
    kinds = {o.kind for o in pool}
    assert {"idm", "families", "adversaries"} <= kinds
    assert len([o for o in pool_for(out, 1) if o.kind == "adversaries"]) == 0
    # `scene` reached every scene of the run: the adversaries', the campaigns', the
    # evaluations' (and, through the same overrides, the ego's training scenes).
    import tomllib

    def prediction(path: Path) -> str:
        return tomllib.loads(path.read_text())["mpc"]["front_prediction"]

    assert sorted(p.name for p in (out / "scenes").iterdir()) == [
        "adversary.toml",
        "cut_in.toml",
        "normal.toml",
    ]
    for path in (out / "scenes").iterdir():
        assert prediction(path) == "constant_speed"
    for k in (1, 2):
        assert prediction(out / f"round_{k}" / "adversary" / "scenario.toml") == "constant_speed"
        campaign = json.loads((out / f"round_{k}" / "campaign" / "campaign.json").read_text())
        assert campaign["scenario"] == str(out / "scenes" / "cut_in.toml")
    assert all(
        o.scenario["mpc"]["front_prediction"] == "constant_speed"
        for o in pool
        if o.scenario is not None
    )

    # A finished run grows by a round: rounds 1-2 stay as they were, round 3 continues
    # round 2's ego and trains against both earlier adversaries; the record says 3.
    kept = {
        p: p.read_bytes()
        for k in (1, 2)
        for p in (out / f"round_{k}").rglob("*")
        if p.is_file() and "tensorboard" not in p.parts
    }
    spec.write_text(TINY.replace("rounds = 2", "rounds = 3"))
    assert main(argv) == 0
    assert "3/3 rounds done" in capsys.readouterr().out
    assert all(p.read_bytes() == data for p, data in kept.items())
    assert (out / "round_3" / "DONE").is_file()
    assert load_checkpoint(out / "round_3" / "ego" / "checkpoint.pt")["global_step"] == 96
    assert len([o for o in pool_for(out, 3) if o.kind == "adversaries"]) == 2
    assert json.loads((out / "robust.json").read_text())["rounds"] == 3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--rounds", "2", "--seed", "1"],
            "holds a different robust-training run (differs in seed)",
        ),
        (["--rounds", "1"], "holds a run of 2 rounds; --rounds may grow, not shrink (got 1)"),
    ],
)
def test_a_directory_of_another_configuration_is_refused(
    tmp_path: Path, capsys, argv, message
) -> None:
    out = tmp_path / "rob"
    out.mkdir()
    config = config_from_mapping({"rounds": 2})
    (out / "robust.json").write_text(json.dumps(config.identity()))
    before = (out / "robust.json").read_text()
    assert main(["robust-train", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert (out / "robust.json").read_text() == before
    assert sorted(p.name for p in out.iterdir()) == ["robust.json"]


def test_the_mixture_draws_opponents_by_weight_and_seed() -> None:
    pool = [
        Opponent("idm", "idm"),
        Opponent("families", "cut_in"),
        Opponent("families", "tailgate"),
    ]
    weights = {"idm": 0.5, "families": 0.5, "adversaries": 1.0}  # no adversary yet: ignored
    env = MixtureEnv(pool, weights, {"ego": {"observation": "kinematics"}}, seed=0)
    assert env.kinds == ["idm", "families"] and env.probs == [0.5, 0.5]
    seen = []
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        seen.append(env.current)
        assert obs.shape == env.observation_space.shape
    again = MixtureEnv(pool, weights, {"ego": {"observation": "kinematics"}}, seed=0)
    assert [again.reset(seed=s) and again.current for s in range(12)] == seen
    assert {"idm", "cut_in", "tailgate"} <= set(seen)
    obs, _, _, _, info = env.step(1)
    assert np.all(np.isfinite(obs)) and "speed" in info


@pytest.mark.parametrize(
    ("data", "names"),
    [
        ({"algo": "dqn"}, "robust.algo"),
        ({"mixture": {"idm": 1.0, "monsters": 1.0}}, "robust.mixture.monsters"),
        ({"train": {"seed": 3}}, "robust.train.seed"),
        ({"train": {"anneal_start": 5}}, "robust.train.anneal_start"),
        ({"train": {"num_envs": 0}}, "num_envs"),
        ({"scene": {"mpc": {"front_predictoin": "braking"}}}, "robust.scene: .*front_predictoin"),
        ({"scene": {"mpc": {"front_prediction": "psychic"}}}, "robust.scene: .*front_prediction"),
        # the adversary and campaign phases' settings, checked before round 1 starts
        ({"adversary_hdvs": [7]}, "robust.adversary_hdvs: .*3 HDVs"),
        ({"adversary_hdvs": []}, "robust.adversary_hdvs"),
        ({"adversary_scenario": "nosuch"}, "robust.adversary_scenario: unknown scenario"),
        ({"adversary_train": {"lerning_rate": 1e-3}}, "did you mean 'learning_rate'"),
        ({"campaign_family": "cutin"}, "robust.campaign_family: .*did you mean 'cut_in'"),
        ({"campaign_family": "adversary"}, "robust.campaign_family: .*--adversary"),
        ({"campaign_sampler": "cme"}, "robust.campaign_sampler: .*did you mean 'cem'"),
        ({"campaign_sampler": "cvxpy"}, "robust.campaign_sampler: .*no longitudinal"),
    ],
)
def test_bad_configurations_are_one_line_errors(data, names) -> None:
    from marl_ribppo.config import ConfigError

    with pytest.raises(ConfigError, match=names):
        config_from_mapping(data)


def test_each_round_anneals_the_learning_rate_over_its_own_steps() -> None:
    from marl_ribppo.ppo.core import learning_rate_share

    config = config_from_mapping({"steps_per_round": 32_000})
    for k, (start, total) in enumerate([(48_000, 80_000), (80_000, 112_000)], start=1):
        ego = config.ego_config(k, 48_000)
        assert (ego.anneal_start, ego.total_steps) == (start, total)
        # Full rate at the round's first step, half way through it half, 0 at its end.
        assert learning_rate_share(start, ego.anneal_start, ego.total_steps) == 1.0
        assert learning_rate_share(start + 16_000, ego.anneal_start, ego.total_steps) == 0.5
        assert learning_rate_share(total, ego.anneal_start, ego.total_steps) == 0.0
    # A plain run anneals over its whole budget, and a resume continues that schedule.
    assert learning_rate_share(12_500, 0, 50_000) == 0.75
    assert learning_rate_share(60_000, 0, 50_000) == 0.0


def test_the_simulator_reaches_the_ego_the_adversary_and_the_identity() -> None:
    from marl_ribppo.config import ConfigError

    plain = config_from_mapping({})
    assert plain.simulator is None and "simulator" not in plain.identity()  # None: no value
    assert "simulator" not in plain.ego_config(1).env_overrides()
    config = config_from_mapping({"simulator": "numpy"})
    assert config.identity()["simulator"] == "numpy"
    assert config.ego_config(2).env_overrides()["simulator"] == "numpy"
    with pytest.raises(ConfigError, match="simulator"):
        config_from_mapping({"simulator": "bullet"})


def test_scene_keys_reach_the_mixture_and_leave_old_identities_alone() -> None:
    from verification.robust import ROBUST_FORMAT

    plain = config_from_mapping({})
    assert plain.identity()["scene"] == {}
    # a run recorded before `scene` (robust.json version 1) resumes
    old = {k: v for k, v in plain.identity().items() if k != "scene"}
    assert ROBUST_FORMAT.read(old, "robust.json") == plain.identity()
    assert ROBUST_FORMAT.read(ROBUST_FORMAT.stamp(plain.identity()), "-") == plain.identity()
    scene = {"mpc": {"front_prediction": "constant_speed"}}
    config = config_from_mapping({"scene": scene})
    assert config.identity()["scene"] == scene
    env = MixtureEnv([Opponent("idm", "idm")], {"idm": 1.0}, {"ego": {}, **scene}, seed=0)
    env.reset(seed=0)
    assert env.env.par_env.config.mpc.front_prediction == "constant_speed"


@pytest.mark.parametrize(
    "name",
    [
        "robust.toml",
        "control.toml",
        "robust_constant_speed.toml",
        "control_constant_speed.toml",
        "robust_idm_heavy.toml",
    ],
)
def test_the_documented_configurations_load(name) -> None:
    import tomllib

    path = Path(__file__).parents[2] / "docs" / "adversarial" / name
    config = config_from_mapping(tomllib.loads(path.read_text()))
    assert config.rounds == 3 and config.steps_per_round == 32_000
    if "constant_speed" in name or "idm_heavy" in name:
        assert config.scene == {"mpc": {"front_prediction": "constant_speed"}}
    if "idm_heavy" in name:  # robust_constant_speed.toml but for the mixture
        assert config.mixture == {
            "idm": 0.6,
            "families": 0.15,
            "adversaries": 0.15,
            "counterexamples": 0.1,
        }


def test_a_bad_later_phase_setting_writes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "robust"
    assert main(["robust-train", "--campaign-sampler", "cme", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--campaign-sampler (robust.campaign_sampler)" in err[0]
    assert not out.exists()
