"""`marl_ribppo.bench`'s EnvPool rows, with a stand-in EnvPool module (the real one is an
optional install): its configuration, the like-for-like rows beside it, the ratios."""

from __future__ import annotations

import importlib.machinery
import sys
import types
from typing import ClassVar

import numpy as np
import pytest

from marl_ribppo import bench


class FakePool:
    """EnvPool's synchronous gymnasium interface, counting what it is asked."""

    made: ClassVar[list[dict]] = []

    def __init__(self, task: str, **kwargs) -> None:
        self.made.append({"task": task, **kwargs})
        self.n = kwargs["num_envs"]
        self.steps = 0

    def reset(self):
        return np.zeros((self.n, 5, 5)), {}

    def step(self, actions):
        assert actions.shape == (self.n,) and actions.dtype.kind == "i"
        assert ((actions >= 0) & (actions < 5)).all()
        self.steps += 1
        zeros = np.zeros(self.n)
        return np.zeros((self.n, 5, 5)), zeros, zeros.astype(bool), zeros.astype(bool), {}

    def close(self) -> None:
        pass


@pytest.fixture
def fake_envpool(monkeypatch):
    module = types.ModuleType("envpool")
    module.__spec__ = importlib.machinery.ModuleSpec("envpool", None)
    module.make = FakePool
    module.list_all_envs = lambda: ["highway-v0", "Pong-v5"]
    FakePool.made = []
    monkeypatch.setitem(sys.modules, "envpool", module)
    monkeypatch.setattr(bench, "envpool_version", lambda: "1.2.5")
    return module


def test_envpool_is_configured_as_the_scenario(fake_envpool):
    steps, seconds = bench._time_envpool(3, 5, 10, 2, batch=64, steps=7, seed=3)
    assert steps == 7 * 64 and seconds >= 0.0
    (made,) = FakePool.made
    assert made == {
        "task": "highway-v0",
        "env_type": "gymnasium",
        "num_envs": 64,
        "batch_size": 64,
        "num_threads": 1,
        "lanes_count": 3,
        "vehicles_count": 5,
        "simulation_frequency": 10,
        "policy_frequency": 2,
        "seed": 3,
    }


def test_the_kinematic_rows_step_a_continuous_ego_without_the_mpc(monkeypatch):
    from marl_ribppo.env import vector

    seen = {}
    real = vector.batched_vector_env

    def spy(scenario, num_envs, **kwargs):
        envs = real(scenario, num_envs, **kwargs)
        seen.update(kwargs, space=envs.single_action_space)
        return envs

    monkeypatch.setattr(vector, "batched_vector_env", spy)
    steps, _ = bench._time_batched("normal", 2, 3, seed=0, kinematic=True)
    assert steps == 6
    assert seen["ego"] == {"action": "continuous", "observation": "kinematics"}
    assert seen["shield"] == {"mode": "off"} and "mpc" not in seen
    assert seen["space"].shape == (2,)


def test_bench_env_adds_the_envpool_rows_and_ratios_when_it_is_importable(fake_envpool):
    table = bench.bench_env("normal", steps=3, repeats=1)
    rates, ratios = table["steps_per_s"], table["ratios"]
    for key in ("numpy_kinematic_b1", "numpy_kinematic_b64", "envpool_b1", "envpool_b64"):
        assert rates[key] > 0
    assert ratios["numpy_kinematic_b64_vs_envpool_b64"] == pytest.approx(
        rates["numpy_kinematic_b64"] / rates["envpool_b64"]
    )
    assert ratios["numpy_kinematic_b1_vs_envpool_b1"] == pytest.approx(
        rates["numpy_kinematic_b1"] / rates["envpool_b1"]
    )
    assert set(ratios) == set(table["targets"]) and table["envpool"] == "1.2.5"
    assert table["targets"]["numpy_kinematic_b64_vs_envpool_b64"] == pytest.approx(1 / 3)
    text = bench.format_table(table)
    assert "EnvPool 1.2.5 highway-v0, 1 env" in text
    assert "numpy kinematics B = 64 / EnvPool 64 envs" in text
    # B = 1 and B = 64, scene-steps of the same configuration
    assert [m["num_envs"] for m in FakePool.made] == [1, 64]


def test_an_envpool_that_does_not_import_or_lacks_the_task_leaves_its_rows_out(monkeypatch):
    broken = types.ModuleType("envpool")
    broken.__spec__ = importlib.machinery.ModuleSpec("envpool", None)
    broken.list_all_envs = lambda: ["Pong-v5"]  # no highway-v0 in this build
    monkeypatch.setitem(sys.modules, "envpool", broken)
    assert not bench.envpool_available()
    monkeypatch.setitem(sys.modules, "envpool", None)  # `import envpool` raises ImportError
    assert not bench.envpool_available()
