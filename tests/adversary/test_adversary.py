"""The learned adversary: its reward on hand-built scenes (attribution both ways), a tiny
training run end to end, its run as an HDV policy, and its bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from marl_ribppo import TrafficState
from marl_ribppo.adversary.reward import TERMS, AdversaryReward, AdversaryWeights
from marl_ribppo.cli import main

DT = 0.5
W = AdversaryWeights()


def term(outcome, name, k=0):
    return float(outcome.terms[k, TERMS.index(name)])


def rollout(states, rows=(1,), speed_limit=30.0, risks=None):
    reward = AdversaryReward(rows, DT, speed_limit)
    reward.reset(states[0])
    return [reward.step(s, (risks or {}).get(i, 0.0)) for i, s in enumerate(states[1:], 1)]


def lane_states(x_ego, x_adv, v_ego, v_adv, y_adv=4.0, crash_at=None, ax=None):
    """Ego and one adversary, the ego in lane 1, one state per entry of the lists."""
    out = []
    for k, (xe, xa, ve, va) in enumerate(zip(x_ego, x_adv, v_ego, v_adv, strict=True)):
        crashed = [False, False] if crash_at is None or k < crash_at else [True, True]
        out.append(
            TrafficState(
                x=[xe, xa],
                y=[4.0, y_adv if np.isscalar(y_adv) else y_adv[k]],
                vx=[ve, va],
                ax=[0.0, 0.0 if ax is None else ax[k]],
                crashed=crashed,
                time=k * DT,
            )
        )
    return out


def test_the_ego_rear_ending_the_adversary_pays_the_adversary():
    # The adversary has been ahead in the ego's lane all along at 12 m/s, the ego at 24 m/s:
    # the ego hits a vehicle in its own lane (rule rear_end), the ego alone is responsible.
    xs = [0.0, 12.0, 24.0]
    outcomes = rollout(lane_states(xs, [18.0, 24.0, 29.0], [24.0] * 3, [12.0] * 3, crash_at=2))
    last = outcomes[-1]
    assert last.ego_collision == "rear_end" and last.ego_at_fault and last.ego_partner == 1
    assert term(last, "ego_at_fault") == W.ego_at_fault
    assert term(last, "adversary_fault") == 0.0 and term(last, "other_collision") == 0.0


def test_the_adversary_rear_ending_the_ego_costs_the_adversary():
    # Now the adversary is behind and faster: it is the rear vehicle, it is responsible.
    outcomes = rollout(
        lane_states([20.0, 30.0, 40.0], [0.0, 14.0, 35.0], [20.0] * 3, [30.0] * 3, crash_at=2)
    )
    last = outcomes[-1]
    assert last.ego_collision == "rear_end" and not last.ego_at_fault
    assert term(last, "adversary_fault") == -W.adversary_fault
    assert term(last, "ego_at_fault") == 0.0
    assert last.rewards[0] == pytest.approx(last.terms[0].sum())


def test_a_contact_with_neither_moving_sideways_is_shared():
    # Side by side, the adversary's body reaching into the ego's lane from the start, no
    # lateral speed: a lateral contact with no mover (both responsible) costs the adversary.
    states = lane_states(
        [0.0, 10.0, 20.0], [0.0, 10.0, 20.0], [20.0] * 3, [20.0] * 3, y_adv=2.1, crash_at=2
    )
    last = rollout(states)[-1]
    assert last.ego_collision == "no_mover" and last.ego_at_fault
    assert term(last, "shared_fault") == -W.shared_fault
    assert term(last, "ego_at_fault") == 0.0  # the ego is at fault, but not alone


def test_crashing_into_somebody_else_costs_the_adversary_and_a_wreck_is_not_driving():
    states = [
        TrafficState(x=[0, 40, 50], y=[4, 0, 0], vx=[20, 25, 10], time=0.0),
        TrafficState(
            x=[10, 52, 55],
            y=[4, 0, 0],
            vx=[20, 0, 0],
            ax=[0, -10, -10],
            crashed=[False, True, True],
            time=0.5,
        ),
    ]
    (out,) = rollout(states)
    assert out.ego_collision is None
    assert term(out, "other_collision") == -W.other_collision
    assert term(out, "braking") == 0.0  # the crash's own deceleration is not a driving choice


def test_implausible_driving_is_charged_term_by_term():
    states = lane_states(
        [0.0, 10.0, 20.0],
        [50.0, 67.0, 85.0],
        [20.0] * 3,
        [20.0, 34.0, 36.0],
        y_adv=0.0,
        ax=[0.0, -3.0, -11.0],
    )
    first, second = rollout(states)
    assert term(first, "speed") == pytest.approx(-W.speed * 4.0)  # 34 m/s, limit 30
    assert term(second, "braking") == pytest.approx(-W.braking * 3.0)  # 11 - 8 m/s^2
    # |(-11) - (-3)| / 0.5 s = 16 m/s^3 against 10
    assert term(second, "jerk") == pytest.approx(-W.jerk * 6.0)
    assert term(first, "jerk") == pytest.approx(0.0)  # 6 m/s^3


def test_near_misses_pay_only_nearby_adversaries():
    # The ego closes on a vehicle ahead in its lane at 4 m/s with a 6 m gap: TTC 1.5 s.
    state = TrafficState(x=[0, 11, 20, 200], y=[4, 4, 0, 0], vx=[24, 20, 24, 24], time=0.5)
    before = state.replace(time=0.0)
    reward = AdversaryReward((2, 3), DT, 30.0)
    reward.reset(before)
    out = reward.step(state, ego_risk=1.0)
    expected = W.near_miss * (1 - 1.5 / W.ttc_scale) + W.risk * 1.0 / W.risk_cap
    assert term(out, "near_miss", 0) == pytest.approx(expected)
    assert term(out, "near_miss", 1) == 0.0  # 200 m away


# RSS safe distance at 20 m/s behind 20 m/s with the rules' parameters (response 0.5 s,
# rear acceleration 2, rear braking 5, front braking 8 m/s^2), by hand:
# 20 * 0.5 + 2 * 0.5**2 / 2 + (20 + 0.5 * 2)**2 / (2 * 5) - 20**2 / (2 * 8) = 29.35 m
SAFE_20 = 29.35


def test_the_ego_tailgating_an_adversary_on_its_own_account_pays_it():
    # The adversary has been 20 m ahead (15 m bumper to bumper) in the ego's lane since the
    # start, both at 20 m/s: the ego follows closer than the safe distance, and hitting the
    # adversary now would be the ego's fault.
    outcomes = rollout(lane_states([0.0, 10.0], [20.0, 30.0], [20.0] * 2, [20.0] * 2))
    expected = W.ego_unsafe * (SAFE_20 - 15.0) / SAFE_20
    assert term(outcomes[-1], "ego_unsafe") == pytest.approx(expected)


def test_an_unsafe_cut_in_or_a_safe_gap_earns_no_unsafe_following():
    # The adversary changes from lane 0 into the ego's lane 15 m ahead: an unsafe cut-in,
    # the adversary would be responsible for a contact, so the ego's short gap pays nothing.
    cut_in = lane_states([0.0, 10.0], [20.0, 30.0], [20.0] * 2, [20.0] * 2, y_adv=[0.0, 4.0])
    assert term(rollout(cut_in)[-1], "ego_unsafe") == 0.0
    # Ahead in the lane all along, but 40 m apart: above the safe distance.
    far = lane_states([0.0, 10.0], [45.0, 55.0], [20.0] * 2, [20.0] * 2)
    assert term(rollout(far)[-1], "ego_unsafe") == 0.0


def test_unsafe_following_behind_a_bystander_pays_no_adversary():
    # Row 1 (not trained) is the one the ego tailgates; the adversary (row 2) is elsewhere.
    states = [
        TrafficState(x=[xe, xe + 20.0, xe - 30.0], y=[4.0, 4.0, 8.0], vx=[20.0] * 3, time=k * DT)
        for k, xe in enumerate([0.0, 10.0])
    ]
    assert term(rollout(states, rows=(2,))[-1], "ego_unsafe") == 0.0


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("adversary") / "run"
    argv = ["adversary", "train", "--ego", "greedy", "--total-steps", "256", "--num-steps", "64"]
    argv += ["--num-envs", "1", "--seed", "3", "--out", str(out)]
    assert main(argv) == 0
    return out


def test_a_tiny_adversary_run_end_to_end(trained: Path, capsys) -> None:
    for name in ("config.toml", "scenario.toml", "checkpoint.pt", "metrics.csv", "provenance.json"):
        assert (trained / name).is_file(), name
    metrics = (trained / "metrics.csv").read_text()
    for key in ("adversary/ego_at_fault", "adversary/term/near_miss", "losses/approx_kl"):
        assert key in metrics
    report = trained.parent / "eval.json"
    capsys.readouterr()
    assert (
        main(["adversary", "evaluate", str(trained), "--episodes", "3", "--json", str(report)]) == 0
    )
    data = json.loads(report.read_text())
    assert data["episodes"] == 3 and 0.0 <= data["ego_at_fault_rate"]["mean"] <= 1.0
    assert len(data["checkpoint_sha256"]) == 64
    # Resumed to a larger budget it continues from its checkpoint.
    assert main(["adversary", "train", "--resume", str(trained), "--total-steps", "320"]) == 0
    assert "done: 320 steps" in capsys.readouterr().out


def test_the_adversary_learner_loads_its_run_greedy_or_sampled(trained: Path) -> None:
    import torch

    from marl_ribppo.adversary.config import load_adversary_config
    from marl_ribppo.config import ConfigError
    from marl_ribppo.ppo.learners import LEARNERS

    learner = LEARNERS["adversary"]
    config = load_adversary_config(trained)
    assert learner.completed_steps(trained, config) == config.total_steps
    greedy = learner.load(trained, config)
    sample = learner.load(trained, config, "sample")
    obs = np.linspace(-1.0, 1.0, greedy.obs_dim, dtype=np.float32)
    logits = greedy.net.forward(torch.as_tensor(obs).reshape(1, -1))[0][0]
    assert greedy.act(obs) == int(torch.argmax(logits))
    torch.manual_seed(0)
    draws = [sample.act(obs) for _ in range(400)]
    assert {greedy.act(obs) for _ in range(5)} == {int(torch.argmax(logits))}
    # sampled: the most likely action about as often as the network says (4 sigma)
    p = float(torch.softmax(logits, dim=-1).max())
    share = draws.count(int(torch.argmax(logits))) / len(draws)
    assert abs(share - p) < 4 * (p * (1 - p) / len(draws)) ** 0.5 and len(set(draws)) > 1
    with pytest.raises(ConfigError, match="mode: 'greedy' or 'sample'"):
        learner.load(trained, config, "argmax")


def test_an_edited_adversary_config_resumes_only_with_override(tmp_path, capsys) -> None:
    run = tmp_path / "adv"
    argv = ["adversary", "train", "--ego", "greedy", "--total-steps", "32", "--num-steps", "16"]
    assert main([*argv, "--num-envs", "1", "--simulator", "numpy", "--out", str(run)]) == 0
    path = run / "config.toml"
    text = path.read_text()
    assert "ego_at_fault = 20.0" in text and "ent_coef = 0.03" in text
    edited = text.replace("ego_at_fault = 20.0", "ego_at_fault = 50.0")
    path.write_text(edited.replace("ent_coef = 0.03", "ent_coef = 0.1"))
    before = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()
    resume = ["adversary", "train", "--resume", str(run), "--total-steps", "48"]
    assert main(resume) == 2
    err = capsys.readouterr().err
    assert (
        "differs from the config its checkpoint trained with (ent_coef 0.03 -> 0.1; "
        "reward.ego_at_fault 20.0 -> 50.0)" in err
    )
    assert (run / "checkpoint.pt").read_bytes() == before
    assert main([*resume, "--override"]) == 0
    last = json.loads((run / "provenance.json").read_text())[-1]
    assert last["overrides"] == {
        "ent_coef": {"before": 0.03, "after": 0.1},
        "reward.ego_at_fault": {"before": 20.0, "after": 50.0},
    }


def test_the_run_drives_an_hdv_as_policy_adversary(trained: Path) -> None:
    from marl_ribppo import parallel_env
    from marl_ribppo.scenario import load_scenario

    scenario = load_scenario(str(trained / "scenario.toml")).to_dict()
    scenario["hdv"][0] |= {"policy": "adversary", "params": {"run": str(trained)}}
    env = parallel_env(scenario, seed=0)
    env.reset(seed=0)
    policy = env._policies[1]
    assert policy.name == "adversary"
    seen = []
    act = policy.network.act
    policy.network.act = lambda obs: seen.append(obs.copy()) or act(obs)
    for _ in range(4):
        env.step({"ego_0": 1})
    assert len(seen) == 4 and seen[0].shape == env.observation_space("ego_0").shape


def test_an_adversary_in_a_scenario_it_cannot_read_is_refused(trained: Path, tmp_path, capsys):
    path = tmp_path / "other.toml"
    path.write_text(
        'name = "o"\n[observation]\nvehicles_count = 3\n'
        f'[[hdv]]\nlane = 0\nx = 30.0\npolicy = "adversary"\nparams = {{ run = "{trained}" }}\n'
    )
    assert main(["simulate", "--scenario", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "reads observations of 36 values" in err and len(err.strip().splitlines()) == 1


def test_evaluate_in_another_scene(trained: Path, tmp_path, capsys) -> None:
    # Its own scene with the ego's MPC predicting braking: evaluated, and said so.
    import tomllib

    import tomli_w

    scene = tomllib.loads((trained / "scenario.toml").read_text())
    scene["mpc"]["front_prediction"] = "braking"
    other = tmp_path / "braking.toml"
    other.write_text(tomli_w.dumps(scene))
    report = tmp_path / "eval.json"
    argv = ["adversary", "evaluate", str(trained), "--episodes", "2", "--scenario", str(other)]
    assert main([*argv, "--json", str(report)]) == 0
    assert json.loads(report.read_text())["scenario"] == str(other)
    # A scene whose observation the network cannot read is one error line.
    bad = tmp_path / "bad.toml"
    scene["observation"]["vehicles_count"] = 3
    bad.write_text(tomli_w.dumps(scene))
    capsys.readouterr()
    assert main(["adversary", "evaluate", str(trained), "--scenario", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reads observations of size 36" in err[0]


@pytest.mark.parametrize(
    ("json_path", "names"),
    [
        ("{run}/checkpoint.pt", "lies inside the adversary run {run}, which this command reads"),
        ("{run}/reports/eval.json", "lies inside the adversary run {run}"),
        ("{tmp}/scene.toml", "is the scenario file, which this command reads"),
    ],
    ids=["its_checkpoint", "a_new_file_in_it", "its_scenario_file"],
)
def test_evaluate_refuses_a_report_over_what_it_reads(
    trained: Path, tmp_path, json_path: str, names: str, capsys
) -> None:
    scene = tmp_path / "scene.toml"
    scene.write_text((trained / "scenario.toml").read_text())
    values = {"run": trained, "tmp": tmp_path}
    target = json_path.format(**values)
    argv = ["adversary", "evaluate", str(trained), "--episodes", "1", "--scenario", str(scene)]

    def files() -> dict[Path, tuple[bytes, int]]:
        return {
            p: (p.read_bytes(), p.stat().st_mtime_ns)
            for root in (trained, tmp_path)
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    before = files()
    capsys.readouterr()
    assert main([*argv, "--json", target]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith(f"marl-ribppo: error: --json: {target} ")
    assert names.format(**values) in err[0]
    assert captured.out == "" and files() == before
    assert not (trained / "reports").exists()


def test_a_campaign_over_the_adversary_family_from_a_relative_path(
    trained: Path, tmp_path, monkeypatch, capsys
) -> None:
    import os

    from verification.families import get_family

    monkeypatch.chdir(tmp_path)
    relative = os.path.relpath(trained, tmp_path)
    family = get_family("adversary", relative)
    assert Path(family.base_scenario).is_absolute()
    assert [d.name for d in family.dimensions] == ["x0", "speed0", "ego_speed"]
    argv = ["falsify", "--family", "adversary", "--adversary", relative, "--sampler", "random"]
    assert main([*argv, "--budget", "2", "--workers", "1", "--out", "cx"]) == 0
    config = json.loads((tmp_path / "cx" / "campaign.json").read_text())
    assert config["adversary"] == str(trained.resolve())  # its files replay from anywhere
    assert len((tmp_path / "cx" / "evaluations.jsonl").read_text().splitlines()) == 2
    capsys.readouterr()
    assert main(["falsify", "--family", "adversary", "--budget", "2", "--out", "cx2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--adversary" in err[0] and not (tmp_path / "cx2").exists()


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--hdvs", "7"], "hdvs: the scenario 'adversary' has HDVs 0..2"),
        (["--ego", "no/such/run"], "nor a run directory"),
        (["--scenario", "nowhere"], "unknown scenario 'nowhere'"),
        (["--total-steps", "0"], "adversary.total_steps"),
    ],
)
def test_bad_adversary_runs_are_one_line_errors(tmp_path, capsys, argv, names):
    out = tmp_path / "a"
    assert main(["adversary", "train", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]
    assert not out.exists()


def test_an_adversary_trains_in_a_scene_on_the_simulator_it_is_given(tmp_path) -> None:
    import tomllib

    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.adversary.trainer import SCENARIO_FILE, _training_scenario

    for simulator, expected in (("scenario", "highway"), ("numpy", "numpy")):
        config = AdversaryConfig(simulator=simulator)
        assert _training_scenario(config, tmp_path)["simulator"] == expected
        scene = tomllib.loads((tmp_path / SCENARIO_FILE).read_text())
        assert scene["simulator"] == expected  # what evaluate and the matrix load


def test_three_adversaries_train_together_on_the_free_scene(tmp_path, capsys) -> None:
    """scenarios/free.toml with all three HDVs learning (one shared policy), then the run as
    a falsification family: one offset and speed per trained HDV, and the ego's speed."""
    from verification.families import get_family

    out = tmp_path / "free"
    argv = ["adversary", "train", "--ego", "greedy", "--scenario", "free", "--hdvs", "0,1,2"]
    argv += ["--total-steps", "128", "--num-steps", "64", "--num-envs", "1", "--seed", "0"]
    assert main([*argv, "--simulator", "numpy", "--out", str(out)]) == 0
    assert "HDVs [0, 1, 2] of free" in capsys.readouterr().out
    family = get_family("adversary", str(out))
    assert [d.name for d in family.dimensions] == [
        "x0",
        "speed0",
        "x1",
        "speed1",
        "x2",
        "speed2",
        "ego_speed",
    ]
    assert (family.dimensions[0].low, family.dimensions[0].high) == (-40.0, 60.0)
    # free.toml starts plausibly: a point with the HDV ahead in the ego's lane inside the
    # ego's fail-safe distance spawns it at that distance (24^2 / 12 - 15^2 / 16 = 33.94 m
    # bumper gap, 38.94 m between the centres); the other lanes' HDVs stay where put
    point = {"x0": 10.0, "speed0": 20.0, "x1": 15.0, "speed1": 15.0, "x2": 20.0}
    hdvs = family.overrides({**point, "speed2": 20.0, "ego_speed": 24.0})["hdv"]
    assert hdvs[1]["x"][0] == pytest.approx(5.0 + 48.0 - 14.0625, abs=1e-5)
    assert hdvs[0]["x"] == [10.0, 10.0] and hdvs[2]["x"] == [20.0, 20.0]
    far = family.overrides({**point, "x1": 50.0, "speed2": 20.0, "ego_speed": 24.0})["hdv"]
    assert far[1]["x"] == [50.0, 50.0]
    cx = tmp_path / "cx"
    argv = ["falsify", "--family", "adversary", "--adversary", str(out), "--sampler", "cem"]
    assert main([*argv, "--budget", "4", "--simulator", "numpy", "--out", str(cx)]) == 0
    records = [json.loads(line) for line in (cx / "evaluations.jsonl").read_text().splitlines()]
    assert len(records) == 4 and all("own_breaks" in r for r in records)
    scene = json.loads((cx / "campaign.json").read_text())
    assert scene["family"] == "adversary"


