"""Differential tests: `marl_ribppo.sim` against `HighwayBackend` (highway-env's own objects).

Both simulators get the same spawns and the same commands; after every frame the positions
must agree within 1 cm and the crash flags exactly. A discrete decision that comes out
differently (a MOBIL lane change, or the lane a vehicle is assigned to near the boundary
between two lanes) would make the trajectories part ways legitimately: such a *flip* is
detected (target lanes or lane indices differ), counted and printed, and the comparison of
that scene stops there. The numpy simulator evaluates highway-env's equations in the same
floating-point operations, so in practice the two agree to the bit and no flip occurs.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from marl_ribppo.actions import Action
from marl_ribppo.env.backend import Backend, Spawn
from marl_ribppo.env.highway import WRECK_DECELERATION as HIGHWAY_WRECK_DECELERATION
from marl_ribppo.env.highway import HighwayBackend
from marl_ribppo.hdv import Accelerate, Command, Control, FollowIDM, IDMParams, Meta, Track
from marl_ribppo.sim import WRECK_DECELERATION, BatchSim, NumpyBackend

ROAD = (3, 4.0, 5000.0, 30.0, 10)  # lane_count, lane_width, length, speed_limit, frequency
TOLERANCE = 0.01  # [m]
POLICY_FRAMES = 5  # a command every 5 frames (the scenarios' 2 Hz policy at 10 Hz)

# (lane, x range relative to the ego, speed range), as in scenarios/normal.toml / dense.toml
NORMAL = [
    (1, (30.0, 40.0), (20.0, 22.0)),
    (0, (10.0, 25.0), (21.0, 23.0)),
    (2, (-25.0, -10.0), (23.0, 25.0)),
    (2, (45.0, 60.0), (19.0, 21.0)),
]
DENSE = [
    (1, (20.0, 28.0), (19.0, 21.0)),
    (1, (-25.0, -15.0), (22.0, 24.0)),
    (0, (5.0, 15.0), (20.0, 22.0)),
    (0, (35.0, 45.0), (19.0, 21.0)),
    (2, (-10.0, 0.0), (22.0, 24.0)),
    (2, (25.0, 35.0), (18.0, 20.0)),
]

Schedule = Callable[[int], Sequence[Command | None]]
"""The commands of policy step k (one per row, None: keep)."""


def random_idm(rng: np.random.Generator) -> IDMParams:
    """IDM/MOBIL constants: the defaults a third of the time, else random variations."""
    if rng.random() < 1 / 3:
        return IDMParams()
    return IDMParams(
        target_speed=float(rng.uniform(20.0, 32.0)),
        acc_max=float(rng.uniform(3.0, 8.0)),
        comfort_acc_max=float(rng.uniform(1.5, 4.0)),
        comfort_acc_min=float(rng.uniform(-7.0, -3.0)),
        distance_wanted=float(rng.uniform(5.0, 15.0)),
        time_wanted=float(rng.uniform(0.8, 2.0)),
        delta=float(rng.uniform(3.0, 5.0)),
        politeness=float(rng.uniform(0.0, 1.0)),
        lane_change_min_acc_gain=float(rng.uniform(0.0, 0.5)),
        lane_change_max_braking_imposed=float(rng.uniform(1.0, 4.0)),
        enable_lane_change=bool(rng.random() < 0.9),
    )


def random_spawns(rng: np.random.Generator, layout: list = NORMAL) -> list[Spawn]:
    """The ego on lane 1 at x = 100 m and the layout's HDVs, drawn in their ranges."""
    ego_idm = IDMParams(target_speed=float(rng.uniform(23.0, 25.0)))
    spawns = [Spawn(100.0, 1, float(rng.uniform(21.0, 24.0)), ego_idm, role="ego")]
    for lane, (x0, x1), (v0, v1) in layout:
        x = 100.0 + float(rng.uniform(x0, x1))
        spawns.append(Spawn(x, lane, float(rng.uniform(v0, v1)), random_idm(rng)))
    return spawns


# --------------------------------------------------------------------------- comparison


