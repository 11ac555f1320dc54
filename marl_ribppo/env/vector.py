"""`BatchedVectorEnv`: the ego's Gymnasium view of B scenes that share one batched simulator.

A `gymnasium.vector.SyncVectorEnv` (same-step autoreset) whose sub-envs run on the numpy
simulator (``simulator = "numpy"``) and share one `marl_ribppo.sim.BatchSim`: each sub-env's
scene is one row of the batch (`marl_ribppo.sim.SceneBackend`). A step runs every sub-env's
`HighwayParallelEnv.step_begin` (actions checked, the ego's stack and the HDV policies
give their commands), then the frames of all B scenes in one vectorised call, then every
sub-env's ``step_end`` (risk, reward, observation, info) and the autoreset of the sub-envs
whose episode ended. Between the two halves the ego MPCs of all sub-envs are solved in one
call (`marl_ribppo.mpc.solve_many`): one batched interior-point solve for all scenes with
``[mpc] solver = "ipm"``, one OSQP solve each with the default ``"osqp"``. After the
frames the scenes' states, selections, risks and kinematics observations are computed for
the whole batch at once (`stage_scenes`), float for float what each sub-env computes
alone; everything else a sub-env computes is its own, so the results are those of a
`SyncVectorEnv` of the same envs stepped one by one on their own
`marl_ribppo.sim.NumpyBackend` (tests/env/test_vector_env.py checks it step for step).

The sub-envs must all be built from one scenario road (lanes, lane width, length, speed
limit, simulation frequency, frames per step, vehicle count). Their outermost layer must
offer ``step_begin`` / ``step_end``: `marl_ribppo.env.gym_env.EgoHighwayEnv` does, and so
does the trainer's `marl_ribppo.ppo.envs.EpisodeMetrics` wrapper. ``reconfigure`` is not
supported on a batched sub-env (the batch is sized for one road and one vehicle count).

    >>> from marl_ribppo.env.vector import batched_vector_env
    >>> envs = batched_vector_env("normal", num_envs=8, seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import SyncVectorEnv
from gymnasium.vector.utils import concatenate, iterate

from marl_ribppo.ego_stack import solve_pending
from marl_ribppo.env.parallel import HighwayParallelEnv, StagedMeasure, check_seed
from marl_ribppo.risk.fields import RiskParams, vehicle_risks_batch
from marl_ribppo.scenario import ScenarioConfig
from marl_ribppo.selection import keep_surrounding
from marl_ribppo.sim import BatchSim, SceneBackend
from marl_ribppo.state import TrafficBatch


def batch_key(config: ScenarioConfig) -> tuple[Any, ...] | None:
    """What the scenes of one batch must share: the road, the clocks and the vehicle count
    (None off the numpy simulator, which cannot batch)."""
    if config.simulator != "numpy":
        return None
    return (
        config.lane_count,
        config.lane_width,
        config.road_length,
        config.speed_limit,
        config.simulation_frequency,
        config.frames_per_step,
        len(config.hdv),
    )


def batch_for(config: ScenarioConfig, scenes: int) -> BatchSim:
    """A `BatchSim` of ``config``'s road with room for ``scenes`` scenes of its vehicles,
    each to be filled by its env's reset (`join_batch`)."""
    sim = BatchSim(
        config.lane_count,
        config.lane_width,
        config.road_length,
        config.speed_limit,
        config.simulation_frequency,
    )
    sim.allocate(scenes, 1 + len(config.hdv))
    return sim


def join_batch(env: HighwayParallelEnv, sim: BatchSim, b: int) -> None:
    """Make ``env`` scene ``b`` of ``sim`` from its next reset on, its MPC solve left to
    whoever steps the batch (`finish_step_begins`)."""
    env.use_backend(SceneBackend(sim, b))
    env.defer_mpc = True


def new_batch(pars: Sequence[HighwayParallelEnv]) -> BatchSim:
    """A `BatchSim` of the first env's road with one scene per env of ``pars``, env ``b``
    joined as scene ``b`` (`join_batch`); the envs must share a `batch_key`."""
    sim = batch_for(pars[0].config, len(pars))
    for b, par in enumerate(pars):
        join_batch(par, sim, b)
    return sim


def step_scenes(
    sim: BatchSim,
    envs: Sequence[Any],
    pars: Sequence[HighwayParallelEnv],
    actions: Sequence[Any],
    frames_per_step: int,
) -> list[Any]:
    """One policy step of the scenes of ``sim`` that ``envs`` drive (objects with
    ``step_begin(action)`` / ``step_end()``, ``pars`` their PettingZoo envs): every env's
    first half, their ego MPCs solved in one call, the frames of every scene of ``sim`` (a
    scene no env here drives runs on, unread), every env's second half, whose outputs are
    returned in order."""
    for env, action in zip(envs, actions, strict=True):
        env.step_begin(action)
    finish_step_begins(pars)
    sim.step_frames(frames_per_step)
    stage_scenes(sim, pars)
    return [env.step_end() for env in envs]


STAGE_MIN_SCENES = 4
"""Fewest envs for which `stage_scenes` measures the batch at once: below it each env's
own per-scene code is faster (both give the same floats)."""


