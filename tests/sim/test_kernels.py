"""The compiled kernels of `marl_ribppo.sim.kernels` give the numpy path's floats to the bit:
the collision and neighbour steps on perturbed scenes (touching, overlapping and far
apart), and whole episodes of every manoeuvre family (every state of every step equal).
The choice of path, and what happens when numba is missing or asked for wrongly."""

from __future__ import annotations

import numpy as np
import pytest

from marl_ribppo.sim import kernels
from verification.families import family_names, get_family

numba = pytest.importorskip("numba")


@pytest.fixture
def path(monkeypatch):
    """``path("numpy")`` / ``path("numba")``: the kernels new `BatchSim`s take."""

    def use(name: str) -> None:
        monkeypatch.setenv(kernels.ENV_VAR, name)
        kernels._LOADED.clear()

    yield use
    kernels._LOADED.clear()


def scenes(batch: int, steps: int, seed: int):
    """A batched env of ``dense`` traffic stepped ``steps`` policy steps (its sim)."""
    from marl_ribppo.env.vector import batched_vector_env

    envs = batched_vector_env("dense", batch, seed=seed, hdv_policy="idm")
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        envs.step(rng.integers(5, size=batch))
    return envs


STATE = ("x", "y", "heading", "crashed", "impact_x", "impact_y", "has_impact")


def on_both_paths(sim, compiled, moved, step, read):
    """``read(sim)`` after ``step(sim)`` from the state ``moved`` (name -> array), with the
    ``compiled`` kernels and with the numpy code: {"numba": ..., "numpy": ...}; the sim
    keeps its kernels."""
    out = {}
    for name, kernels_ in (("numba", compiled), ("numpy", None)):
        for key, value in moved.items():
            setattr(sim, key, value.copy())
        sim._kernels = kernels_
        with np.errstate(all="ignore"):
            step(sim)
        out[name] = read(sim)
    sim._kernels = compiled
    return out


@pytest.mark.parametrize("batch", [1, 3, 64])
def test_collisions_and_neighbours_are_the_numpy_paths(path, batch):
    """On 120 perturbed copies of real scenes (positions moved by metres, headings by
    tenths of a radian, so that pairs overlap, touch and miss), both kernels return what
    the numpy code returns, bit for bit; the perturbations make contacts."""
    path("numba")
    envs = scenes(batch, 6, seed=batch)
    sim = envs.sim
    assert sim._kernels is not None
    compiled = sim._kernels
    rng = np.random.default_rng(0)
    contacts = 0
    for trial in range(120):
        base = {k: getattr(sim, k).copy() for k in STATE}
        sim.x = base["x"] + rng.normal(0.0, 3.0, sim.x.shape)
        sim.y = base["y"] + rng.normal(0.0, 1.0, sim.y.shape)
        sim.heading = base["heading"] + rng.normal(0.0, 0.2, sim.heading.shape)
        moved = {k: getattr(sim, k).copy() for k in STATE}

        def read(sim):
            return {key: getattr(sim, key).copy() for key in STATE} | {
                "neighbours": sim._neighbours()
            }

        out = on_both_paths(sim, compiled, moved, lambda sim: sim._collide(), read)
        for key in STATE:
            assert np.array_equal(out["numba"][key], out["numpy"][key]), (trial, key)
        for a, b in zip(out["numba"]["neighbours"], out["numpy"]["neighbours"], strict=True):
            assert a.dtype == b.dtype and np.array_equal(a, b), trial
        contacts += int(out["numpy"]["has_impact"].sum() > base["has_impact"].sum())
        for key, value in base.items():
            setattr(sim, key, value)
    assert contacts > 0


ACT = ("target_speed", "target_lanes", "timer", "acceleration", "steering", "_cos", "_sin")