@dataclass
class Trajectory:
    """Per frame (frame 0: the reset state), per row."""

    x: np.ndarray
    y: np.ndarray
    speed: np.ndarray
    ax: np.ndarray
    crashed: np.ndarray
    target_lane: np.ndarray
    lane: np.ndarray


def _frame(backend: Backend, lanes: Sequence[int]) -> tuple:
    state = backend.traffic_state()
    n = state.n_vehicles
    return (
        state.x,
        state.y,
        np.array([backend.speed(r) for r in range(n)]),
        state.ax,
        state.crashed,
        np.array([backend.target_lane(r) for r in range(n)]),
        np.asarray(lanes),
    )


def _stack(frames: list[tuple]) -> Trajectory:
    return Trajectory(*(np.array(column) for column in zip(*frames, strict=True)))


def run_backend(
    backend: HighwayBackend | NumpyBackend,
    spawns: Sequence[Spawn],
    schedule: Schedule | None,
    frames: int,
) -> Trajectory:
    """Drive ``backend`` frame by frame, a schedule's commands every POLICY_FRAMES frames."""

    def lanes() -> list[int]:
        if isinstance(backend, HighwayBackend):
            return [int(v.lane_index[2]) for v in backend.vehicles]
        return [int(lane) for lane in backend.sim.lane[0]]

    backend.reset(spawns, 0)
    out = [_frame(backend, lanes())]
    for f in range(frames):
        if schedule is not None and f % POLICY_FRAMES == 0:
            backend.apply(schedule(f // POLICY_FRAMES))
        backend.step_frames(1)
        out.append(_frame(backend, lanes()))
    return _stack(out)


def run_batch(scenes: Sequence[Sequence[Spawn]], frames: int) -> list[Trajectory]:
    """Every scene (IDM only, the same vehicle count) in one `BatchSim`."""
    sim = BatchSim(*ROAD)
    sim.reset(scenes)
    rows: list[list[tuple]] = [[] for _ in scenes]
    for f in range(frames + 1):
        if f:
            sim.step_frames(1)
        for b, out in enumerate(rows):
            state = sim.traffic_state(b)
            out.append(
                (
                    state.x,
                    state.y,
                    sim.speeds[b].copy(),
                    state.ax,
                    state.crashed,
                    sim.target_lanes[b].copy(),
                    sim.lane[b].copy(),
                )
            )
    return [_stack(out) for out in rows]


@dataclass
class Outcome:
    max_error: float
    """Largest position difference [m] before any flip."""
    flip: int | None
    """Frame of the first discrete decision that differs, None if none did."""
    crash_frame: int | None
    """First frame at which some vehicle is crashed (the same in both)."""


def compare(reference: Trajectory, numpy_run: Trajectory, label: str) -> Outcome:
    """Check ``numpy_run`` against highway-env's ``reference``, frame by frame, up to a flip."""
    max_error = 0.0
    crash_frame = None
    for f in range(reference.x.shape[0]):
        decided = np.array_equal(reference.target_lane[f], numpy_run.target_lane[f])
        assigned = np.array_equal(reference.lane[f], numpy_run.lane[f])
        if not (decided and assigned):
            what = "target lane" if not decided else "lane index"
            print(f"{label}: flip at frame {f} ({what}) after max error {max_error:.3g} m")
            return Outcome(max_error, f, crash_frame)
        error = float(
            max(
                np.abs(reference.x[f] - numpy_run.x[f]).max(),
                np.abs(reference.y[f] - numpy_run.y[f]).max(),
            )
        )
        max_error = max(max_error, error)
        assert error <= TOLERANCE, f"{label}: positions differ by {error:.3g} m at frame {f}"
        assert np.array_equal(reference.crashed[f], numpy_run.crashed[f]), (
            f"{label}: crash flags differ at frame {f}: "
            f"{reference.crashed[f].tolist()} vs {numpy_run.crashed[f].tolist()}"
        )
        assert np.allclose(reference.speed[f], numpy_run.speed[f], rtol=0, atol=1e-6), label
        assert np.allclose(reference.ax[f], numpy_run.ax[f], rtol=0, atol=1e-6), label
        if crash_frame is None and reference.crashed[f].any():
            crash_frame = f
    return Outcome(max_error, None, crash_frame)


def compare_family(
    make: Callable[[np.random.Generator], tuple[list[Spawn], Schedule]],
    scenes: int,
    frames: int,
    label: str,
    seed: int,
) -> list[Outcome]:
    """``scenes`` random scenes of one command family, each through both backends."""
    outcomes = []
    for k in range(scenes):
        spawns, schedule = make(np.random.default_rng([seed, k]))
        reference = run_backend(HighwayBackend(*ROAD), spawns, schedule, frames)
        numpy_run = run_backend(NumpyBackend(*ROAD), spawns, schedule, frames)
        outcomes.append(compare(reference, numpy_run, f"{label} scene {k}"))
    report(label, outcomes)
    return outcomes


def report(label: str, outcomes: list[Outcome]) -> None:
    flips = sum(o.flip is not None for o in outcomes)
    crashes = sum(o.crash_frame is not None for o in outcomes)
    worst = max(o.max_error for o in outcomes)
    print(
        f"{label}: {len(outcomes)} scenes, max position error {worst:.3g} m, "
        f"{flips} discrete-decision flips, {crashes} scenes with a crash"
    )
    assert flips <= max(1, len(outcomes) // 10), f"{label}: {flips} flips"


# --------------------------------------------------------------------------- IDM traffic


def test_idm_traffic_matches_highway_env() -> None:
    """50 IDM/MOBIL scenes (30 of the normal layout, 20 dense), 20 s at 10 Hz."""
    frames = 200
    normal = [random_spawns(np.random.default_rng([1, k]), NORMAL) for k in range(30)]
    dense = [random_spawns(np.random.default_rng([2, k]), DENSE) for k in range(20)]
    outcomes = []
    lane_changes = 0
    for layout, scenes in (("normal", normal), ("dense", dense)):
        numpy_runs = run_batch(scenes, frames)
        for k, (spawns, numpy_run) in enumerate(zip(scenes, numpy_runs, strict=True)):
            reference = run_backend(HighwayBackend(*ROAD), spawns, None, frames)
            outcomes.append(compare(reference, numpy_run, f"idm {layout} scene {k}"))
            lane_changes += int(np.count_nonzero(np.diff(reference.target_lane, axis=0)))
    report("idm", outcomes)
    print(f"idm: {lane_changes} target-lane changes by MOBIL in highway-env's runs")
    assert lane_changes >= 20, "the scenes should exercise MOBIL"


# --------------------------------------------------------------------------- commands


def meta_scene(rng: np.random.Generator) -> tuple[list[Spawn], Schedule]:
    spawns = random_spawns(rng, NORMAL)
    actions = rng.integers(0, len(Action), size=100)
    n = len(spawns)
    return spawns, lambda k: [Meta(Action(int(actions[k])))] + [None] * (n - 1)


def track_scene(rng: np.random.Generator) -> tuple[list[Spawn], Schedule]:
    """Rows 0 and 2 track random speeds and lanes, and now and then fall back to IDM."""
    spawns = random_spawns(rng, DENSE)
    n = len(spawns)
    plan: list[list[Command | None]] = []
    for _ in range(100):
        row: list[Command | None] = [None] * n
        for r in (0, 2):
            if rng.random() < 0.2:
                row[r] = FollowIDM()
            elif rng.random() < 0.7:
                row[r] = Track(float(rng.uniform(0.0, 35.0)), int(rng.integers(0, 3)))
        plan.append(row)
    return spawns, lambda k: plan[k]


def handback_scene(rng: np.random.Generator) -> tuple[list[Spawn], Schedule]:
    """The HDVs alternate SLOWER and FollowIDM; a polite IDM ego changes lanes among them.

    A vehicle handed back to IDM resumes its IDM speed at its own turn in ``Road.act``, so
    MOBIL of a vehicle before it in the row order still sees the SLOWER target speed.
    """
    spawns = random_spawns(rng, DENSE)
    ego_idm = IDMParams(
        target_speed=float(rng.uniform(26.0, 30.0)), politeness=float(rng.uniform(0.3, 1.0))
    )
    spawns[0] = Spawn(100.0, 1, spawns[0].speed, ego_idm, role="ego")
    n = len(spawns)
    phase = rng.integers(0, 2, size=n)

    def schedule(k: int) -> list[Command | None]:
        slower, idm = Meta(Action.SLOWER), FollowIDM()
        return [None] + [slower if (k + phase[r]) % 2 == 0 else idm for r in range(1, n)]

    return spawns, schedule


def accelerate_scene(rng: np.random.Generator) -> tuple[list[Spawn], Schedule]:
    """Row 0 brakes hard to a standstill (the speed floor), waits, then drives off; row 1
    holds random accelerations, sometimes with a lane to steer to."""
    spawns = random_spawns(rng, NORMAL)
    n = len(spawns)
    brake = float(rng.uniform(-9.0, -5.0))
    plan: list[list[Command | None]] = []
    for k in range(100):
        ego: Command = Accelerate(brake) if 2 <= k < 12 else Accelerate(2.0, lane=0)
        lane = int(rng.integers(0, 3)) if rng.random() < 0.3 else None
        other = Accelerate(float(rng.uniform(-4.0, 3.0)), lane=lane)
        plan.append([ego, other] + [None] * (n - 2))
    return spawns, lambda k: plan[k]


def control_scene(rng: np.random.Generator) -> tuple[list[Spawn], Schedule]:
    """Rows 0 and 3 hold random (acceleration, steering) pairs."""
    spawns = random_spawns(rng, NORMAL)
    n = len(spawns)
    plan: list[list[Command | None]] = []
    for _ in range(100):
        row: list[Command | None] = [None] * n
        for r in (0, 3):
            row[r] = Control(float(rng.uniform(-3.0, 2.0)), float(rng.uniform(-0.03, 0.03)))
        plan.append(row)
    return spawns, lambda k: plan[k]


def test_meta_commands_match_highway_env() -> None:
    compare_family(meta_scene, scenes=16, frames=80, label="meta", seed=3)


def test_track_commands_match_highway_env() -> None:
    compare_family(track_scene, scenes=12, frames=80, label="track", seed=4)


def test_handing_back_to_idm_matches_highway_env() -> None:
    compare_family(handback_scene, scenes=12, frames=90, label="handback", seed=8)


def test_accelerate_commands_match_highway_env() -> None:
    compare_family(accelerate_scene, scenes=16, frames=80, label="accel", seed=5)
    # the floor stops the hard-braking ego exactly instead of reversing it
    spawns, schedule = accelerate_scene(np.random.default_rng([5, 0]))
    run = run_backend(NumpyBackend(*ROAD), spawns, schedule, 60)
    assert run.speed[:, 0].min() >= -1e-9
    assert np.any(np.abs(run.speed[:, 0]) < 1e-9)


def test_control_commands_match_highway_env() -> None:
    compare_family(control_scene, scenes=16, frames=80, label="control", seed=6)


# --------------------------------------------------------------------------- collisions

HOLD = Control(0.0, 0.0)


def _collision_case(spawns: list[Spawn], schedule: Schedule, frames: int, label: str) -> None:
    reference = run_backend(HighwayBackend(*ROAD), spawns, schedule, frames)
    numpy_run = run_backend(NumpyBackend(*ROAD), spawns, schedule, frames)
    outcome = compare(reference, numpy_run, label)
    assert outcome.flip is None
    assert outcome.crash_frame is not None, f"{label}: no crash happened"
    assert outcome.crash_frame < frames - 20, f"{label}: the wreck should be followed a while"
    print(f"{label}: crash at frame {outcome.crash_frame}, max error {outcome.max_error:.3g} m")
    # wrecks brake at most WRECK_DECELERATION and come to a standstill
    crashed = numpy_run.crashed
    decel = -np.diff(numpy_run.speed, axis=0) * ROAD[4]
    assert np.all(decel[crashed[:-1]] <= WRECK_DECELERATION + 1e-9)
    assert np.all(numpy_run.speed[-1][crashed[-1]] < 1e-9)


def test_rear_end_collision_and_wreck() -> None:
    """The ego accelerates into a stopped vehicle ahead in its lane."""
    idm = IDMParams()
    spawns = [Spawn(100.0, 1, 20.0, idm, role="ego"), Spawn(130.0, 1, 0.0, idm)]
    spawns.append(Spawn(150.0, 0, 20.0, idm))
    _collision_case(
        spawns, lambda k: [Accelerate(2.0), HOLD, None] if k == 0 else [None] * 3, 60, "rear-end"
    )


def test_side_swipe_collision_and_wreck() -> None:
    """The ego changes lanes into a vehicle driving alongside."""
    idm = IDMParams()
    spawns = [Spawn(100.0, 1, 20.0, idm, role="ego"), Spawn(101.5, 0, 20.0, idm)]
    spawns.append(Spawn(60.0, 1, 22.0, idm))
    _collision_case(
        spawns,
        lambda k: [Track(20.0, 0), Track(20.0, 0), None] if k == 0 else [None] * 3,
        60,
        "side-swipe",
    )


def test_pile_up() -> None:
    """Two vehicles holding their speed run into a stopped one, then into each other."""
    idm = IDMParams()
    spawns = [
        Spawn(108.0, 1, 15.0, idm, role="ego"),
        Spawn(121.0, 1, 15.0, idm),
        Spawn(140.0, 1, 0.0, idm),
        Spawn(125.0, 2, 15.0, idm),
    ]
    _collision_case(
        spawns, lambda k: [HOLD, HOLD, HOLD, None] if k == 0 else [None] * 4, 60, "pile-up"
    )


# --------------------------------------------------------------------------- the batch


def test_a_batch_of_64_scenes_equals_64_single_runs() -> None:
    families = [meta_scene, accelerate_scene, control_scene]
    made = [families[k % 3](np.random.default_rng([7, k])) for k in range(64)]
    spawns = [s for s, _ in made]
    schedules = [sched for _, sched in made]
    frames = 40
    batch = BatchSim(*ROAD)
    batch.reset(spawns, list(range(64)))
    singles = [BatchSim(*ROAD) for _ in made]
    for k, single in enumerate(singles):
        single.reset([spawns[k]], [k])
    fields = ("x", "y", "heading", "speeds", "crashed", "target_lanes", "lane", "acceleration")
    for f in range(frames):
        if f % POLICY_FRAMES == 0:
            batch.apply([sched(f // POLICY_FRAMES) for sched in schedules])
            for single, sched in zip(singles, schedules, strict=True):
                single.apply([sched(f // POLICY_FRAMES)])
        batch.step_frames(1)
        for single in singles:
            single.step_frames(1)
        for name in fields:
            together = getattr(batch, name)
            apart = np.concatenate([getattr(s, name) for s in singles])
            assert np.array_equal(together, apart), f"{name} differs at frame {f}"
    assert batch.crashed.any(), "some scenes should crash"
    for k in (0, 63):
        a, b = batch.traffic_state(k), singles[k].traffic_state(0)
        assert np.array_equal(a.as_array(), b.as_array())


# --------------------------------------------------------------------------- interface


def test_numpy_backend_has_highway_backends_interface() -> None:
    assert WRECK_DECELERATION == HIGHWAY_WRECK_DECELERATION
    assert list(inspect.signature(NumpyBackend).parameters) == list(
        inspect.signature(HighwayBackend).parameters
    )
    backend: Backend = NumpyBackend(*ROAD)
    spawns = random_spawns(np.random.default_rng(0))
    state = backend.reset(spawns, 0)
    reference = HighwayBackend(*ROAD).reset(spawns, 0)
    assert np.array_equal(state.as_array(), reference.as_array())
    backend.step_frames(3)
    assert backend.traffic_state().time == pytest.approx(0.3)
    with pytest.raises(ValueError):
        backend.apply([None])


def test_the_simulator_imports_neither_highway_env_nor_torch() -> None:
    code = (
        "import sys, marl_ribppo.sim; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('highway_env', 'torch')))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"