def stage_scenes(sim: BatchSim, pars: Sequence[HighwayParallelEnv]) -> None:
    """Measure the scenes of ``pars`` (envs of ``sim`` between the frames and ``step_end``)
    all at once and stage each env's share (`HighwayParallelEnv.stage_step_end`): one
    `BatchSim.snapshot`, one selection mask (`keep_surrounding`), the egos' risks once per
    risk configuration among the envs and their kinematics observations once per
    observation configuration. Each staged value is the float the env's own code computes
    for its scene alone (tests/env/test_vector_env.py steps both side by side)."""
    if len(pars) < STAGE_MIN_SCENES:
        return
    batch = sim.snapshot()
    keep = keep_surrounding(batch)
    done: list[tuple[Any, np.ndarray]] = []
    for par in pars:
        backend = par.backend
        if not isinstance(backend, SceneBackend) or backend.sim is not sim:
            raise ValueError("stage_scenes: an env that is not a scene of this batch")
        config = par.config
        b = backend.b
        risks = _once(done, config.risk, _risk_sums, batch, config.risk, keep)
        ego_kinematics = None
        if config.ego.observation == "kinematics":
            observer = par.kinematics_observer
            ego_kinematics = _once(done, observer.config, observer.observe_batch, batch)[b]
        par.stage_step_end(
            StagedMeasure(
                state=batch.scene(b),
                keep=keep[b],
                risk=float(risks[b]),
                ego_kinematics=ego_kinematics,
            )
        )


def _risk_sums(batch: TrafficBatch, params: RiskParams, keep: np.ndarray) -> np.ndarray:
    """Each scene's ego risk, shape (B,): its row of `vehicle_risks_batch`, summed."""
    return vehicle_risks_batch(batch, params, keep).sum(axis=1)


def _once(
    done: list[tuple[Any, np.ndarray]], key: Any, compute: Callable[..., np.ndarray], *args: Any
) -> np.ndarray:
    """``compute(*args)`` for ``key``, computed once per distinct key: equal keys (a frozen
    configuration, usually the very object an earlier env had) share it."""
    for known, value in done:
        if known is key or (type(known) is type(key) and known == key):
            return value
    value = compute(*args)
    done.append((key, value))
    return value


def finish_step_begins(envs: Sequence[HighwayParallelEnv]) -> None:
    """Complete the `HighwayParallelEnv.step_begin` of every env of a batch: the MPC solves
    they wait for in one call (`marl_ribppo.ego_stack.solve_pending`), each env given its result."""
    pending = [env for env in envs if env.mpc_request is not None]
    if not pending:
        return
    results = solve_pending([env.ego_stack for env in pending])
    for env, result in zip(pending, results, strict=True):
        env.step_begin_finish(result)


def _parallel_of(env: gym.Env[Any, Any]) -> Any:
    par = getattr(env.unwrapped, "par_env", None)
    if par is None:
        raise TypeError(
            f"BatchedVectorEnv needs marl_ribppo ego envs (gym_env); got {type(env.unwrapped).__name__}"
        )
    return par


class BatchedVectorEnv(SyncVectorEnv):
    """B ego envs stepped in lockstep on one `BatchSim` (see the module docstring)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env[Any, Any]]], copy: bool = True):
        from gymnasium.vector import AutoresetMode

        super().__init__(env_fns, copy=copy, autoreset_mode=AutoresetMode.SAME_STEP)
        for env in self.envs:
            if not (hasattr(env, "step_begin") and hasattr(env, "step_end")):
                raise TypeError(
                    f"BatchedVectorEnv: the sub-env's outer layer {type(env).__name__} has no "
                    "step_begin/step_end; wrap gym_env only in wrappers that pass them on "
                    "(EpisodeMetrics does)"
                )
        pars = [_parallel_of(env) for env in self.envs]
        configs = [par.config for par in pars]
        not_numpy = [i for i, c in enumerate(configs) if c.simulator != "numpy"]
        if not_numpy:
            raise ValueError(
                f"BatchedVectorEnv steps the numpy simulator only; sub-envs {not_numpy} use "
                f"simulator = {configs[not_numpy[0]].simulator!r} (pass simulator='numpy')"
            )

        keys = [batch_key(c) for c in configs]
        differ = [i for i, key in enumerate(keys) if key != keys[0]]
        if differ:
            raise ValueError(
                "BatchedVectorEnv: every sub-env needs the same road, simulation frequency, "
                f"frames per step and vehicle count; sub-envs {differ} differ from sub-env 0"
            )
        self.frames_per_step = int(configs[0].frames_per_step)
        self.sim = new_batch(pars)
        self._pars = pars

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: Any = None
    ) -> tuple[Any, dict[str, Any]]:
        """Gymnasium's reset, the seed checked first: None, a non-negative integer (numpy
        integers too; scene ``i`` gets ``seed + i``), or one such seed (or None) per scene."""
        if seed is not None:
            if isinstance(seed, Sequence) and not isinstance(seed, str):
                if len(seed) != self.num_envs:
                    raise ValueError(
                        f"reset(seed=...): {len(seed)} seeds for {self.num_envs} scenes; give "
                        "one per scene, or one integer"
                    )
                seed = [check_seed(s) for s in seed]
            else:
                seed = check_seed(seed)
        return super().reset(seed=seed, options=options)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Every sub-env's step, the frames of all scenes in one call (module docstring)."""
        if self.closed:
            raise RuntimeError("BatchedVectorEnv.step after close(); build a new vector env")
        count = len(actions) if hasattr(actions, "__len__") else None
        if count != self.num_envs:
            got = "one scalar" if count is None else f"{count} actions"
            raise ValueError(
                f"step(actions): {got} for {self.num_envs} scenes; give one per scene "
                f"(shape ({self.num_envs},) for meta-actions)"
            )
        outputs = step_scenes(
            self.sim,
            self.envs,
            self._pars,
            list(iterate(self.action_space, actions)),
            self.frames_per_step,
        )
        additions: list[tuple[int, dict[str, Any]]] = []
        for i, (env, output) in enumerate(zip(self.envs, outputs, strict=True)):
            (
                self._env_obs[i],
                self._rewards[i],
                self._terminations[i],
                self._truncations[i],
                env_info,
            ) = output
            if self._terminations[i] or self._truncations[i]:
                additions.append((i, {"final_obs": self._env_obs[i], "final_info": env_info}))
                self._env_obs[i], env_info = env.reset()
            additions.append((i, env_info))
        infos = merge_infos(additions, self.num_envs)
        self._observations = concatenate(
            self.single_observation_space, self._env_obs, self._observations
        )
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            deepcopy(self._observations) if self.copy else self._observations,
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )


