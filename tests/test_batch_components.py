"""The batched forms of the pure components against their one-scene forms, float for float.

`keep_surrounding`, `vehicle_risks_batch` and `KinematicsObservation.observe_batch` read
a `TrafficBatch` of B scenes and must give, row for row, what `select_surrounding`,
`vehicle_risks` and `observe` give each scene alone (the batched vector env stages their
results in place of each env's own). The scenes are random but built to hit the rule's
edges: ties in position, vehicles side by side, lanes empty or crowded, vehicles reaching
into the ego's lane, vehicles out of perception range.
"""

from __future__ import annotations

import numpy as np
import pytest

from marl_ribppo.observations.kinematics import KinematicsObservation, ObservationConfig
from marl_ribppo.risk.fields import RiskParams, ego_risk, vehicle_risks, vehicle_risks_batch
from marl_ribppo.selection import SelectionParams, keep_surrounding, select_surrounding
from marl_ribppo.sim import BatchSim
from marl_ribppo.state import TrafficBatch, TrafficState

FIELDS = ("x", "y", "vx", "vy", "heading", "length", "width", "ax", "crashed")


def random_scenes(seed: int, count: int, n: int) -> list[TrafficState]:
    """``count`` scenes of ``n`` vehicles on 3 lanes of 4 m, coarse positions so that ties
    and exact boundaries happen."""
    rng = np.random.default_rng(seed)
    scenes = []
    for _ in range(count):
        digits = int(rng.integers(0, 3))
        x = np.round(rng.uniform(-60.0, 60.0, n) * rng.choice([1.0, 0.2]), digits)
        if n > 1 and rng.random() < 0.3:
            x[rng.integers(1, n)] = x[0]  # side by side with the ego
        if n > 2 and rng.random() < 0.3:
            x[2] = x[1]  # two HDVs tied
        scenes.append(
            TrafficState(
                x=x,
                y=np.round(rng.uniform(-2.0, 10.0, n), digits),
                vx=rng.uniform(5.0, 35.0, n),
                vy=rng.uniform(-1.0, 1.0, n),
                heading=rng.uniform(-0.2, 0.2, n),
                length=rng.choice([4.0, 5.0, 12.0], n),
                width=rng.choice([1.8, 2.0, 2.5], n),
                crashed=rng.random(n) < 0.1,
                time=float(rng.integers(0, 80)) / 10,
            )
        )
    return scenes


def batch_of(scenes: list[TrafficState]) -> TrafficBatch:
    arrays = {name: np.stack([getattr(s, name) for s in scenes]) for name in FIELDS}
    return TrafficBatch.trusted(
        **arrays,
        time=np.array([s.time for s in scenes]),
        lane_count=scenes[0].lane_count,
        lane_width=scenes[0].lane_width,
    )


SIZES = [(n, seed) for n in (1, 2, 3, 5, 8, 13) for seed in (0, 1)]


def test_a_batchs_scenes_are_the_states_it_was_built_from():
    scenes = random_scenes(3, 7, 5)
    batch = batch_of(scenes)
    assert (batch.n_scenes, batch.n_vehicles) == (7, 5)
    for b, state in enumerate(scenes):
        scene = batch.scene(b)
        for name in (*FIELDS, "lane"):
            np.testing.assert_array_equal(getattr(scene, name), getattr(state, name))
            assert not getattr(scene, name).flags.writeable
        assert scene.time == state.time


@pytest.mark.parametrize(("n", "seed"), SIZES)
def test_the_batched_selection_keeps_what_each_scene_keeps_alone(n, seed):
    scenes = random_scenes(seed, 300, n)
    for params in (SelectionParams(), SelectionParams(gap_threshold=5.0, longitudinal_range=8.0)):
        keep = keep_surrounding(batch_of(scenes), params)
        assert keep.shape == (300, n) and not keep[:, 0].any()
        for b, state in enumerate(scenes):
            np.testing.assert_array_equal(
                np.flatnonzero(keep[b]), select_surrounding(state, params), err_msg=f"scene {b}"
            )
    # the edges happened: boxed-in and open scenes, and adjacent-lane picks among several
    kept_counts = keep.sum(axis=1)
    if n >= 5:
        assert kept_counts.min() < kept_counts.max()


@pytest.mark.parametrize(("n", "seed"), SIZES)
def test_the_batched_risks_are_each_scenes_risks_to_the_bit(n, seed):
    scenes = random_scenes(10 + seed, 200, n)
    batch = batch_of(scenes)
    for params in (RiskParams(), RiskParams(rho=2.0, lam=1.5, w_s=0.3, w_d=0.7)):
        risks = vehicle_risks_batch(batch, params)
        sums = risks.sum(axis=1)
        for b, state in enumerate(scenes):
            alone = vehicle_risks(state, params)
            assert risks[b].tobytes() == alone.tobytes(), f"scene {b}"
            assert float(sums[b]) == ego_risk(state, params)


@pytest.mark.parametrize(("n", "seed"), SIZES)
@pytest.mark.parametrize(("k", "reach"), [(5, 150.0), (3, 25.0), (16, 150.0)])
def test_the_batched_kinematics_observation_is_each_scenes_to_the_bit(n, seed, k, reach):
    scenes = random_scenes(20 + seed, 100, n)
    batch = batch_of(scenes)
    observer = KinematicsObservation(
        ObservationConfig(vehicles_count=k, perception_range=reach), 3, 4.0
    )
    for row in sorted({0, n - 1}):
        vectors = observer.observe_batch(batch, row)
        assert vectors.shape == (100, *observer.shape) and vectors.dtype == np.float32
        for b, state in enumerate(scenes):
            assert vectors[b].tobytes() == observer.observe(state, row).tobytes(), f"scene {b}"


def test_the_simulators_snapshot_is_every_scenes_traffic_state():
    from marl_ribppo.env.backend import Spawn
    from marl_ribppo.hdv import IDMParams

    sim = BatchSim(3, 4.0, 1000.0, 30.0, 10)
    sim.allocate(3, 4)
    for b in range(3):
        spawns = [
            Spawn(10.0 * b + 18.0 * k, k % 3, 20.0 + k, IDMParams(), "ego" if k == 0 else "hdv")
            for k in range(4)
        ]
        sim.reset_scene(b, spawns, seed=b)
    sim.step_frames(9)
    sim.reset_scene(
        1, [Spawn(5.0 + 30.0 * k, 1, 25.0, IDMParams(), "hdv") for k in range(4)], seed=7
    )
    sim.step_frames(3)  # scene 1 three frames in, the others twelve: their times differ
    snapshot = sim.snapshot()
    for b in range(3):
        alone, scene = sim.traffic_state(b), snapshot.scene(b)
        for name in (*FIELDS, "lane"):
            assert getattr(scene, name).tobytes() == getattr(alone, name).tobytes(), name
        assert scene.time == alone.time
    assert snapshot.scene(1).time != snapshot.scene(0).time
