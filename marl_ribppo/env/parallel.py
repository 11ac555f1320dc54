"""The multi-agent highway: a PettingZoo ``ParallelEnv`` whose agents are the ego and HDVs.

Agents
    ``ego_0`` always; ``hdv_<i>`` for every HDV ``i`` of the scenario whose policy is
    ``external`` (its row in `TrafficState` is ``i + 1``, so names stay stable whichever
    HDVs are agents). Other HDVs are driven by their scripted or learned policy.

Actions
    ``Discrete(5)`` meta-actions (`marl_ribppo.Action`) by default, or a normalised
    ``Box(-1, 1, (2,))`` (acceleration in [-5, 5] m/s^2, steering in [-pi/4, pi/4] rad) for
    the ego (``ego.action = "continuous"``) or the HDV agents (``hdv_action``). The ego's
    meta-actions move the target speed (FASTER/SLOWER, by ``ego.speed_step`` from the
    current target or, with ``ego.speed_step_from = "speed"``, from the ego's speed) and the
    target lane of a longitudinal MPC (cvxpy, re-solved each policy step) and of
    highway-env's lane controller; a continuous ego action bypasses the MPC.

Observations
    A flat float32 kinematics vector per agent (see `marl_ribppo.observations`).

Rewards, terminations, truncations
    The ego's reward is R_t = r_s + r_st + r_e + r_a (`marl_ribppo.reward`), its components in
    ``infos["ego_0"]["rewards"]`` (an array in ``REWARD_COMPONENTS`` order); an HDV agent gets the same safety, efficiency (towards
    the road's speed limit) and constant terms, without the risk term. A crashed vehicle is terminated, leaves ``agents``
    after that step, and stays on the road as a stopped obstacle. The ego leaving the road
    (its centre beyond an outer lane's edge, which only a continuous ego can do) is a crash
    too, into the road's barrier: it ends the episode with the collision penalty, counts as a
    collision in ``episode_summary()``, and the ego's info has ``crashed`` and ``off_road``
    True (the `TrafficState`'s ``crashed`` stays the simulator's collision flag). The ego reaching
    ``goal_distance`` is a termination with ``infos["ego_0"]["goal_reached"] = True``.
    When the ego terminates every other agent is truncated; ``duration`` or ``max_cycles``
    running out truncates everyone.

Determinism
    Every random draw comes from one generator seeded by ``reset(seed=...)`` (or by the
    constructor's ``seed`` for the first reset without one): same seed, same trajectory.

Simulator
    The scenario key ``simulator`` picks the `Backend`: ``"highway"`` (highway-env's
    vehicles, `marl_ribppo.env.highway.HighwayBackend`, the reference) or ``"numpy"``
    (`marl_ribppo.sim.NumpyBackend`); both give the same observations, rewards and infos
    (tests/env/test_numpy_simulator.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from marl_ribppo.actions import Action
from marl_ribppo.ego_stack import EgoStack
from marl_ribppo.env.backend import Backend, Spawn
from marl_ribppo.env.highway import HighwayBackend
from marl_ribppo.env.stats import EpisodeStats
from marl_ribppo.hdv import (
    EXTERNAL,
    Command,
    Control,
    HDVPolicy,
    IDMParams,
    LearnedPolicy,
    Meta,
    PolicyContext,
    make_policy,
    policy_names,
)
from marl_ribppo.mpc import MPCRequest, MPCResult
from marl_ribppo.observations import ImageObservation, KinematicsObservation
from marl_ribppo.reward import components_array, reward_components
from marl_ribppo.risk import vehicle_risks
from marl_ribppo.scenario import (
    ScenarioConfig,
    ScenarioError,
    least_plausible_offset,
    load_scenario,
)
from marl_ribppo.selection import select_surrounding
from marl_ribppo.shield import ShieldReason
from marl_ribppo.sim import NumpyBackend
from marl_ribppo.state import TrafficState

StepOutputs = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]
"""What `HighwayParallelEnv.step` returns: observations, rewards, terminations,
truncations and infos, each by agent name."""

EGO = "ego_0"
ACCEL_RANGE = 5.0  # [m/s^2] continuous actions map [-1, 1] to [-5, 5] (highway-env's range)
STEER_RANGE = math.pi / 4  # [rad] continuous actions map [-1, 1] to [-pi/4, pi/4]
STATE_FIELDS = 10  # columns of TrafficState.as_array()
SHIELD_REASONS = tuple(ShieldReason)
"""``infos["ego_0"]["shield_reason"]`` is an index into this tuple (0: OK), an int so that
tensor-based consumers can stack infos."""

HDVPolicySpec = str | Callable[[np.ndarray], Any] | LearnedPolicy | None


def check_seed(seed: Any) -> int | None:
    """A seed: None or a non-negative integer (numpy integers too; not bools or floats)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be a non-negative integer or None, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed}")
    return int(seed)