def merge_infos(
    additions: Sequence[tuple[int, Mapping[str, Any]]], num_envs: int
) -> dict[str, Any]:
    """The vector info of ``additions`` ((env index, info) pairs, in the order the envs
    gave them): what calling gymnasium's ``VectorEnv._add_info`` on each in turn builds,
    in one pass. Every key is an array over the envs (its dtype from the first value: a
    Python or numpy number its type, an array its dtype and shape, anything else an object
    array; ``final_obs`` always objects; a table merged the same way), paired with the
    boolean mask ``_key`` of the envs that gave it, in the order the keys first appear."""
    columns: dict[str, tuple[list[int], list[Any]]] = {}
    for i, info in additions:
        for key, value in info.items():
            column = columns.get(key)
            if column is None:
                columns[key] = ([i], [value])
            else:
                column[0].append(i)
                column[1].append(value)
    in_order = list(range(num_envs))
    out: dict[str, Any] = {}
    for key, (rows, values) in columns.items():
        first = values[0]
        kind = type(first)
        every = rows == in_order
        number = kind in (int, float, bool) or issubclass(kind, np.number)
        array: Any
        if key != "final_obs" and isinstance(first, dict):
            array = merge_infos(list(zip(rows, values, strict=True)), num_envs)
        elif every and number and len(set(map(type, values))) == 1:
            # every env in order with numbers of one type (the usual step): the array at
            # once, the values as the one-by-one assignment stores them
            array = np.array(values, dtype=kind)
        else:
            if key == "final_obs":
                array = np.full(num_envs, fill_value=None, dtype=object)
            elif number:
                array = np.zeros(num_envs, dtype=kind)
            elif isinstance(first, np.ndarray):
                array = np.zeros((num_envs, *first.shape), dtype=first.dtype)
            else:
                array = np.full(num_envs, fill_value=None, dtype=object)
            for i, value in zip(rows, values, strict=True):
                array[i] = value
        if every:
            mask = np.ones(num_envs, dtype=np.bool_)
        else:
            mask = np.zeros(num_envs, dtype=np.bool_)
            mask[rows] = True
        out[key] = array
        out[f"_{key}"] = mask
    return out


def batched_vector_env(
    scenario: Any = "normal",
    num_envs: int = 8,
    *,
    seed: int | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
) -> BatchedVectorEnv:
    """``num_envs`` ego envs of ``scenario`` on one batched numpy simulator.

    Sub-env ``i`` is ``gym_env(scenario, seed=seed + i, simulator="numpy", **overrides)``
    (``seed`` None: unseeded). Reset with ``seed=`` to reseed every sub-env.
    """
    from marl_ribppo.env.gym_env import gym_env

    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or not 1 <= num_envs <= 4096:
        raise ValueError(
            f"batched_vector_env: num_envs must be an integer in [1, 4096], got {num_envs!r}"
        )
    if overrides.get("simulator", "numpy") != "numpy":
        raise ValueError(
            f"batched_vector_env steps the numpy simulator only, got simulator="
            f"{overrides['simulator']!r} (use gymnasium's vector envs over gym_env for highway-env)"
        )
    overrides = {**overrides, "simulator": "numpy"}

    def thunk(i: int) -> Callable[[], gym.Env[Any, Any]]:
        return lambda: gym_env(
            scenario,
            seed=None if seed is None else seed + i,
            max_cycles=max_cycles,
            **overrides,
        )

    return BatchedVectorEnv([thunk(i) for i in range(num_envs)])
