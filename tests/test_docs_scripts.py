"""The scripts docs/ quotes run, and print what the docs say they print."""

from __future__ import annotations

import itertools
import math
import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_fixed_policies_prints_one_line_per_policy(monkeypatch, capsys) -> None:
    script = ROOT / "docs" / "adversarial" / "fixed_policies.py"
    monkeypatch.setattr(sys, "argv", [str(script), "adversary", "greedy", "1"])
    runpy.run_path(str(script), run_name="__main__")
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0:2] for line in lines] == [
        *(["always", str(a)] for a in range(5)),
        ["random", "episodes"],
    ]
    for a, line in enumerate(lines[:5]):
        # A held action is the only one taken; the 20 s scene at 2 Hz is 40 steps unless
        # the episode ends early.
        taken = line.split("actions ")[1]
        assert taken.startswith(f"{{{a}: ") and taken.count(":") == 1
        assert "ego_at_fault" in line and "adversary_crashed" in line


def test_fixed_policies_print_one_line_each_and_the_reward_override_counts(capsys) -> None:
    script = ROOT / "docs" / "study" / "fixed_policies.py"
    module = runpy.run_path(str(script), run_name="script")
    plain = module["main"](1)
    lines = capsys.readouterr().out.strip().splitlines()
    assert [o.policy for o in plain] == ["faster", "idle", "slower", "greedy"]
    assert lines == [o.line() for o in plain]
    for o in plain:
        assert o.collisions in (0, 1) and 0.0 <= o.mean_speed <= 40.0 and o.speed_var >= 0.0
    # SLOWER crawls: the slowest of them, and it never collides on this episode
    assert plain[2].mean_speed == min(o.mean_speed for o in plain) and plain[2].collisions == 0
    assert plain[1].lane_changes_per_km == 0.0  # IDLE keeps its lane
    # always FASTER winds the target up and crashes into its leader when FASTER steps from
    # the target (docs/study.md, "Why RIBPPO-S collided"); stepping from the speed, it doesn't
    (from_speed,) = module["main"](1, speed_step_from="speed", policies=["faster"])
    assert (plain[0].collisions, from_speed.collisions) == (1, 0)
    # a larger collision penalty lowers exactly the returns of the colliding policies
    harsher = module["main"](1, {"collision": 100.0})
    for a, b in zip(plain, harsher, strict=True):
        assert (a.collisions, a.mean_speed) == (b.collisions, b.mean_speed)
        if a.collisions:
            assert b.ret < a.ret - 50.0
        else:
            assert b.ret == a.ret
    # Always SLOWER brakes at every step. Stepping from the target, the target after k steps
    # is v_0 - 2k and runs ahead of a speed that lags it; stepping from the speed it is only
    # v_k - 2: the first asks for more braking at every step, and ends slower.
    from_target = module["speed_trace"]("slower", 8, "target")
    from_speed_trace = module["speed_trace"]("slower", 8, "speed")
    assert from_target[0] == from_speed_trace[0] and len(from_target) == 9
    for trace in (from_target, from_speed_trace):
        assert all(b < a for a, b in itertools.pairwise(trace))
    assert from_target[-1] < from_speed_trace[-1] - 2.0
    assert module["parse_reward"](["speed_range=20,30", "collision=3"]) == {
        "speed_range": [20.0, 30.0],
        "collision": 3.0,
    }


def test_the_per_family_benchmark_writes_its_tables_and_reads_them_back(tmp_path, capsys) -> None:
    script = ROOT / "docs" / "verification" / "bench_families.py"
    module = runpy.run_path(str(script), run_name="script")
    argv = [
        "--families",
        "brake_check",
        "--margins",
        "clearance,sloped",
        "--samplers",
        "random,sobol",
        "--seeds",
        "1",
        "--budget",
        "3",
        "--out",
        str(tmp_path),
    ]
    assert module["main"](argv) == 0
    first = capsys.readouterr().out
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == [f"no_collision_off_{m}_brake_check.json" for m in ("clearance", "sloped")]
    assert first.count("== margin") == 2 and "random" in first and "sobol" in first
    assert module["main"](argv) == 0  # read back, not measured again
    assert capsys.readouterr().out == first


class _Constant:
    """A driver for `docs/study/collisions.py` that sends the same action every step."""

    def __init__(self, action: object) -> None:
        self.action = action

    def reset(self, seed: int) -> None:
        pass

    def act(self, obs: object, info: object) -> object:
        return self.action


