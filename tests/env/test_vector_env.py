"""`BatchedVectorEnv`: B ego envs on one batched numpy simulator, against the same envs
stepped one by one (`SyncVectorEnv` of `gym_env(..., simulator="numpy")`), step for step,
autoresets and final observations included; and what it refuses."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from test_numpy_simulator import assert_same

import marl_ribppo
from marl_ribppo.actions import Action
from marl_ribppo.env.backend import Spawn
from marl_ribppo.env.vector import BatchedVectorEnv, batched_vector_env
from marl_ribppo.hdv import IDMParams, Meta
from marl_ribppo.sim import BatchSim, SceneBackend
from marl_ribppo.sim.batch import DriverArrays

RIBPPO_S = {"shield": {"mode": "mask"}, "ego": {"observation": "risk_image"}}


def thunks(scenario: str, n: int, **overrides: Any) -> list[Any]:
    def make(i: int) -> Any:
        return lambda: marl_ribppo.gym_env(
            scenario, seed=100 + i, max_cycles=8, simulator="numpy", **overrides
        )

    return [make(i) for i in range(n)]


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("normal", RIBPPO_S),
        ("cut_in", {}),
        ("dense", {"ego": {"action": "continuous"}}),
        ("cut_in", {"mpc": {"solver": "ipm"}}),  # one batched MPC solve per step
    ],
)
def test_a_batch_steps_as_its_envs_do_one_by_one(scenario, overrides):
    fns = thunks(scenario, 4, **overrides)
    one_by_one = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    batched = BatchedVectorEnv(fns)
    assert batched.sim.batch_size == 4
    assert all(isinstance(env.unwrapped.par_env._backend, SceneBackend) for env in batched.envs)
    out = {"single": one_by_one.reset(seed=5), "batch": batched.reset(seed=5)}
    assert_same(out["single"], out["batch"], "reset")
    rng = np.random.default_rng(0)
    endings = 0
    for step in range(30):  # episodes of at most 8 steps: every env resets several times
        if batched.single_action_space.shape == ():
            actions = rng.integers(0, 5, size=4)
        else:
            actions = rng.uniform(-1, 1, size=(4, 2)).astype(np.float32)
        out = {"single": one_by_one.step(actions), "batch": batched.step(actions)}
        assert_same(out["single"], out["batch"], f"step {step}")
        endings += int(np.sum(out["batch"][2] | out["batch"][3]))
    assert endings >= 8
    one_by_one.close()
    batched.close()


@pytest.mark.parametrize("scenario", sorted(marl_ribppo.scenario.list_scenarios()))
@pytest.mark.parametrize("observation", ["kinematics", "risk_image"])
def test_every_scenario_batches_as_its_scenes_step_alone(scenario, observation):
    """Every bundled scenario, with either ego observation, stepped as a batch of four
    (its selection, risks and observations measured for the batch at once) and one by one:
    the same outputs at every step, resets included."""
    fns = [
        (lambda i=i: marl_ribppo.gym_env(
            scenario, seed=40 + i, max_cycles=4, simulator="numpy",
            ego={"observation": observation},
        ))
        for i in range(4)
    ]  # fmt: skip
    one_by_one = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    batched = BatchedVectorEnv(fns)
    out = {"single": one_by_one.reset(seed=1), "batch": batched.reset(seed=1)}
    assert_same(out["single"], out["batch"], "reset")
    rng = np.random.default_rng(5)
    for step in range(9):  # two resets of every scene
        actions = rng.integers(0, 5, size=4)
        out = {"single": one_by_one.step(actions), "batch": batched.step(actions)}
        assert_same(out["single"], out["batch"], f"{scenario} step {step}")
    one_by_one.close()
    batched.close()


def test_a_batch_measures_its_scenes_at_once_and_mixed_configs_keep_their_own(monkeypatch):
    """From `STAGE_MIN_SCENES` envs on, a step's selection, risks and kinematics vectors are
    computed for every scene at once (no env runs its own selection in a step, only in its
    resets), and envs of one batch with different risk and observation settings each get
    theirs: the batch still steps as its envs do one by one."""
    from marl_ribppo.env import parallel, vector

    calls: list[int] = []
    alone = parallel.select_surrounding

    def counted(state: Any, *args: Any) -> Any:
        calls.append(1)
        return alone(state, *args)

    settings = [
        {},
        {"risk": {"w_s": 0.2, "w_d": 0.8}},
        {"observation": {"perception_range": 40.0, "x_scale": 50.0}},
        {"risk": {"w_s": 0.2, "w_d": 0.8}},
        {},
    ]
    fns = [thunks("dense", 1, **extra)[0] for extra in settings]
    one_by_one = SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    batched = BatchedVectorEnv(fns)
    assert len(fns) >= vector.STAGE_MIN_SCENES
    out = {"single": one_by_one.reset(seed=2), "batch": batched.reset(seed=2)}
    monkeypatch.setattr(parallel, "select_surrounding", counted)
    rng = np.random.default_rng(1)
    resets = 0
    for step in range(12):
        actions = rng.integers(0, 5, size=len(fns))
        out = {"single": one_by_one.step(actions)}
        single_calls = len(calls)
        out["batch"] = batched.step(actions)
        assert_same(out["single"], out["batch"], f"step {step}")
        ended = int(np.sum(out["batch"][2] | out["batch"][3]))
        assert len(calls) - single_calls == ended  # each autoreset measures its new scene
        calls.clear()
        resets += ended
    assert resets >= 2
    one_by_one.close()
    batched.close()


def same_infos(a: Any, b: Any, where: str) -> None:
    """Equal vector infos: the same keys in the same order, arrays of one dtype and shape
    with equal entries (object arrays entry by entry), tables recursively."""
    assert list(a) == list(b), where
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, dict):
            same_infos(x, y, f"{where}.{key}")
            continue
        assert type(x) is type(y) and x.dtype == y.dtype and x.shape == y.shape, (where, key)
        if x.dtype == object:
            for u, v in zip(x, y, strict=True):
                if isinstance(u, dict):
                    same_infos(u, v, f"{where}.{key}[]")
                else:
                    assert (u is None and v is None) or np.array_equal(u, v), (where, key)
        else:
            assert np.array_equal(x, y), (where, key)


def test_the_vector_info_is_the_one_gymnasium_builds(monkeypatch):
    """`merge_infos` builds in one pass what gymnasium's ``_add_info`` builds env by env:
    the same keys in order, dtypes, entries and masks, on steps where some episodes end
    (their ``final_obs`` / ``final_info``) and others go on; and on mixed value types."""
    from marl_ribppo.env import vector

    batched = BatchedVectorEnv(thunks("cut_in", 4, shield={"mode": "mask"}))
    calls: list[Any] = []
    merge = vector.merge_infos

    def checked(additions: Any, num_envs: int) -> Any:
        ours = merge(additions, num_envs)
        theirs: dict[str, Any] = {}
        for i, info in additions:
            theirs = batched._add_info(theirs, info, i)
        same_infos(ours, theirs, f"step {len(calls)}")
        calls.append(sum("final_obs" in info for _, info in additions))
        return ours

    monkeypatch.setattr(vector, "merge_infos", checked)
    batched.reset(seed=3)
    rng = np.random.default_rng(4)
    for _ in range(20):
        batched.step(rng.integers(0, 5, size=4))
    # 20 steps, some with endings and some without, and the merges of their final_info
    assert len(calls) > 20 and sum(calls) >= 4 and min(calls) == 0
    batched.close()
    mixed = [
        (1, {"a": 1, "b": np.float32(2.0), "c": np.ones(3, np.int8), "d": "x", "e": True}),
        (0, {"a": 2.5, "b": 1, "f": {"g": 1.0}, "e": np.bool_(False)}),
        (3, {"f": {"g": 2, "h": [1, 2]}, "d": None, "c": np.zeros(3, np.int8)}),
    ]
    theirs = {}
    for i, info in mixed:
        theirs = batched._add_info(theirs, info, i)
    same_infos(merge(mixed, 4), theirs, "mixed")
    # every env in order, of mixed kinds (cast by the first) and of one kind
    full = [
        (0, {"a": 1, "c": np.ones(2, np.int8), "k": np.float32(1.5)}),
        (1, {"a": 2.5, "c": np.ones(2, np.float64), "k": np.float32(2.5)}),
        (2, {"a": True, "c": np.zeros(2, np.int8), "k": np.float32(0.5)}),
        (3, {"a": np.int64(7), "c": np.ones(2, np.int8), "k": np.float32(3.0)}),
    ]
    theirs = {}
    for i, info in full:
        theirs = batched._add_info(theirs, info, i)
    same_infos(merge(full, 4), theirs, "full")


def spawns(x0: float, speeds: tuple[float, ...]) -> list[Spawn]:
    return [
        Spawn(x0 + 20.0 * k, k % 3, v, IDMParams(), "ego" if k == 0 else "hdv")
        for k, v in enumerate(speeds)
    ]


def test_resetting_one_scene_leaves_the_others_and_starts_as_a_fresh_batch_of_one():
    road = (3, 4.0, 1000.0, 30.0, 10)
    batch = BatchSim(*road)
    batch.allocate(3, 4)
    for b in range(3):
        batch.reset_scene(b, spawns(10.0 * b, (20.0, 22.0, 25.0, 18.0)), seed=b)
    batch.apply_scene(1, [Meta(Action.FASTER), None, None, None])
    batch.step_frames(7)
    before = [batch.traffic_state(b) for b in (0, 2)]
    fresh = spawns(50.0, (15.0, 24.0, 21.0, 26.0))
    batch.reset_scene(1, fresh, seed=9)
    assert batch.traffic_state(1).time == 0.0 and batch.traffic_state(0).time == 7 * (1 / 10)
    for b, state in zip((0, 2), before, strict=True):
        np.testing.assert_array_equal(batch.traffic_state(b).x, state.x)
    alone = BatchSim(*road)
    alone.reset([fresh], [9])
    for name in BatchSim._SCENE_ARRAYS:  # every array of the scene's state, bit for bit
        row, one = getattr(batch, name)[1], getattr(alone, name)[0]
        assert row.dtype == one.dtype and row.tobytes() == one.tobytes(), name
    for f in fields(DriverArrays):
        assert (
            getattr(batch.driver, f.name)[1].tobytes() == getattr(alone.driver, f.name)[0].tobytes()
        )
    batch.step_frames(12)
    alone.step_frames(12)
    for name in ("x", "y", "vx", "vy", "heading", "crashed"):
        np.testing.assert_array_equal(
            getattr(batch.traffic_state(1), name), getattr(alone.traffic_state(0), name)
        )
    assert batch.traffic_state(1).time == alone.traffic_state(0).time == 12 * (1 / 10)
    with pytest.raises(ValueError, match="3 spawns, the batch holds 4 vehicles"):
        batch.reset_scene(0, fresh[:3])
    with pytest.raises(IndexError, match="scene 3 out of range"):
        batch.reset_scene(3, fresh)


def test_a_scene_of_a_batch_does_not_step_alone():
    envs = batched_vector_env("normal", 2, seed=0)
    envs.reset(seed=0)
    par = envs.envs[0].unwrapped.par_env
    with pytest.raises(RuntimeError, match="step it through its BatchedVectorEnv"):
        par.step({"ego_0": 1})
    envs.close()


def test_what_a_batch_refuses():
    with pytest.raises(ValueError, match="numpy simulator only; sub-envs \\[0, 1\\]"):
        BatchedVectorEnv([lambda: marl_ribppo.gym_env("normal")] * 2)
    mixed = [
        lambda: marl_ribppo.gym_env("normal", simulator="numpy"),
        lambda: marl_ribppo.gym_env("dense", simulator="numpy"),
    ]
    if marl_ribppo.load_scenario("normal").hdv != marl_ribppo.load_scenario("dense").hdv:
        with pytest.raises(ValueError, match="sub-envs \\[1\\] differ from sub-env 0"):
            BatchedVectorEnv(mixed)


def test_training_on_a_batch_is_training_on_worker_processes(tmp_path: Path):
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.envs import make_env_fn, make_vector_env
    from marl_ribppo.ppo.trainer import train

    config = TrainConfig(
        algo="ppo", total_steps=48, num_envs=2, num_steps=12, seed=3, simulator="numpy"
    )
    overrides = config.env_overrides()
    envs = make_vector_env(config.scenario, overrides, False, 2, seed=0)
    assert isinstance(envs, BatchedVectorEnv)
    envs.close()
    for name in ("batched", "workers"):
        (tmp_path / name).mkdir()
    train(config, tmp_path / "batched")
    # the same run on two worker processes (AsyncVectorEnv), the trainer's highway-env path
    env_seed = config.seed * 10_007 + 1
    fns = [make_env_fn(config.scenario, overrides, False, None, env_seed + i) for i in range(2)]
    train(config, tmp_path / "workers", env_fns=fns)
    a = torch.load(tmp_path / "batched" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "workers" / "checkpoint.pt", weights_only=False)["model"]
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    rows = (tmp_path / "batched" / "metrics.csv").read_text().splitlines()
    assert len(rows) > 3


def test_a_closed_env_steps_no_more_and_bad_batches_are_refused():
    import marl_ribppo
    from marl_ribppo.env.vector import batched_vector_env

    env = marl_ribppo.parallel_env("normal", seed=0)
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="after close"):
        env.step({"ego_0": 1})
    env.reset(seed=0)  # a reset opens it again
    env.step({"ego_0": 1})
    vec = batched_vector_env("normal", 2, seed=0)
    vec.reset(seed=0)
    vec.close()
    with pytest.raises(RuntimeError, match="after close"):
        vec.step(np.array([1, 1]))
    with pytest.raises(ValueError, match="num_envs must be an integer in"):
        batched_vector_env("normal", 10**6)
    with pytest.raises(ValueError, match="numpy simulator only, got simulator='highway'"):
        batched_vector_env("normal", 2, simulator="highway")


def test_bad_seeds_and_action_counts_are_one_clear_error():
    from marl_ribppo.env.vector import batched_vector_env

    vec = batched_vector_env("normal", 2, seed=0)
    for seed, error, message in (
        ("a", TypeError, "seed must be a non-negative integer or None, got 'a'"),
        (1.5, TypeError, "got 1.5"),
        (True, TypeError, "got True"),
        (-1, ValueError, "got -1"),
        ([1], ValueError, r"1 seeds for 2 scenes"),
        ([1, "b"], TypeError, "got 'b'"),
    ):
        with pytest.raises(error, match=message):
            vec.reset(seed=seed)
    first, _ = vec.reset(seed=np.int64(3))  # numpy integers are seeds
    again, _ = vec.reset(seed=[3, 4])  # scene i gets seed + i
    np.testing.assert_array_equal(first, again)
    for actions, message in (
        (np.array([1]), r"1 actions for 2 scenes"),
        (np.array([1, 1, 1]), r"3 actions for 2 scenes"),
        (1, r"one scalar for 2 scenes"),
    ):
        with pytest.raises(ValueError, match=message):
            vec.step(actions)
    vec.step([1, 1])
    vec.close()
