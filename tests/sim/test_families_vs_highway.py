"""Differential tests per scripted manoeuvre family: 50 scenes of each family's box, whole
envs on highway-env and on the numpy simulator, 20 s each.

The scenes are the falsifier's (`verification.families`: a point drawn uniformly from the
family's box, the family's scenario overrides), with the episode lengthened to 20 s. The
ego drives with continuous actions (a random longitudinal command per step, no steering),
so that the comparison is about the simulators and the scripted HDVs, not the ego's MPC.
After every policy step the positions must agree within 1 cm and the crash flags exactly
(so the same collision events at the same steps), with the flip rule of
`test_sim_vs_highway`: a discrete decision (MOBIL's target lane, a lane assignment) that
comes out differently ends the comparison of that scene and is counted.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_sim_vs_highway import Outcome, Trajectory, compare, report

import marl_ribppo
from verification.families import family_names, get_family

SCRIPTED = [f for f in family_names() if f != "adversary"]
SCENES = 50
DURATION = 20.0  # [s]


def run_env(family: str, point: dict[str, float], simulator: str, seed: int, accels) -> Trajectory:
    fam = get_family(family)
    overrides = fam.overrides(point)
    overrides["duration"] = DURATION
    overrides["ego"] = {**overrides.get("ego", {}), "action": "continuous"}
    env = marl_ribppo.parallel_env(fam.base_scenario, simulator=simulator, **overrides)
    env.reset(seed=seed)
    backend = env._backend
    frames = []

    def record() -> None:
        state = env.traffic_state()
        rows = range(state.n_vehicles)
        frames.append(
            (
                state.x,
                state.y,
                np.array([backend.speed(r) for r in rows]),
                state.ax,
                state.crashed,
                np.array([backend.target_lane(r) for r in rows]),
                np.asarray(state.lane),
            )
        )

    record()
    step = 0
    while env.agents:
        env.step({"ego_0": np.array([accels[step], 0.0], dtype=np.float32)})
        record()
        step += 1
    env.close()
    return Trajectory(*(np.array(column) for column in zip(*frames, strict=True)))


@pytest.mark.parametrize("family", SCRIPTED)
def test_a_scripted_family_matches_highway_env(family: str) -> None:
    fam = get_family(family)
    outcomes: list[Outcome] = []
    steps = 0
    for k in range(SCENES):
        rng = np.random.default_rng([SCRIPTED.index(family), k])
        point = fam.from_unit(rng.random(fam.ndim))
        accels = rng.uniform(-0.5, 0.5, size=int(DURATION * 2) + 1)
        runs = {sim: run_env(family, point, sim, 1000 + k, accels) for sim in ("highway", "numpy")}
        assert runs["highway"].x.shape == runs["numpy"].x.shape, f"{family} scene {k}: lengths"
        outcomes.append(compare(runs["highway"], runs["numpy"], f"{family} scene {k}"))
        steps += runs["highway"].x.shape[0] - 1
    report(family, outcomes)
    assert steps >= SCENES * 10  # the scenes ran, most of them well past the manoeuvre