@pytest.mark.parametrize("batch", [1, 3, 64])
def test_the_act_step_is_the_numpy_paths(path, batch):
    """`BatchSim._act` (IDM, MOBIL, the aborts of lane changes, the accelerations by mode,
    the lane controller) compiled and in numpy, from 120 perturbed copies of real scenes:
    positions, speeds and headings moved, lane changes under way (target lanes other than
    the lanes), MOBIL timers run out, every mode; the same floats and lanes."""
    from marl_ribppo.sim.batch import MODES

    path("numba")
    envs = scenes(batch, 4, seed=10 + batch)
    sim = envs.sim
    compiled = sim._kernels
    assert compiled is not None
    rng = np.random.default_rng(1)
    fields = ("x", "y", "heading", "speeds", "target_lanes", "timer", "mode", "target_speed")
    decisions = 0
    for trial in range(120):
        base = {k: getattr(sim, k).copy() for k in (*fields, *ACT)}
        shape = sim.x.shape
        sim.x = base["x"] + rng.normal(0.0, 4.0, shape)
        sim.y = base["y"] + rng.normal(0.0, 1.5, shape)
        sim.heading = base["heading"] + rng.normal(0.0, 0.1, shape)
        sim.speeds = np.abs(base["speeds"] + rng.normal(0.0, 4.0, shape))
        sim.target_lanes = np.clip(base["target_lanes"] + rng.integers(-1, 2, shape), 0, 2)
        sim.timer = rng.uniform(0.0, 2.0, shape)
        if trial % 3 == 0:
            sim.mode = rng.integers(0, len(MODES), shape)
        moved = {k: getattr(sim, k).copy() for k in (*fields, *ACT)}
        out = on_both_paths(
            sim,
            compiled,
            moved,
            lambda sim: sim._act(),
            lambda sim: {key: getattr(sim, key).copy() for key in ACT},
        )
        for key in ACT:
            assert np.array_equal(out["numba"][key], out["numpy"][key], equal_nan=True), (
                trial,
                key,
            )
        decisions += int(np.any(out["numpy"]["target_lanes"] != moved["target_lanes"]))
        for key, value in base.items():
            setattr(sim, key, value)
    assert decisions > 10  # MOBIL changes and aborts were exercised


STEP = (
    "x", "y", "heading", "speeds", "acceleration", "steering", "crashed", "has_impact",
    "impact_x", "impact_y", "lane", "timer",
)  # fmt: skip


@pytest.mark.parametrize("batch", [1, 3, 64])
def test_the_integration_step_is_the_numpy_paths(path, batch):
    """`BatchSim._step` (the speed caps, a wreck's braking, the bicycle model, pending
    impulses, the lane of each vehicle) compiled and in numpy, from 120 perturbed copies of
    real scenes: speeds over the cap and at zero (both signs), hard and zero accelerations,
    steering up to the limit, wrecks, impulses pending, headings past +-pi, vehicles off
    the road's ends and exactly half way between two lanes; the same floats and lanes."""
    from marl_ribppo.sim.batch import MAX_STEERING_ANGLE
    from marl_ribppo.vehicle import MAX_SPEED

    path("numba")
    envs = scenes(batch, 5, seed=20 + batch)
    sim = envs.sim
    compiled = sim._kernels
    assert compiled is not None
    rng = np.random.default_rng(2)
    shape = sim.x.shape
    capped = lanes_changed = 0
    for trial in range(120):
        base = {k: getattr(sim, k).copy() for k in STEP}
        speeds = np.abs(base["speeds"] + rng.normal(0.0, 8.0, shape))
        pick = rng.random(shape)
        speeds = np.where(pick < 0.15, MAX_SPEED + rng.uniform(0.0, 5.0, shape), speeds)
        speeds = np.where((pick > 0.85) & (pick < 0.9), 0.0, speeds)
        speeds = np.where(pick >= 0.95, -0.0, speeds)
        sim.speeds = speeds
        sim.acceleration = rng.choice([-10.0, -3.0, 0.0, 2.0, 6.0], shape)
        sim.steering = rng.uniform(-1.0, 1.0, shape) * MAX_STEERING_ANGLE
        sim.heading = base["heading"] + rng.choice([0.0, 0.0, 3.2, -3.2], shape)
        sim.x = base["x"] + rng.choice([0.0, 0.0, -400.0, 2000.0], shape)
        sim.y = base["y"] + rng.normal(0.0, 2.5, shape)
        # some exactly half way between two lanes, still: a tie of closest_lane
        between = (rng.integers(0, sim.lane_count - 1, shape) + 0.5) * sim.lane_width
        still = rng.random(shape) < 0.1
        sim.y = np.where(still, between, sim.y)
        sim.heading = np.where(still, 0.0, sim.heading)
        sim.steering = np.where(still, 0.0, sim.steering)
        sim.crashed = rng.random(shape) < 0.2
        sim.has_impact = rng.random(shape) < 0.2
        sim.impact_x = rng.normal(0.0, 0.5, shape)
        sim.impact_y = rng.normal(0.0, 0.5, shape)
        moved = {k: getattr(sim, k).copy() for k in STEP}
        out = on_both_paths(
            sim,
            compiled,
            moved,
            lambda sim: sim._step(),
            lambda sim: {key: getattr(sim, key).copy() for key in STEP},
        )
        for key in STEP:
            a, b = out["numba"][key], out["numpy"][key]
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (trial, key)
        capped += int(np.any(out["numpy"]["acceleration"] != moved["acceleration"]))
        lanes_changed += int(np.any(out["numpy"]["lane"] != base["lane"]))
        for key, value in base.items():
            setattr(sim, key, value)
    assert capped > 100 and lanes_changed > 10  # the caps, wrecks and lane updates ran


