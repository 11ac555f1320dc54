"""``marl-ribppo train`` / ``evaluate`` end to end with tiny budgets, resume, bad input."""

import json
import signal
import subprocess
import sys
import tempfile
import time

import pytest
import torch

from marl_ribppo.cli import main
from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.checkpoint import load_checkpoint
from marl_ribppo.ppo.config import ALGOS
from marl_ribppo.ppo.evaluate import METRICS, MONITOR_METRICS

TINY = [
    "--total-steps",
    "24",
    "--num-steps",
    "12",
    "--num-envs",
    "1",
    "--max-cycles",
    "10",
    "--update-epochs",
    "1",
]


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_trains_and_evaluates(tmp_path, algo, capsys, monkeypatch):
    run = tmp_path / algo
    system_tmp = tmp_path / "system_tmp"
    system_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_tmp))
    assert (
        main(
            [
                "train",
                "--algo",
                algo,
                "--scenario",
                "normal",
                "--seed",
                "1",
                "--out",
                str(run),
                *TINY,
            ]
        )
        == 0
    )
    assert (run / "config.toml").is_file() and (run / "metrics.csv").is_file()
    assert list(system_tmp.glob("SB3-*")) == []  # SB3's own logger folder is not made
    assert (
        run / ("sb3_model.zip" if algo in ("dqn", "a2c", "ddpg", "sb3-ppo") else "checkpoint.pt")
    ).is_file()
    report_path = tmp_path / "eval.json"
    assert (
        main(["evaluate", str(run), "--episodes", "2", "--seed", "3", "--json", str(report_path)])
        == 0
    )
    report = json.loads(report_path.read_text())
    assert set(report) == {
        *METRICS,
        *MONITOR_METRICS,
        "own_breaks",
        "monitored_steps",
        "episodes",
        "algo",
        "scenario",
        "seed",
        "policy",
        "simulator",
    }
    assert report["monitored_steps"] >= 2 and 0 <= report["own_breaks"] <= report["monitored_steps"]
    assert report["simulator"] == "highway"
    assert (report["episodes"], report["algo"], report["scenario"], report["seed"]) == (
        2,
        algo,
        "normal",
        3,
    )
    for key in (*METRICS, *MONITOR_METRICS):
        m = report[key]
        assert set(m) == {"mean", "ci_low", "ci_high"}
        assert m["ci_low"] <= m["mean"] + 1e-9 <= m["ci_high"] + 2e-9
    if "-s" not in algo:
        assert report["shield_interventions"]["mean"] == 0.0
    out = capsys.readouterr().out
    assert "collision_rate" in out and "95% CI" in out


def test_metrics_are_namespaced_and_shield_runs_log_safety(tmp_path):
    run = tmp_path / "r"
    assert main(["train", "--algo", "ppo-s", "--out", str(run), *TINY]) == 0
    keys = {line.split(",")[1] for line in (run / "metrics.csv").read_text().splitlines()[1:]}
    assert {
        "charts/learning_rate",
        "charts/SPS",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/value_loss",
    } <= keys
    config = (run / "config.toml").read_text()
    assert 'algo = "ppo-s"' in config and "total_steps = 24" in config


def test_budget_below_one_rollout_runs_one_shortened_update(tmp_path):
    run = tmp_path / "r"
    assert (
        main(
            [
                "train",
                "--algo",
                "ppo",
                "--out",
                str(run),
                "--total-steps",
                "5",
                "--num-envs",
                "1",
                "--update-epochs",
                "1",
            ]
        )
        == 0
    )
    data = load_checkpoint(run / "checkpoint.pt")
    assert data["global_step"] == 5 and data["update"] == 1


def test_same_seed_gives_identical_parameters_after_two_updates(tmp_path):
    args = [
        "--algo",
        "rppo",
        "--total-steps",
        "16",
        "--num-steps",
        "8",
        "--num-envs",
        "1",
        "--seed",
        "7",
        "--update-epochs",
        "2",
    ]
    for name in ("a", "b"):
        assert main(["train", *args, "--out", str(tmp_path / name)]) == 0
    a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert a["update"] == b["update"] == 2
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    main(["train", *args[:-4], "--seed", "8", "--update-epochs", "2", "--out", str(tmp_path / "c")])
    c = load_checkpoint(tmp_path / "c" / "checkpoint.pt")
    assert any(not torch.equal(a["model"][k], c["model"][k]) for k in a["model"])