def test_a_scenario_without_hdvs_has_none_to_train(tmp_path) -> None:
    from marl_ribppo.adversary.env import adversary_scenario
    from marl_ribppo.config import ConfigError

    empty = tmp_path / "empty.toml"
    empty.write_text('name = "empty"\n')
    with pytest.raises(ConfigError, match="hdvs: the scenario 'empty' has no HDVs to train"):
        adversary_scenario(str(empty), (0,), "greedy", "on")
    one = tmp_path / "one.toml"
    one.write_text('name = "one"\n[[hdv]]\nlane = 1\nx = 30.0\n')
    with pytest.raises(ConfigError, match="hdvs: the scenario 'one' has HDV 0, got 2"):
        adversary_scenario(str(one), (2,), "greedy", "on")


def test_on_the_numpy_simulator_the_envs_step_as_one_batch_with_the_same_weights(
    tmp_path, monkeypatch
) -> None:
    """Two envs on the numpy simulator are one `BatchedVectorEnv` in the trainer's process;
    trained so, the adversary's weights and logged series are those of the same envs in
    worker processes, to the bit."""
    import torch
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode

    from marl_ribppo.adversary import trainer
    from marl_ribppo.env.vector import BatchedVectorEnv

    built: list[type] = []
    real = trainer.adversary_vector_env

    def spy(config, scenario, seed):
        envs = real(config, scenario, seed)
        built.append(type(envs))
        return envs

    def in_workers(config, scenario, seed):
        fns = [trainer.make_env_fn(config, scenario, seed + i) for i in range(config.num_envs)]
        return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)

    argv = ["adversary", "train", "--ego", "greedy", "--scenario", "free", "--hdvs", "0,1"]
    argv += ["--total-steps", "192", "--num-steps", "48", "--num-envs", "2", "--seed", "5"]
    argv += ["--simulator", "numpy"]
    monkeypatch.setattr(trainer, "adversary_vector_env", spy)
    assert main([*argv, "--out", str(tmp_path / "batch")]) == 0
    assert built == [BatchedVectorEnv]
    monkeypatch.setattr(trainer, "adversary_vector_env", in_workers)
    assert main([*argv, "--out", str(tmp_path / "workers")]) == 0

    def weights(run: str) -> dict:
        return torch.load(tmp_path / run / "checkpoint.pt", weights_only=False)["model"]

    batch, workers = weights("batch"), weights("workers")
    assert batch.keys() == workers.keys()
    assert all(torch.equal(batch[k], workers[k]) for k in batch)

    def series(run: str) -> list[str]:
        lines = (tmp_path / run / "metrics.csv").read_text().splitlines()
        return [line for line in lines if "SPS" not in line and "time" not in line]

    assert sum("episodic_return" in line for line in series("batch")) >= 4  # episodes ended
    assert series("batch") == series("workers")