@pytest.mark.parametrize("family", [f for f in family_names() if f != "adversary"])
def test_whole_episodes_are_the_same_on_either_path(path, family):
    """12 episodes of each scripted family (shield off, so that some crash), run as one batch by the falsifier's
    `run_episodes` with the numpy and then the compiled kernels: every state equal."""
    from marl_ribppo.egos import make_ego
    from marl_ribppo.scenario import load_scenario
    from verification.evaluate import make_request, run_episodes

    fam = get_family(family)
    rng = np.random.default_rng(3)
    requests = [
        make_request(
            family, fam.from_unit(rng.random(fam.ndim)), seed=k, shield="off", simulator="numpy"
        )
        for k in range(12)
    ]

    def run():
        configs = [load_scenario(r.scenario) for r in requests]
        items = [
            (c, r.seed, make_ego("greedy"), r.adversaries)
            for r, c in zip(requests, configs, strict=True)
        ]
        return run_episodes(items, pool=None)

    path("numpy")
    plain = run()
    path("numba")
    compiled = run()
    crashes = 0
    for a, b in zip(plain, compiled, strict=True):
        assert a.steps == b.steps and a.hash() == b.hash()
        for sa, sb in zip(a.states, b.states, strict=True):
            assert np.array_equal(sa.as_array(), sb.as_array())
        crashes += int(a.stacked.crashed.any())
    assert crashes > 0  # the comparison covers contacts and impulses


def test_the_path_is_chosen_by_the_environment_variable(path):
    path("numpy")
    assert kernels.load() is None and kernels.backend_name() == "numpy"
    path("numba")
    assert kernels.load() is not None
    assert kernels.backend_name() == f"numba {numba.__version__}"
    path("auto")
    assert kernels.load() is not None
    path("fortran")
    with pytest.raises(ValueError, match="MARL_RIBPPO_KERNELS='fortran': expected one of auto"):
        kernels.load()


def test_numba_asked_for_but_missing_is_one_warning_then_numpy(path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "numba", None)  # import numba raises ImportError
    path("numba")
    with pytest.warns(RuntimeWarning, match="numba is not installed") as caught:
        assert kernels.load() is None
        assert kernels.load() is None  # decided once per process
    assert len(caught) == 1
    path("auto")
    assert kernels.load() is None  # not asked for: the numpy path, silently


def test_a_kernel_that_fails_to_compile_is_one_warning_then_numpy(path, monkeypatch):
    def broken(**_):
        def jit(fn):
            raise RuntimeError("no LLVM here")

        return jit

    monkeypatch.setattr(numba, "njit", broken)
    path("auto")
    with pytest.warns(RuntimeWarning, match="could not compile .* no LLVM here"):
        assert kernels.load() is None