def test_collisions_describes_each_crash_of_a_driver_that_never_brakes(capsys, tmp_path) -> None:
    import dataclasses

    import tomli_w

    from marl_ribppo.scenario import load_scenario
    from marl_ribppo.study.spec import Run, load_spec

    script = ROOT / "docs" / "study" / "collisions.py"
    module = runpy.run_path(str(script), run_name="script")

    faster = _Constant(3)  # FASTER: nothing but the MPC's speed tracking controls the speed
    config = load_spec("paper").train_config(Run("normal", "ribppo-s", 0))
    # The stack the study trained with: the headway lane keeping (the invariant rule, the
    # default since, turns FASTER into SLOWER early enough that this driver never crashes).
    scene = load_scenario("normal", shield={"params": {"lane_keeping": "headway"}}).to_dict()
    path = tmp_path / "normal.toml"
    path.write_text(tomli_w.dumps(scene), encoding="utf-8")
    config = dataclasses.replace(config, scenario=str(path))
    crashes = module["main"](None, 2, 10000, 5.0, faster, config)
    lines = capsys.readouterr().out.strip().splitlines()
    # Episode 0 reaches its time limit; episode 1 runs into its leader.
    assert [c.episode for c in crashes] == [1]
    (crash,) = crashes
    assert lines == [crash.line(), lines[-1]]
    assert lines[-1].startswith("1 collisions in 2 episodes (rear_end 1); 1 with the ego at fault")
    assert (crash.kind, crash.rule, crash.ego_at_fault) == ("rear_end", "rear_end", True)
    assert crash.actions == "F" * 10  # 5 s at 2 Hz
    # FASTER raises the target by 2 m/s a step, faster than the ego can follow; once the gap
    # ahead is short, the shield's lane-keeping check turns each FASTER into SLOWER, and the
    # target, wound up above the speed, comes down 2 m/s a step: too late
    faster, slower = crash.executed.rstrip("S"), crash.executed[len(crash.executed.rstrip("S")) :]
    assert faster == "F" * len(faster) and len(slower) >= 4 and crash.braking()
    assert lines[0].endswith(f"actions {crash.actions} (after the shield {crash.executed})")
    assert lines[-1].endswith("1 after SLOWER at each of the last 4 steps")
    assert crash.peak_target > crash.peak_speed >= crash.ego_speed > crash.partner_speed
    assert crash.peak_target <= 40.0 and crash.gap_before > 0.0


def test_collisions_counts_a_continuous_ego_that_steers_off_the_road(capsys) -> None:
    import numpy as np

    from marl_ribppo.study.spec import Run, load_spec

    module = runpy.run_path(str(ROOT / "docs" / "study" / "collisions.py"), run_name="script")

    steer_right = _Constant(np.array([0.0, 1.0], dtype=np.float32))  # no throttle, full right
    config = load_spec("paper").train_config(Run("normal", "ddpg", 0))
    crashes = module["main"](None, 1, 10000, 5.0, steer_right, config)
    lines = capsys.readouterr().out.strip().splitlines()
    (crash,) = crashes
    assert (crash.kind, crash.rule, crash.ego_at_fault) == ("off_road", "off_road", True)
    assert math.isnan(crash.partner_speed) and "no partner" in lines[0]
    assert crash.actions == crash.executed == "" and "actions" not in lines[0]
    # At about 20 m/s and a quarter-turn of steering the ego crosses the lanes in seconds.
    assert 0.0 < crash.time < 5.0
    assert lines[-1].startswith("1 collisions in 1 episodes (off_road 1); 1 with the ego at fault")


def test_collisions_action_noise_is_the_training_noise_replayed(capsys) -> None:
    import numpy as np
    import pytest

    from marl_ribppo.study.spec import Run, load_spec

    module = runpy.run_path(str(ROOT / "docs" / "study" / "collisions.py"), run_name="script")

    straight = _Constant(np.zeros(2, dtype=np.float32))  # hold speed and heading

    ddpg = load_spec("paper").train_config(Run("normal", "ddpg", 0))
    (plain,) = module["main"](None, 1, 10000, 5.0, straight, ddpg)
    assert plain.kind == "rear_end"  # straight on in its lane until it reaches its leader
    # DDPG's exploration noise alone (standard deviation 0.2 on actions in [-1, 1], drawn
    # each step) drives it off the road within seconds; the same seed draws the same noise.
    noisy = [module["main"](None, 1, 10000, 5.0, straight, ddpg, 0.2) for _ in range(2)]
    assert noisy[0] == noisy[1] and noisy[0][0].kind == "off_road"
    assert noisy[0][0].time < plain.time
    capsys.readouterr()
    with pytest.raises(SystemExit, match="--action-noise must be a finite number >= 0"):
        module["main"](None, 1, 10000, 5.0, straight, ddpg, -0.1)
    meta = load_spec("paper").train_config(Run("normal", "ribppo-s", 0))
    with pytest.raises(SystemExit, match="needs a continuous ego"):
        module["main"](None, 1, 10000, 5.0, straight, meta, 0.2)