def hdv_agent_name(index: int) -> str:
    """Agent name of HDV ``index`` of the scenario (row ``index + 1``)."""
    return f"hdv_{index}"


@dataclass(frozen=True, eq=False)
class StagedMeasure:
    """One scene's measurements after a step's frames, computed by a batch driver for all
    the scenes of its batch at once (`HighwayParallelEnv.stage_step_end`)."""

    state: TrafficState
    """The scene's state (the backend's `traffic_state`)."""
    keep: NDArray[np.bool_]
    """`marl_ribppo.selection.keep_surrounding`'s row of the scene: the HDVs that count."""
    risk: float
    """The ego's risk: the scene's row of `marl_ribppo.risk.fields.vehicle_risks_batch`, summed."""
    ego_kinematics: np.ndarray | None
    """The ego's kinematics observation (None when the ego observes an image)."""


class HighwayParallelEnv(ParallelEnv[str, np.ndarray, Any]):
    """See the module docstring. Build it with `parallel_env`."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "marl_ribppo_highway_v0",
        "is_parallelizable": True,
        "render_fps": 2,
    }

    def __init__(
        self,
        scenario: str | ScenarioConfig | Mapping[str, Any] = "normal",
        *,
        hdv_policy: HDVPolicySpec = None,
        seed: int | None = None,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        config = load_scenario(scenario, **overrides)
        learned: LearnedPolicy | None = None
        if isinstance(hdv_policy, str):
            if hdv_policy not in policy_names():
                raise ScenarioError(
                    f"hdv_policy: unknown HDV policy {hdv_policy!r}; known: {', '.join(policy_names())}"
                )
            config = config.with_hdv_policy(hdv_policy)
        elif isinstance(hdv_policy, LearnedPolicy):
            learned = hdv_policy
        elif callable(hdv_policy):
            learned = LearnedPolicy(hdv_policy)
        elif hdv_policy is not None:
            raise TypeError(
                f"hdv_policy must be a policy name, a callable observation -> action, or None; "
                f"got {hdv_policy!r}"
            )
        if learned is not None:
            config = config.with_hdv_policy("idm")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        if max_cycles is not None and (
            isinstance(max_cycles, bool) or not isinstance(max_cycles, int) or max_cycles < 1
        ):
            raise ValueError(f"max_cycles must be a positive integer or None, got {max_cycles!r}")
        seed = check_seed(seed)

        self.config = config
        self.render_mode = render_mode
        self.max_cycles = max_cycles
        self._initial_seed = None if seed is None else int(seed)
        self._rng: np.random.Generator | None = None

        external = config.external_hdvs
        self.possible_agents = [EGO] + [hdv_agent_name(i) for i in external]
        self.agents: list[str] = []
        self._row = {EGO: 0} | {hdv_agent_name(i): i + 1 for i in external}
        self._learned = learned
        obs = KinematicsObservation(config.observation, config.lane_count, config.lane_width)
        self._observer = obs
        self._policies = self._make_policies(config)
        self._ego_image: ImageObservation | None = None
        if config.ego.observation != "kinematics":
            self._ego_image = ImageObservation(
                config.ego_raster, config.risk, config.lane_count, config.lane_width
            )
        self._observation_space = {
            a: (self._ego_image.space() if a == EGO and self._ego_image else obs.space())
            for a in self.possible_agents
        }
        self._action_space = {
            a: self._make_action_space(self.is_continuous(a)) for a in self.possible_agents
        }
        n = 1 + len(config.hdv)
        self.state_space = spaces.Box(-1e6, 1e6, shape=(n * STATE_FIELDS,), dtype=np.float32)
        self._backend: Backend = self._make_backend(config)
        self._ego = EgoStack(config)
        """The ego's stack: shield, target speed and lane, safety model, MPC."""
        self._renderer: Any = None
        self._state: TrafficState | None = None
        self._previous: TrafficState | None = None
        """The state before the step in progress (between `step_begin` and `step_end`)."""
        self._pending_commands: list[Command | None] | None = None
        self._staged: StagedMeasure | None = None
        """What a batch driver computed for the coming `step_end` (`stage_step_end`)."""
        self._kept = np.zeros(0, dtype=np.int64)
        """The HDVs the selection rule keeps in the current state (`_measure_ego`)."""
        self.defer_mpc = False
        """Whether `step_begin` leaves the ego's MPC solve to the caller (`mpc_request`,
        `step_begin_finish`), as a batched vector env does."""
        self._context: PolicyContext | None = None
        self._cycles = 0
        self._stats = EpisodeStats()
        self._closed = False

    def _make_policies(self, config: ScenarioConfig) -> dict[int, HDVPolicy]:
        """The scripted and learned HDV policies by row (agents have none)."""
        policies: dict[int, HDVPolicy] = {}
        learned = self._learned
        for i, hdv in enumerate(config.hdv):
            if hdv.policy == EXTERNAL:
                continue
            policies[i + 1] = (
                learned if learned is not None else make_policy(hdv.policy, hdv.params)
            )
        if learned is not None:
            learned.action_to_command = self._hdv_command
        for policy in policies.values():
            policy.check_observation(self._observer.shape)
        return policies

    @staticmethod
    def _make_backend(config: ScenarioConfig) -> Backend:
        """The scenario's ``simulator``: highway-env's objects, or `NumpyBackend`."""
        cls: type[HighwayBackend] | type[NumpyBackend] = (
            NumpyBackend if config.simulator == "numpy" else HighwayBackend
        )
        return cls(
            config.lane_count,
            config.lane_width,
            config.road_length,
            config.speed_limit,
            config.simulation_frequency,
        )

    @property
    def kinematics_observer(self) -> KinematicsObservation:
        """The kinematics observation of the env's agents (and of a kinematics ego)."""
        return self._observer

    @property
    def backend(self) -> Backend:
        """The simulator backend the env steps on."""
        return self._backend

    def use_backend(self, backend: Backend) -> None:
        """Simulate on ``backend`` from the next `reset` on (a batched vector env gives each
        of its envs one scene of its batch, `marl_ribppo.env.vector`)."""
        self._backend = backend
        self.agents = []
        self._state = None

    SAME_FOR_RECONFIGURE = (
        "lane_count",
        "lane_width",
        "simulation_frequency",
        "policy_frequency",
        "hdv_action",
        "observation",
        "mpc",
        "risk",
        "image",
        "shield",
    )
    """What `reconfigure` keeps: the compiled MPC, the shield and the observation builders
    depend on these (and on the ego's action, observation and front-gap setting)."""

    def reconfigure(
        self, scenario: str | ScenarioConfig | Mapping[str, Any], **overrides: Any
    ) -> None:
        """Use another scenario from the next `reset` on, keeping the compiled MPC and the
        observation builders (building an env costs about 0.15 s, mostly the MPC).

        The scenario must share the road geometry, the clocks, the observation, MPC, risk,
        image and shield settings, the ego's action, observation and front-gap setting, and
        the HDV agents (`SAME_FOR_RECONFIGURE`); the HDVs, their policies and spawns, the
        ego's spawn, the road's length and speed limit, the simulator, the duration and the
        goal may differ.
        Anything else is one `ScenarioError` (build a new env instead). ``state_space``
        follows the new number of HDVs.
        """
        config = load_scenario(scenario, **overrides)
        old = self.config
        differ = [k for k in self.SAME_FOR_RECONFIGURE if getattr(config, k) != getattr(old, k)]
        for key in ("action", "observation", "front_gap_constraint"):
            if getattr(config.ego, key) != getattr(old.ego, key):
                differ.append(f"ego.{key}")
        if config.external_hdvs != old.external_hdvs:
            differ.append("the HDV agents")
        if differ:
            raise ScenarioError(
                f"reconfigure: {config.name!r} differs from {old.name!r} in "
                f"{', '.join(differ)}; build a new env for it"
            )
        self._policies = self._make_policies(config)
        road = (config.road_length, config.speed_limit, config.simulator)
        if road != (old.road_length, old.speed_limit, old.simulator):
            if not isinstance(self._backend, HighwayBackend | NumpyBackend):
                raise ScenarioError(
                    f"reconfigure: {config.name!r} has another road or simulator, and this "
                    "env's scene is one of a batched vector env's; build a new vector env"
                )
            self._backend = self._make_backend(config)
        n = 1 + len(config.hdv)
        self.state_space = spaces.Box(-1e6, 1e6, shape=(n * STATE_FIELDS,), dtype=np.float32)
        self.config = config
        self._ego.config = config
        self.agents = []
        self._state = None

    # ------------------------------------------------------------------ spaces

    def is_continuous(self, agent: str) -> bool:
        if agent == EGO:
            return self.config.ego.action == "continuous"
        return self.config.hdv_action == "continuous"

    @staticmethod
    def _make_action_space(continuous: bool) -> spaces.Space[Any]:
        if continuous:
            return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        return spaces.Discrete(len(Action))

    @property
    def observation_spaces(self) -> dict[str, spaces.Space[Any]]:
        """Every possible agent's observation space (PettingZoo's ``ParallelEnv`` dict, which
        skrl's and other wrappers read)."""
        return dict(self._observation_space)

    @property
    def action_spaces(self) -> dict[str, spaces.Space[Any]]:
        """Every possible agent's action space (PettingZoo's ``ParallelEnv`` dict)."""
        return dict(self._action_space)

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        try:
            return self._observation_space[agent]
        except KeyError:
            raise KeyError(
                f"unknown agent {agent!r}; possible agents: {self.possible_agents}"
            ) from None

    def action_space(self, agent: str) -> spaces.Space[Any]:
        try:
            return self._action_space[agent]
        except KeyError:
            raise KeyError(
                f"unknown agent {agent!r}; possible agents: {self.possible_agents}"
            ) from None

    # ------------------------------------------------------------------ reset

    def _draw_hdv(self, i: int, ego_speed: float) -> tuple[float, float]:
        """HDV ``i``'s spawn position [m] and speed [m/s] from the episode's stream; with
        ``start = "plausible"`` drawn again while it would start ahead in the ego's lane
        inside the ego's fail-safe distance (`ScenarioConfig.start`)."""
        cfg = self.config
        hdv, rng = cfg.hdv[i], self._rng
        assert rng is not None
        check = cfg.start == "plausible" and hdv.lane == cfg.ego.lane
        for _ in range(MAX_DRAWS):
            offset, speed = float(rng.uniform(*hdv.x)), float(rng.uniform(*hdv.speed))
            if (
                not check
                or offset <= 0.0
                or offset >= least_plausible_offset(self._ego.safety, ego_speed, speed)
            ):
                return cfg.ego.x + offset, speed
        raise RuntimeError(
            f"hdv[{i}]: no plausible start in {MAX_DRAWS} draws of x {list(hdv.x)} m and speed "
            f"{list(hdv.speed)} m/s behind an ego at {ego_speed:.2f} m/s (start = 'plausible')"
        )

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode. ``options`` is accepted for the API; unknown keys are ignored."""
        seed = check_seed(seed)
        self._closed = False
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng(self._initial_seed)
        rng = self._rng
        cfg = self.config
        ego = cfg.ego
        spawns = [Spawn(ego.x, ego.lane, float(rng.uniform(*ego.speed)), _EGO_IDM, "ego")]
        agent_rows = {row for name, row in self._row.items() if name != EGO}
        for i, hdv in enumerate(cfg.hdv):
            x, speed = self._draw_hdv(i, spawns[0].speed)
            role = "agent" if i + 1 in agent_rows else "hdv"
            spawns.append(Spawn(x, hdv.lane, speed, hdv.idm, role))
        state = self._backend.reset(spawns, seed=int(rng.integers(2**31 - 1)))
        self._ego.reset(float(rng.uniform(*ego.desired_speed)))
        self._state = state
        self._previous = None
        self._pending_commands = None
        self._staged = None
        self._context = PolicyContext(
            rng=rng, policy_period=1.0 / cfg.policy_frequency, observe=self._observe_row
        )
        for row, policy in self._policies.items():
            policy.reset(state, row, self._context)
        self.agents = list(self.possible_agents)
        self._cycles = 0
        self._start_x = float(state.x[0])
        self._stats = EpisodeStats()
        self._measure_ego(state)
        observations = {a: self._observe(a, reset=True) for a in self.agents}
        infos = {a: self._info(a, state, goal=False) for a in self.agents}
        return observations, infos

    # ------------------------------------------------------------------ step

    def step(self, actions: Mapping[str, Any]) -> StepOutputs:
        """One policy step: validate, command, simulate, measure, observe (see the module doc)."""
        if self._closed:
            raise RuntimeError("step() after close(): call reset() to start a new episode")
        if self._state is None:
            raise RuntimeError("the episode has not started: call reset() first")
        if not self.agents:
            # A finished episode steps as a no-op with no agents, as PettingZoo envs do
            # (SuperSuit's black_death_v3 relies on it to detect the end); acting for an
            # agent that has left is still an error.
            if not isinstance(actions, Mapping):
                raise TypeError(
                    f"step(actions): actions must be a dict, got {type(actions).__name__}"
                )
            if any(self._row.get(name) is not None for name in actions):
                raise RuntimeError(
                    f"the episode is over; agents {sorted(actions)} have left: call reset()"
                )
            return {}, {}, {}, {}, {}
        self.step_begin(actions)
        self._backend.step_frames(self.config.frames_per_step)
        return self.step_end()

    def step_begin(self, actions: Mapping[str, Any]) -> None:
        """The first half of `step`: validate the actions and give every vehicle its command.

        `step` is ``step_begin``, the simulation frames, then `step_end`. A vector env whose
        envs share one batched simulator (`marl_ribppo.env.vector.BatchedVectorEnv`) calls
        ``step_begin`` on each, steps the frames of every scene at once, then `step_end` on
        each. Needs a live episode (a finished one steps only through `step`).
        """
        if self._state is None or not self.agents:
            raise RuntimeError("step_begin needs a live episode: call reset() first")
        self._validate_actions(actions)
        self._previous = self._state
        self._pending_commands = self._commands(self._state, actions)
        if self._ego.request is None or not self.defer_mpc:
            self.step_begin_finish()

    def stage_step_end(self, staged: StagedMeasure) -> None:
        """Hand the coming `step_end` what a batch driver computed for this env's scene of
        its batch, for all scenes at once, after the frames (`marl_ribppo.env.vector.stage_scenes`):
        the state, the selection, the risk and the ego's kinematics observation, each the
        value `step_end` would compute itself."""
        self._staged = staged

    def step_end(self) -> StepOutputs:
        """The second half of `step`, once the frames are simulated: measure, observe."""
        previous = self._previous
        if previous is None:
            raise RuntimeError("step_end without step_begin")
        self._previous = None
        staged, self._staged = self._staged, None
        new = self._backend.traffic_state() if staged is None else staged.state
        self._state = new
        self._cycles += 1
        self._measure(previous, new, staged)
        outputs = self._outputs(new, staged)
        if self.render_mode == "human":
            self.render()
        return outputs

    def _validate_actions(self, actions: Mapping[str, Any]) -> None:
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"step(actions): actions must be a dict from agent name to action, got "
                f"{type(actions).__name__}; e.g. {{'ego_0': 1}}"
            )
        for name in actions:
            if name not in self._row:
                raise ValueError(
                    f"action given for unknown agent {name!r}; possible agents: {self.possible_agents}"
                )
            if name not in self.agents:
                # Consumers that keep fixed-size batches (TorchRL's PettingZooWrapper) pass an
                # action for every agent: a departed agent's is checked, then ignored.
                self._check_departed_action(name, actions[name])
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(
                f"missing actions for live agents {missing}; every agent in env.agents acts each step"
            )

    def _check_departed_action(self, agent: str, action: Any) -> None:
        try:
            if self.is_continuous(agent):
                self._continuous(action, agent)
            else:
                self._discrete(action, agent)
        except ValueError as exc:
            raise ValueError(f"{exc} (the agent has left the episode: crashed or done)") from None

    def _commands(self, state: TrafficState, actions: Mapping[str, Any]) -> list[Command | None]:
        """Every row's command: the agents' actions (the ego's through its stack), then the
        scripted and learned policies'."""
        self._ego.clear_step()
        commands: list[Command | None] = [None] * state.n_vehicles
        for agent in self.agents:
            row = self._row[agent]
            if agent == EGO:
                commands[0] = self._ego_command(state, actions[agent])
            else:
                commands[row] = self._hdv_command(actions[agent], agent)
        assert self._context is not None
        for row, policy in self._policies.items():
            commands[row] = policy.command(state, row, self._context)
        return commands

    def _measure(
        self, previous: TrafficState, new: TrafficState, staged: StagedMeasure | None = None
    ) -> None:
        """The episode statistics and the ego's risk and rewards after a step."""
        stats = self._stats
        stats.steps += 1
        stats.speed_sum += float(new.vx[0])
        if new.lane[0] != previous.lane[0]:
            stats.lane_changes += 1
            if self.is_continuous(EGO):
                self._lane_change_started = True
        stats.collisions += int(new.crashed[0] and not previous.crashed[0])
        if not stats.off_road and new.off_road(0):  # into the barrier (module docstring)
            stats.off_road = True
            stats.collisions += int(not new.crashed[0])
        self._measure_ego(new, staged)
        if self._risk > self.config.risk_threshold:
            stats.risky_time += 1.0 / self.config.policy_frequency
        distance = float(new.x[0]) - self._start_x
        goal = self.config.goal_distance > 0 and distance >= self.config.goal_distance
        stats.goal_reached = bool(goal)

    def _outputs(self, new: TrafficState, staged: StagedMeasure | None = None) -> StepOutputs:
        """Observations, rewards, terminations, truncations and infos of the live agents;
        the agents that are done leave."""
        live = list(self.agents)
        goal = self._stats.goal_reached
        terminations = {a: bool(new.crashed[self._row[a]]) for a in live}
        if EGO in live and (goal or self._stats.off_road):
            terminations[EGO] = True
        ego_done = terminations.get(EGO, False)
        out_of_time = new.time >= self.config.duration - 1e-9 or (
            self.max_cycles is not None and self._cycles >= self.max_cycles
        )
        truncations = {a: (not terminations[a]) and (ego_done or out_of_time) for a in live}
        observations = {a: self._observe(a, staged=staged) for a in live}
        rewards = {a: self._reward(new, self._row[a]) for a in live}
        infos = {a: self._info(a, new, goal=goal) for a in live}
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _ego_crashed(self, state: TrafficState) -> bool:
        """The simulator's collision flag, or the ego has left the road (module docstring)."""
        return bool(state.crashed[0]) or self._stats.off_road

    def _measure_ego(self, state: TrafficState, staged: StagedMeasure | None = None) -> None:
        """The ego's risk, surrounding count and reward components of ``state``.

        One run of the selection rule serves the risk (summed over the kept HDVs), the
        count the balanced reward reads and the risk image (``staged``: the batch's).
        """
        if staged is None:
            kept = select_surrounding(state)
            self._risk = float(vehicle_risks(state, self.config.risk, kept=kept).sum())
        else:
            kept = np.flatnonzero(staged.keep).astype(np.int64)
            self._risk = staged.risk
        self._kept = kept
        self._n_surrounding = int(kept.size)
        self._rewards = reward_components(
            float(state.vx[0]),
            self._ego.desired_speed,
            self._ego_crashed(state),
            self._ego.lane_change_started,
            self._risk,
            self.config.reward,
        )

    def _ego_command(self, state: TrafficState, action: Any) -> Command | None:
        if self.is_continuous(EGO):
            a = self._continuous(action, EGO)
            return Control(ACCEL_RANGE * a[0], STEER_RANGE * a[1])
        meta = self._discrete(action, EGO)
        target_lane = self._backend.target_lane(0)
        speed = self._backend.speed(0)
        return self._ego.begin(state, meta, target_lane, speed, self._stats)

    @property
    def mpc_request(self) -> MPCRequest | None:
        """The ego's MPC solve this step still waits for (between `step_begin` and
        `step_begin_finish` when the MPC is deferred), None if none."""
        return self._ego.mpc_request

    @property
    def ego_stack(self) -> EgoStack:
        """The ego's stack (`marl_ribppo.ego_stack.EgoStack`)."""
        return self._ego

    def step_begin_finish(self, result: MPCResult | None = None) -> None:
        """Complete `step_begin`: the ego's command from its MPC ``result`` (solved here when
        None), then every vehicle's command to the simulator.

        `step_begin` calls it itself unless the env's MPC solves are deferred
        (``defer_mpc``): a `marl_ribppo.env.vector.BatchedVectorEnv` solves the MPCs of all
        its envs in one call (`marl_ribppo.ego_stack.finish_all`) and hands each its result.
        """
        commands = self._pending_commands
        if commands is None:
            raise RuntimeError("step_begin_finish without step_begin")
        if self._ego.request is not None:
            commands[0] = self._ego.finish(result, self._stats)
        self._pending_commands = None
        self._backend.apply(commands)

    def _hdv_command(self, action: Any, agent: str = "learned HDV") -> Command:
        if self.config.hdv_action == "continuous":
            a = self._continuous(action, agent)
            return Control(ACCEL_RANGE * a[0], STEER_RANGE * a[1])
        return Meta(self._discrete(action, agent))

    @staticmethod
    def _discrete(action: Any, agent: str) -> Action:
        """A meta-action from an integral scalar of any numeric type (a Python int, a numpy
        integer, a 0-d integer array or tensor, as SB3, SuperSuit and TorchRL pass them),
        an `Action` or its name; a float, a bool or an array with a shape raises."""
        value = action
        if hasattr(value, "ndim") and hasattr(value, "shape") and not isinstance(value, np.generic):
            if value.ndim != 0:
                raise ValueError(
                    f"invalid action for {agent}: expected one integer meta-action (an int, a "
                    f"numpy integer or a 0-d array), got an array of shape {tuple(value.shape)}"
                )
            value = value.item()
        if isinstance(value, bool | np.bool_ | float | np.floating):
            raise ValueError(
                f"invalid action for {agent}: expected an integer meta-action, got {action!r}"
            )
        try:
            return Action.parse(value)
        except ValueError as exc:
            raise ValueError(f"invalid action for {agent}: {exc}") from None

    @staticmethod
    def _continuous(action: Any, agent: str) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(
                f"invalid action for {agent}: expected (acceleration, steering) in [-1, 1]^2, got {action!r}"
            ) from None
        if a.shape == (2,):
            accel, steer = a.tolist()  # Python floats: cheaper to check than numpy's calls
            if (
                math.isfinite(accel)
                and math.isfinite(steer)
                and abs(accel) <= 1.0 + 1e-6
                and abs(steer) <= 1.0 + 1e-6
            ):
                return np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's floats
        raise ValueError(
            f"invalid action for {agent}: expected (acceleration, steering) in [-1, 1]^2, got {action!r}"
        )

    # ------------------------------------------------------------------ outputs

    def _observe(
        self, agent: str, reset: bool = False, staged: StagedMeasure | None = None
    ) -> np.ndarray:
        """The agent's observation of the current state (advances the ego's frame stack)."""
        assert self._state is not None
        if agent == EGO and self._ego_image is not None:
            if reset:
                return self._ego_image.reset(self._state, self._kept)
            return self._ego_image.push(self._state, self._kept)
        if agent == EGO and staged is not None and staged.ego_kinematics is not None:
            return staged.ego_kinematics
        return self._observer.observe(self._state, self._row[agent])

    def _observe_row(self, row: int) -> np.ndarray:
        """Kinematics observation of any row (learned HDV policies read it)."""
        assert self._state is not None
        return self._observer.observe(self._state, row)

    def _reward(self, state: TrafficState, row: int) -> float:
        if row == 0:
            return float(self._rewards["total"])
        parts = reward_components(
            float(state.vx[row]),
            self.config.speed_limit,
            bool(state.crashed[row]),
            False,
            0.0,
            self.config.reward,
        )
        return float(parts["total"])

    def _info(self, agent: str, state: TrafficState, goal: bool) -> dict[str, Any]:
        row = self._row[agent]
        info: dict[str, Any] = {
            "speed": float(state.vx[row]),
            "lane": int(state.lane[row]),
            "crashed": bool(state.crashed[row]),
            "time": float(state.time),
        }
        if agent == EGO:
            info.update(
                crashed=self._ego_crashed(state),
                off_road=self._stats.off_road,
                distance=float(state.x[0]) - self._start_x,
                goal_reached=bool(goal),
                target_speed=float(self._ego.target_speed),
                desired_speed=float(self._ego.desired_speed),
                mpc_fallback=bool(self._ego.mpc_fallback),
                target_lane=self.ego_target_lane(),
                risk=float(self._risk),
                n_surrounding=self._n_surrounding,
                rewards=components_array(self._rewards),
                reward_raw=float(self._rewards["total"]),
                lane_change_started=bool(self._ego.lane_change_started),
                shield_intervened=self._ego.shield_reason is not ShieldReason.OK,
                shield_reason=SHIELD_REASONS.index(self._ego.shield_reason),
                executed_action=-1 if self._ego.executed is None else int(self._ego.executed),
                shield_miss=bool(self._ego.shield_miss),
                rss_margin=min(float(self._ego.rss_margin), RSS_MARGIN_CAP),
            )
            shield = self._ego.shield
            if self.config.shield.mode == "mask" and shield is not None:
                target = self._backend.target_lane(0)
                info["action_mask"] = shield.mask(state, target_lane=target).astype(np.int8)
        else:
            # The ego's keys with neutral values, so that every agent's info has one
            # structure (consumers that group agents stack them: TorchRL, skrl).
            info.update(self._neutral_info(row))
        return info

    def _neutral_info(self, row: int) -> dict[str, Any]:
        """The ego's info keys for an HDV agent, each at a neutral value (docs/environment.md,
        "Infos")."""
        neutral: dict[str, Any] = {
            "off_road": False,
            "distance": 0.0,
            "goal_reached": False,
            "target_speed": 0.0,
            "desired_speed": 0.0,
            "mpc_fallback": False,
            "target_lane": -1,
            "risk": 0.0,
            "n_surrounding": 0,
            "rewards": np.zeros_like(components_array(self._rewards)),
            "reward_raw": 0.0,
            "lane_change_started": False,
            "shield_intervened": False,
            "shield_reason": SHIELD_REASONS.index(ShieldReason.OK),
            "executed_action": -1,
            "shield_miss": False,
            "rss_margin": RSS_MARGIN_CAP,
        }
        if self.config.shield.mode == "mask" and self._ego.shield is not None:
            neutral["action_mask"] = np.ones(len(Action), dtype=np.int8)  # nothing vetoed
        return neutral

    def ego_target_lane(self) -> int:
        """The lane the ego's lane controller is heading for (the shield checks against it);
        it differs from ``traffic_state().lane[0]`` while a lane change is under way."""
        return self._backend.target_lane(0)

    def traffic_state(self) -> TrafficState:
        """The current `TrafficState` (row 0 the ego, rows i + 1 the scenario's HDVs)."""
        if self._state is None:
            raise RuntimeError("call reset() before traffic_state()")
        return self._state

    def state(self) -> np.ndarray:
        """Global state: `TrafficState.as_array()` flattened (10 columns per vehicle)."""
        return self.traffic_state().as_array().reshape(-1).astype(np.float32)

    def episode_summary(self) -> dict[str, Any]:
        """Metrics of the episode so far (distance, speeds, collisions, lane changes)."""
        state = self.traffic_state()
        return self._stats.summary(
            time=float(state.time), distance=float(state.x[0]) - self._start_x
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import warnings

            warnings.warn(
                "render() called with render_mode=None; pass render_mode='rgb_array'", stacklevel=2
            )
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from marl_ribppo.env.render import Renderer

            self._renderer = Renderer(self.render_mode)
        frame = self._renderer.draw(self._backend)  # the renderer belongs to the backend
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Release the renderer; the env steps no more (`reset` opens it again)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._closed = True


MAX_DRAWS = 1000
"""Draws of one HDV's spawn before a ``start = "plausible"`` reset gives up."""
RSS_MARGIN_CAP = 1000.0
"""[m] The info's ``rss_margin`` is capped here (also its value with no vehicle ahead or
the safety model off): infos stay finite for consumers that stack and average them."""
_EGO_IDM = IDMParams()  # unused while the ego is MPC-driven; highway-env needs one


def parallel_env(
    scenario: str | ScenarioConfig | Mapping[str, Any] = "normal",
    *,
    hdv_policy: HDVPolicySpec = None,
    seed: int | None = None,
    max_cycles: int | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> HighwayParallelEnv:
    """The multi-agent highway as a PettingZoo ``ParallelEnv``.

    ``scenario`` is a shipped name (`marl_ribppo.list_scenarios`), a path to a TOML file,
    or a `ScenarioConfig`; ``overrides`` are scenario keys validated like the file.
    ``hdv_policy`` replaces every HDV's policy: ``"external"`` makes them all agents,
    ``"idm"`` leaves ``ego_0`` the only agent, a callable drives them all as a learned
    policy. ``seed`` seeds the first ``reset()`` that gets none.
    """
    return HighwayParallelEnv(
        scenario,
        hdv_policy=hdv_policy,
        seed=seed,
        max_cycles=max_cycles,
        render_mode=render_mode,
        **overrides,
    )