def test_resume_continues_steps_and_optimizer_state(tmp_path):
    run = tmp_path / "r"
    base = [
        "--algo",
        "ppo",
        "--num-steps",
        "8",
        "--num-envs",
        "1",
        "--num-minibatches",
        "2",
        "--update-epochs",
        "1",
    ]
    assert (
        main(["train", *base, "--total-steps", "16", "--checkpoint-every", "1", "--out", str(run)])
        == 0
    )
    first = load_checkpoint(run / "checkpoint.pt")
    adam_steps = first["optimizer"]["state"][0]["step"].item()
    assert (first["global_step"], first["update"], adam_steps) == (16, 2, 4)
    rows_before = len((run / "metrics.csv").read_text().splitlines())
    assert main(["train", "--resume", str(run), "--total-steps", "32"]) == 0
    second = load_checkpoint(run / "checkpoint.pt")
    assert (second["global_step"], second["update"]) == (32, 4)
    assert second["optimizer"]["state"][0]["step"].item() == 8
    assert (
        len((run / "metrics.csv").read_text().splitlines()) > rows_before
    )  # appended, not rewritten
    assert "total_steps = 32" in (run / "config.toml").read_text()


def test_a_run_killed_before_or_while_writing_its_metrics_trains_on_and_plots(tmp_path, capsys):
    run = tmp_path / "r"
    run.mkdir()
    (run / "metrics.csv").write_text("")  # what a kill before the first flush leaves
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    metrics = run / "metrics.csv"
    lines = metrics.read_text().splitlines()
    assert lines[0] == "step,key,value" and len(lines) > 1
    # Killed while writing a row: the resume drops the half row and appends whole ones.
    metrics.write_bytes(metrics.read_bytes() + b"24,charts/episodic_re")
    assert main(["train", "--resume", str(run), "--total-steps", "36"]) == 0
    lines = metrics.read_text().splitlines()
    assert lines.count("step,key,value") == 1 and lines[0] == "step,key,value"
    assert all(len(line.split(",")) == 3 for line in lines), lines
    assert "charts/episodic_re" not in {line.split(",")[1] for line in lines}
    png = tmp_path / "curves.png"
    capsys.readouterr()
    assert main(["plot", "curves", str(run), "--out", str(png)]) == 0
    assert png.stat().st_size > 0 and capsys.readouterr().err == ""


def test_resume_refuses_a_changed_config_and_training_refuses_to_overwrite(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    before = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--algo", "rppo"]) == 2
    assert "these settings differ from it: algo" in capsys.readouterr().err
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 2
    assert "already holds a trained run" in capsys.readouterr().err
    assert (run / "checkpoint.pt").read_bytes() == before


def test_corrupt_missing_and_mismatched_checkpoints_are_clear_errors(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "nope"), "--episodes", "1"]) == 2
    assert "not a run directory" in capsys.readouterr().err
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert main(["evaluate", str(run), "--episodes", "1"]) == 2
    assert "corrupt or unreadable checkpoint" in capsys.readouterr().err
    torch.save({"format_version": 1}, run / "checkpoint.pt")
    assert main(["evaluate", str(run), "--episodes", "1"]) == 2
    assert "not a marl-ribppo checkpoint (missing algo" in capsys.readouterr().err
    (run / "config.toml").write_text((run / "config.toml").read_text().replace('"ppo"', '"ppo-s"'))
    other = tmp_path / "o"
    main(["train", "--algo", "ppo", "--out", str(other), *TINY])
    (run / "checkpoint.pt").write_bytes((other / "checkpoint.pt").read_bytes())
    assert main(["evaluate", str(run), "--episodes", "1"]) == 2
    assert "checkpoint is for algo 'ppo', the run is 'ppo-s'" in capsys.readouterr().err