def _leaves(tree: object, path: str = "") -> dict[str, object]:
    """A JSON value as {path: scalar}."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _leaves(sub, f"{path}/{key}").items()}
    if isinstance(tree, list):
        return {k: v for i, sub in enumerate(tree) for k, v in _leaves(sub, f"{path}/{i}").items()}
    return {path: tree}


def test_the_results_page_is_what_the_committed_study_gives(tmp_path) -> None:
    import gzip
    import json
    import shutil

    import pytest

    from marl_ribppo.cli import main

    studies = {
        "paper": "paper",
        "ribppo_front_gap_on": str(ROOT / "docs" / "study" / "ribppo_front_gap_on.toml"),
    }
    for folder, spec in studies.items():
        committed = ROOT / "docs" / "study" / folder
        # The committed aggregate is what --report-only makes of the committed runs.
        study = tmp_path / folder
        shutil.copytree(committed / "runs", study / "runs")
        shutil.copy(committed / "study.json", study)
        for packed in study.rglob("metrics.csv.gz"):
            packed.with_suffix("").write_bytes(gzip.decompress(packed.read_bytes()))
            packed.unlink()
        assert main(["experiment", spec, "--out", str(study), "--report-only"]) == 0
        assert (study / "results.md").read_text() == (committed / "results.md").read_text()
        # the same numbers to rounding (another machine's numpy may sum in another order)
        remade = _leaves(json.loads((study / "results.json").read_text()))
        kept = _leaves(json.loads((committed / "results.json").read_text()))
        assert remade.keys() == kept.keys()
        for key, value in kept.items():
            if isinstance(value, float):
                assert remade[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
            else:
                assert remade[key] == value, key
    committed = ROOT / "docs" / "study" / "paper"
    assert json.loads((ROOT / "docs" / "results.json").read_text()) == json.loads(
        (committed / "results.json").read_text()
    )
    # docs/results.md's generated blocks are those of the committed study.
    script = runpy.run_path(str(ROOT / "docs" / "study" / "results_page.py"), run_name="page")
    assert script["main"](["--check"]) == 0


def test_the_results_page_fills_its_blocks_and_names_a_missing_one() -> None:
    import pytest

    script = runpy.run_path(str(ROOT / "docs" / "study" / "results_page.py"), run_name="page")
    assert script["_seeds"]([0, 1, 2, 4]) == "0-2 and 4"
    assert script["_seeds"]([3, 1]) == "1 and 3"
    assert script["_seeds"]([0, 1]) == "0, 1"
    page = "a <!-- begin x -->\nold\n<!-- end x --> b\n<!-- begin y -->\n<!-- end y -->\n"
    new = script["fill"](page, {"x": "new", "y": "why"})
    assert (
        new == "a <!-- begin x -->\nnew\n<!-- end x --> b\n<!-- begin y -->\nwhy\n<!-- end y -->\n"
    )
    with pytest.raises(SystemExit, match="no block z"):
        script["fill"](page, {"x": "1", "z": "2"})


def test_the_free_tables_recount_what_the_campaign_recorded(tmp_path, capsys) -> None:
    """free_tables.py on a tiny `free` campaign: re-run with the code that recorded it, every
    evaluation replays and the recounted own breaks equal the recorded ones; an ``--out``
    that is a directory or one of the campaign's files, or a missing directory, is one line
    and exit 2 before any work."""
    import json

    from marl_ribppo.cli import main

    campaign = tmp_path / "uniform_greedy"
    argv = ["falsify", "--family", "free", "--sampler", "random", "--budget", "12"]
    argv += ["--simulator", "numpy", "--max-counterexamples", "0", "--out", str(campaign)]
    assert main(argv) == 0
    recorded = [json.loads(line) for line in (campaign / "evaluations.jsonl").open()]
    import importlib.util

    script = ROOT / "docs" / "verification" / "free_tables.py"
    spec = importlib.util.spec_from_file_location("free_tables", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["free_tables"] = module  # its worker processes find _judge by name
    try:
        spec.loader.exec_module(module)
        out = tmp_path / "tables.json"
        # refused before any work, one line, exit 2, nothing written over
        records_file = campaign / "evaluations.jsonl"
        before = records_file.read_bytes()
        capsys.readouterr()
        refusals = {
            "--out": [str(tmp_path), "--out", str(records_file)],
            "is a directory": [str(tmp_path), "--out", str(tmp_path)],
            "not a directory of campaigns": [str(tmp_path / "none"), "--out", str(out)],
        }
        for what, args in refusals.items():
            assert module.main(args) == 2, what
            err = capsys.readouterr().err
            assert what in err and len(err.strip().splitlines()) == 1, err
        assert records_file.read_bytes() == before and not out.exists()
        code = module.main([str(tmp_path), "--rejudge", "--all", "greedy", "--out", str(out)])
    finally:
        del sys.modules["free_tables"]
    assert code == 0
    (row,) = json.loads(out.read_text())["uniform"]
    assert row["evaluations"] == 12 and row["own_breaks_recounted"]
    assert row["own_breaks"] == sum(int(r.get("own_breaks", 0)) for r in recorded)
    assert row["ego_at_fault"] == sum(bool(r["failed"]) for r in recorded)
    assert row["at_fault_spawned_unsafe"] is not None
    assert "greedy:" in capsys.readouterr().out


def test_the_no_mover_script_counts_what_the_campaign_recorded(tmp_path, capsys) -> None:
    """no_mover.py on a tiny `free` campaign: every ego-at-fault evaluation is counted, and
    each `no_mover` one replays to its recorded trace hash (the script stops otherwise)."""
    import importlib.util
    import json

    from marl_ribppo.cli import main

    campaign = tmp_path / "uniform_greedy"
    # seed 6: the greedy ego's 6th evaluation is a `no_mover` verdict
    argv = ["falsify", "--family", "free", "--sampler", "random", "--budget", "8", "--seed"]
    argv += ["6", "--simulator", "numpy", "--max-counterexamples", "0", "--out", str(campaign)]
    assert main(argv) == 0
    recorded = [json.loads(line) for line in (campaign / "evaluations.jsonl").open()]
    assert any(r["detail"].get("rule") == "no_mover" for r in recorded)
    script = ROOT / "docs" / "verification" / "no_mover.py"
    spec = importlib.util.spec_from_file_location("no_mover", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "no_mover.json"
    capsys.readouterr()
    assert module.main([str(campaign), "--json", str(out)]) == 0
    table = json.loads(out.read_text())["table"]
    failed = [r for r in recorded if r["failed"]]
    assert table["ego_at_fault"] == len(failed)
    no_mover = sum(r["detail"].get("rule") == "no_mover" for r in failed)
    assert sum(c["count"] for c in table["no_mover"].values()) == no_mover >= 1
    assert f"{len(failed)} ego-at-fault" in capsys.readouterr().out
    # an output over one of the campaign's files is refused before any work, the file kept
    records = campaign / "evaluations.jsonl"
    before = records.read_bytes()
    assert module.main([str(campaign), "--json", str(records)]) == 2
    assert "which this command reads" in capsys.readouterr().err
    assert records.read_bytes() == before
    assert module.main([str(tmp_path / "nowhere")]) == 2
    assert "campaign.json" in capsys.readouterr().err


def test_the_minibatch_timing_prints_the_default_network(capsys) -> None:
    """docs/learner/minibatch_timing.py builds the default run's network (the paper's
    n_params) and times its minibatch, its forward pass and acting on two observations."""
    import importlib.util

    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.ppo.agent import build_agent
    from marl_ribppo.ppo.config import TrainConfig

    script = ROOT / "docs" / "learner" / "minibatch_timing.py"
    spec = importlib.util.spec_from_file_location("minibatch_timing", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    import torch

    threads = torch.get_num_threads()
    try:
        assert module.main(["--minibatch", "4", "--repeats", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    config = TrainConfig()
    env = gym_env(config.scenario, simulator="numpy", **config.env_overrides())
    shape = tuple(env.observation_space.shape)
    params = sum(p.numel() for p in build_agent(config, shape, 5).parameters())
    assert f"observation {shape}, {params} parameters" in out
    assert "minibatch of 4, eager:" in out and "acting on 2 observations" in out