def test_bad_train_flags(tmp_path, capsys):
    assert main(["train", "--algo", "ppo", "--total-steps", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--total-steps (train.total_steps): must be >= 1" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("learning_rat = 0.1\n")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "y")]) == 2
    assert "did you mean 'learning_rate'" in capsys.readouterr().err


def test_config_file_values_and_flags_win(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        'algo = "bppo"\nnum_steps = 6\ntotal_steps = 12\nnum_envs = 1\nupdate_epochs = 1\n'
    )
    run = tmp_path / "r"
    assert main(["train", "--config", str(cfg), "--total-steps", "6", "--out", str(run)]) == 0
    saved = (run / "config.toml").read_text()
    assert 'algo = "bppo"' in saved and "num_steps = 6" in saved and "total_steps = 6" in saved


def test_worker_processes_and_ctrl_c_saves_a_resumable_checkpoint(tmp_path):
    run = tmp_path / "r"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "marl_ribppo.cli",
            "train",
            "--algo",
            "ppo",
            "--out",
            str(run),
            "--total-steps",
            "100000",
            "--num-steps",
            "8",
            "--num-envs",
            "2",
            "--update-epochs",
            "1",
            "--checkpoint-every",
            "1000",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # SIGINT may be ignored in this process (a suite started from a background job);
        # an ignored disposition is inherited, so give the child the default one.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        metrics = run / "metrics.csv"
        # Wait for the first whole update (however long a loaded machine takes), or for the
        # child to exit on its own, which is a failure.
        while not (metrics.exists() and "losses/approx_kl" in metrics.read_text()):
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "checkpoint saved" in out and "--resume" in out
    data = load_checkpoint(run / "checkpoint.pt")
    assert (
        data["global_step"] >= 16 and data["global_step"] % 16 == 0
    )  # whole updates of 2 envs x 8 steps


@pytest.mark.parametrize("algo", ["rppo", "dqn"])
def test_a_trained_run_drives_an_hdv_from_its_own_seat(tmp_path, algo):
    from marl_ribppo import parallel_env
    from marl_ribppo.ppo.policy import ViewpointDriver

    run = tmp_path / algo
    assert main(["train", "--algo", algo, "--out", str(run), *TINY]) == 0
    hdv = {"lane": 0, "x": 20.0, "speed": 22.0, "policy": "learned", "params": {"run": str(run)}}
    env = parallel_env("normal", hdv=[hdv], max_cycles=6)
    env.reset(seed=0)
    driver = env._policies[1].driver
    applied: list[int] = []
    act = driver.act
    driver.act = lambda state, row: applied.append(act(state, row)) or applied[-1]
    reference = ViewpointDriver(run)  # a second copy fed the same states from outside
    reference.reset(1)
    expected = []
    for _ in range(6):
        expected.append(reference.act(env.traffic_state(), 1))
        env.step({"ego_0": 1})
    assert applied == expected and len(applied) == 6
    assert env._backend.vehicles[1].mode == "track"  # driven by meta-actions, not IDM
    with pytest.raises(ConfigError, match="params.run: run directory .* not found"):
        parallel_env("normal", hdv=[{**hdv, "params": {"run": str(tmp_path / "missing")}}])


def test_bench_train_runs(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "marl_ribppo.cli",
            "bench",
            "train",
            "--steps",
            "8",
            "--json",
            str(tmp_path / "b.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    table = json.loads((tmp_path / "b.json").read_text())
    rows = {f"{a}@{s}" for a in ("ribppo-s", "ppo") for s in ("highway", "numpy_batched")}
    others = {"sb3_ppo_cnn@highway", "sb3_ppo_cnn@numpy", "ribppo-s@default"}
    assert set(table["steps_per_s"]) == rows | others
    assert table["ratios"]["sb3_ppo_cnn@highway"] == 1.0
    assert table["observation"] == [12, 64, 90]  # ppo's image: 4 frames x 3 channels, res_y 0.25
    assert out.stdout.count("Stable-Baselines3 PPO, CnnPolicy") == 2
    assert "numpy, 8 envs batched" in out.stdout
    # the default run's row: its rate and projection, no ratio to SB3's differently shaped run
    default = next(line for line in out.stdout.splitlines() if "default settings" in line)
    assert "numpy, 2 envs batched" in default and " - " in default
    # each row's 50,000-step wall time, projected from its own rate
    for key, rate in table["steps_per_s"].items():
        assert table["projected_seconds"][key] == pytest.approx(50_000 / rate)
    assert "50k steps" in out.stdout and " min" in out.stdout


def test_main_job_trains_evaluates_and_writes_the_report(tmp_path):
    run = tmp_path / "main"
    assert main(["run", "--total-steps", "16", "--episodes", "2", "--out", str(run)]) == 0
    report = (run / "report.md").read_text()
    assert report.startswith("# ribppo-s on normal")
    assert "| collision_rate |" in report and "![training curves](curves.png)" in report
    assert (run / "curves.png").stat().st_size > 1000
    assert json.loads((run / "eval.json").read_text())["algo"] == "ribppo-s"
    # a second call resumes the run instead of refusing or overwriting it
    assert main(["run", "--total-steps", "24", "--episodes", "1", "--out", str(run)]) == 0
    assert load_checkpoint(run / "checkpoint.pt")["global_step"] >= 24


def test_train_and_evaluate_on_the_numpy_simulator(tmp_path, capsys):
    from marl_ribppo.ppo.config import load_run_config

    run = tmp_path / "numpy"
    assert main(["train", "--algo", "ppo", "--simulator", "numpy", "--out", str(run), *TINY]) == 0
    config = load_run_config(run)
    assert config.simulator == "numpy" and config.env_overrides()["simulator"] == "numpy"
    reports = {}
    for flags in ([], ["--simulator", "highway"]):  # as trained (numpy), then highway-env
        path = tmp_path / f"eval{len(flags)}.json"
        assert main(["evaluate", str(run), "--episodes", "2", *flags, "--json", str(path)]) == 0
        reports[len(flags)] = json.loads(path.read_text())
    assert (reports[0].pop("simulator"), reports[2].pop("simulator")) == ("numpy", "highway")
    assert reports[0] == reports[2]  # the same episodes on either simulator
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--simulator", "highway"]) == 2
    assert "these settings differ from it: simulator" in capsys.readouterr().err


def test_greedy_episodes_on_numpy_are_evaluated_as_batches_with_the_one_by_one_records(
    tmp_path, monkeypatch
):
    """`evaluate` on the numpy simulator runs its greedy episodes as the scenes of one
    batch (here 4 at a time: batches of 4 and 2), with the report the episodes give one by
    one on their own env (`TorchPolicy.act_batch` removed forces that path)."""
    import marl_ribppo.env.vector as vector
    import marl_ribppo.ppo.evaluate as evaluate_module
    from marl_ribppo.ppo.policy import TorchPolicy

    run = tmp_path / "ribppo"
    flags = ["--algo", "ribppo-s", "--simulator", "numpy", "--out", str(run), *TINY]
    assert main(["train", *flags]) == 0
    sizes: list[int] = []
    batch_for = vector.batch_for
    monkeypatch.setattr(
        vector, "batch_for", lambda config, n: (sizes.append(n), batch_for(config, n))[1]
    )
    monkeypatch.setattr(evaluate_module, "BATCH", 4)
    batched = evaluate_module.evaluate(run, 6, seed=3)
    assert sizes == [4, 2]
    monkeypatch.delattr(TorchPolicy, "act_batch")
    alone = evaluate_module.evaluate(run, 6, seed=3)
    assert sizes == [4, 2]  # no batch the second time
    assert batched == alone and batched["episodes"] == 6


@pytest.fixture
def caller_threads():
    """Give the test process its torch thread count back, whatever the test does."""
    caller = torch.get_num_threads()
    yield caller
    torch.set_num_threads(caller)


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_training_and_evaluation_use_the_runs_torch_threads(
    tmp_path, monkeypatch, caller_threads, algo
):
    """One intra-op thread (the default `torch_threads`) in training, the baselines' too,
    and in evaluation, whatever the caller had; evaluation gives the caller's count back."""
    import marl_ribppo.ppo.policy as policy_module
    from marl_ribppo.ppo.evaluate import evaluate

    run = tmp_path / algo
    torch.set_num_threads(2)
    assert main(["train", "--algo", algo, "--out", str(run), *TINY]) == 0
    assert torch.get_num_threads() == 1
    seen: list[int] = []
    load = policy_module.load_policy

    def recording(*args, **kwargs):
        driver = load(*args, **kwargs)
        act = driver.act
        driver.act = lambda obs, info: (seen.append(torch.get_num_threads()), act(obs, info))[1]
        return driver

    monkeypatch.setattr(policy_module, "load_policy", recording)
    torch.set_num_threads(2)
    evaluate(run, 1, seed=5)
    assert seen and set(seen) == {1}
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("algo", ["ppo-s", "a2c"])
def test_sampled_evaluation_is_seeded_per_episode_and_draws_from_the_policy(tmp_path, algo):
    """--policy sample: same seed, same report; its actions are draws, not the argmax."""
    from marl_ribppo.ppo.config import load_run_config
    from marl_ribppo.ppo.evaluate import evaluate
    from marl_ribppo.ppo.policy import load_policy

    run = tmp_path / algo
    assert main(["train", "--algo", algo, "--out", str(run), *TINY]) == 0
    first = evaluate(run, 2, seed=5, policy="sample")
    again = evaluate(run, 2, seed=5, policy="sample")
    assert first == again and first["policy"] == "sample"
    assert evaluate(run, 1, seed=5)["policy"] == "greedy"
    # a near-uniform tiny policy: 40 sampled actions on one observation are not all the
    # argmax, the greedy ones all are, and reseeding repeats the draws
    import numpy as np

    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.ppo.evaluate import eval_overrides

    config = load_run_config(run)
    env = gym_env("normal", **eval_overrides(config, None))
    obs, info = env.reset(seed=0)
    for _ in range(20):  # a state where the shield's mask allows several actions
        if info.get("action_mask") is None or int(np.sum(info["action_mask"])) >= 3:
            break
        obs, *_, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
    sampler, greedy = load_policy(run, config, "sample"), load_policy(run, config)
    sampler.reset(11)
    draws = [sampler.act(obs, info) for _ in range(40)]
    sampler.reset(11)
    assert [sampler.act(obs, info) for _ in range(40)] == draws
    best = greedy.act(obs, info)
    assert all(greedy.act(obs, info) == best for _ in range(5))
    assert len(set(map(int, draws))) > 1
    mask = info.get("action_mask")
    if mask is not None:
        assert all(mask[int(a)] for a in draws)
    env.close()
    with pytest.raises(ValueError, match="policy mode must be one of greedy, sample"):
        load_policy(run, config, "softmax")


def test_evaluate_cli_takes_the_policy_flag(tmp_path, capsys):
    run = tmp_path / "ppo"
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    out = tmp_path / "eval.json"
    argv = ["evaluate", str(run), "--episodes", "1", "--policy", "sample", "--json", str(out)]
    assert main(argv) == 0
    assert json.loads(out.read_text())["policy"] == "sample"
    assert ", policy sample" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["evaluate", str(run), "--policy", "softmax"])
    assert "invalid choice: 'softmax'" in capsys.readouterr().err


def test_a_hand_edited_config_is_not_resumed_silently(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    path = run / "config.toml"
    text = path.read_text()
    path.write_text(text.replace("learning_rate = 0.00025", "learning_rate = 0.1"))
    before = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--total-steps", "36"]) == 2
    err = capsys.readouterr().err
    assert (
        "differs from the config its checkpoint trained with (learning_rate 0.00025 -> 0.1)" in err
    )
    assert (run / "checkpoint.pt").read_bytes() == before
    path.write_text(text)  # restored: it resumes
    assert main(["train", "--resume", str(run), "--total-steps", "36"]) == 0


def test_a_resume_with_override_applies_the_edit_and_records_it(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", "--algo", "ppo", "--out", str(run), *TINY]) == 0
    path = run / "config.toml"
    path.write_text(path.read_text().replace("learning_rate = 0.00025", "learning_rate = 0.1"))
    # a flag outside the resumable settings is refused without --override, too
    assert main(["train", "--resume", str(run), "--total-steps", "36", "--ent-coef", "0.5"]) == 2
    assert (
        "ent_coef (only total_steps, checkpoint_every, torch_threads may change, unless "
        "--override is given)" in capsys.readouterr().err
    )
    argv = ["train", "--resume", str(run), "--total-steps", "36", "--ent-coef", "0.5"]
    assert main([*argv, "--override"]) == 0
    last = json.loads((run / "provenance.json").read_text())[-1]
    assert last["overrides"] == {
        "ent_coef": {"before": 0.01, "after": 0.5},
        "learning_rate": {"before": 0.00025, "after": 0.1},
    }
    saved = torch.load(run / "checkpoint.pt", weights_only=False)["config"]
    assert saved["learning_rate"] == 0.1 and saved["ent_coef"] == 0.5
    # the checkpoint now trained with them: a plain resume needs no --override
    assert main(["train", "--resume", str(run), "--total-steps", "48"]) == 0
    assert "overrides" not in json.loads((run / "provenance.json").read_text())[-1]
    capsys.readouterr()
    assert main(["train", "--algo", "ppo", "--out", str(tmp_path / "n"), "--override"]) == 2
    assert "--override applies to --resume DIR only" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()


def test_a_run_that_stopped_before_its_first_checkpoint_starts_again_though_it_logged(tmp_path):
    """Killed (or failed) before its first checkpoint, a run may have flushed rows: they are
    no sign of a removed checkpoint until they reach the step the first one is written at."""
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.logging import MetricsLogger
    from marl_ribppo.ppo.runs import _before_first_checkpoint, first_checkpoint_step

    config = TrainConfig(algo="ppo", num_envs=2, num_steps=8, checkpoint_every=3)
    assert first_checkpoint_step(config) == 48  # 3 updates of 2 x 8 steps
    assert first_checkpoint_step(TrainConfig(algo="ppo", total_steps=20)) == 20
    run = tmp_path / "r"
    run.mkdir()
    from marl_ribppo.ppo.config import RUN_FORMAT, dump_toml

    (run / "config.toml").write_text(dump_toml(RUN_FORMAT.stamp(config.to_dict())))
    logger = MetricsLogger(run)
    logger.log_many(32, {"charts/SPS": 1.0})
    logger.close()
    assert _before_first_checkpoint(run, config)  # step 32 < 48: from step 0
    logger = MetricsLogger(run)
    logger.log_many(48, {"charts/SPS": 1.0})
    logger.close()
    with pytest.raises(ConfigError, match="past the first checkpoint \\(step 48\\)"):
        _before_first_checkpoint(run, config)


def test_an_sb3_run_refuses_overrides_its_model_file_would_not_apply(tmp_path, capsys):
    run = tmp_path / "a2c"
    argv = ["train", "--algo", "a2c", "--total-steps", "16", "--simulator", "numpy"]
    assert main([*argv, "--num-envs", "1", "--out", str(run)]) == 0
    capsys.readouterr()
    again = ["train", "--resume", str(run), "--total-steps", "32", "--learning-rate", "0.1"]
    assert main([*again, "--override"]) == 2
    assert (
        "--override: a2c resumes with the settings its model file holds, so learning_rate "
        "cannot change" in capsys.readouterr().err
    )
    assert main(["train", "--resume", str(run), "--total-steps", "32"]) == 0


def test_an_interrupt_before_the_first_checkpoint_leaves_a_run_that_resumes(
    tmp_path, monkeypatch, capsys
):
    """Ctrl-C while the environments start (before any network exists): exit 130, the
    run's config.toml kept, and --resume trains it from step 0 with that config."""
    import marl_ribppo.ppo.trainer as trainer

    run = tmp_path / "r"
    tiny = ["--total-steps", "24", "--num-steps", "12", "--num-envs", "1", "--max-cycles", "8"]
    real = trainer.make_vector_env

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "make_vector_env", interrupted)
    argv = ["train", "--algo", "ppo", "--simulator", "numpy", "--out", str(run)]
    assert main([*argv, *tiny, "--seed", "4"]) == 130
    assert (run / "config.toml").is_file() and not (run / "checkpoint.pt").exists()
    monkeypatch.setattr(trainer, "make_vector_env", real)
    capsys.readouterr()
    assert main(["train", "--resume", str(run)]) == 0
    out = capsys.readouterr().out
    assert "no checkpoint yet (interrupted before the first); from step 0" in out
    data = torch.load(run / "checkpoint.pt", weights_only=False)
    assert data["global_step"] == 24
    assert "seed = 4" in (run / "config.toml").read_text()  # the saved config trained
