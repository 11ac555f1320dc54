"""The egos other components drive: the scripted greedy ego, or a trained run's greedy policy.

Falsification campaigns test them, and the learned adversary trains against them.

``greedy`` (the default) asks for FASTER at every step and for a lane change whenever an
adjacent lane looks better, so that every check of the shield is exercised: lane keeping
(FASTER towards a slower vehicle), target gap and lane-change risk (lane changes next to
other traffic). A lane's value is the gap to its nearest vehicle ahead of the ego (capped at
``horizon``, an empty lane counting as ``horizon`` at the road's top speed) plus
``speed_weight`` times that vehicle's speed advantage over the ego; the ego asks for the
adjacent lane with the highest value when it beats its own lane's by ``lane_margin``. No
new lane change is asked for while one is under way.

A run directory (``marl-ribppo train`` output) drives the ego with the run's greedy policy
(`marl_ribppo.ppo.policy.load_policy`): the env gets the run's observation overrides
(image type, frame stack, continuous actions for DDPG).

The shield switch (`shield_overrides`): ``on`` puts the safety shield (mode ``replace`` for
the scripted ego and the Stable-Baselines3 baselines, ``mask`` for our PPO variants, whose
policies read the mask) and the MPC's front-gap constraint into the ego's stack; ``off``
removes both, so the stack is really weakened.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.config import ConfigError, check_bounds, param
from marl_ribppo.selection import NO_VEHICLE, neighbours
from marl_ribppo.state import TrafficState
from marl_ribppo.vehicle import MAX_SPEED

GREEDY = "greedy"
FASTER = "faster"
RANDOM = "random"
SCRIPTED = (GREEDY, FASTER, RANDOM)
"""The scripted egos by name (besides run directories and ``recorded``)."""
SHIELD_SWITCH = ("on", "off")


@dataclass(frozen=True)
class GreedyParams:
    """Parameters of the greedy scripted ego."""

    horizon: float = param(150.0, lo=1.0, hi=1000.0, unit="m")
    """Gap at which a lane counts as empty [m]."""
    speed_weight: float = param(2.0, lo=0.0, hi=20.0, unit="s")
    """Value of a front vehicle's speed advantage [m per m/s]."""
    lane_margin: float = param(10.0, lo=0.0, hi=500.0, unit="m")
    """How much better an adjacent lane must look to change into it [m]."""

    def __post_init__(self) -> None:
        check_bounds(self, "greedy")


def lane_value(state: TrafficState, lane: int, params: GreedyParams | None = None) -> float:
    """The greedy ego's value of ``lane`` [m]: front gap plus weighted speed advantage."""
    p = params or GreedyParams()
    front, _ = neighbours(state, lane, 0)
    v0 = float(state.vx[0])
    if front == NO_VEHICLE:
        return p.horizon + p.speed_weight * (MAX_SPEED - v0)
    gap = float(state.x[front] - state.x[0] - 0.5 * (state.length[front] + state.length[0]))
    if gap >= p.horizon:
        return p.horizon + p.speed_weight * (MAX_SPEED - v0)
    return gap + p.speed_weight * (float(state.vx[front]) - v0)


def greedy_action(
    state: TrafficState, target_lane: int | None = None, params: GreedyParams | None = None
) -> Action:
    """The greedy ego's meta-action (module docstring); ``target_lane`` as for the shield."""
    p = params or GreedyParams()
    lane = int(state.lane[0])
    if target_lane is not None and int(target_lane) != lane:
        return Action.FASTER  # a lane change is under way
    own = lane_value(state, lane, p)
    best, best_value = Action.FASTER, own + p.lane_margin
    for action, other in ((Action.LANE_LEFT, lane - 1), (Action.LANE_RIGHT, lane + 1)):
        if 0 <= other < state.lane_count:
            value = lane_value(state, other, p)
            if value > best_value:
                best, best_value = action, value
    return best


class EgoDriver(Protocol):
    """What drives the ego in an evaluation."""

    name: str

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        """Scenario overrides that set up this ego's stack with the shield on or off (and
        the MPC's front-gap constraint with it, unless ``front_gap`` says otherwise)."""
        ...

    def reset(self) -> None: ...

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> Any:
        """The ego's proposed action for this step."""
        ...


def _check_shield(shield: str, name: str = "shield") -> bool:
    if shield not in SHIELD_SWITCH:
        raise ConfigError(f"{name}: must be 'on' or 'off', got {shield!r}")
    return shield == "on"


def shield_overrides(
    shield: str, mode_on: str = "replace", front_gap: str | None = None
) -> dict[str, Any]:
    """The shield mode and the MPC's front-gap constraint for ``shield`` = on / off; the
    gap constraint follows the shield unless ``front_gap`` (on / off) is given."""
    from marl_ribppo.scenario import safety_overrides

    on = _check_shield(shield)
    gap = on if front_gap is None else _check_shield(front_gap, "front_gap")
    return safety_overrides(mode_on if on else "off", front_gap=gap)


class GreedyEgo:
    """The scripted greedy ego (module docstring)."""

    name = GREEDY

    def __init__(self, params: GreedyParams | None = None) -> None:
        self.params = params or GreedyParams()

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        return shield_overrides(shield, "replace", front_gap)

    def reset(self) -> None:
        pass

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> int:
        return int(greedy_action(state, target_lane, self.params))


class FasterEgo:
    """An ego that proposes FASTER at every step: what the stack alone makes of the most
    insistent proposal (every lane-keeping check is exercised, no lane change asked for)."""

    name = FASTER

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        return shield_overrides(shield, "replace", front_gap)

    def reset(self) -> None:
        pass

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> int:
        return int(Action.FASTER)


class RandomEgo:
    """An ego that proposes one of the five meta-actions uniformly at random each step.

    The stream is seeded by ``seed`` and the episode's initial state (positions and speeds
    rounded to 1 mm and 1 mm/s), so an evaluation replays exactly and different scenes get
    different streams.
    """

    name = RANDOM

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self._rng: np.random.Generator | None = None

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        return shield_overrides(shield, "replace", front_gap)

    def reset(self) -> None:
        self._rng = None

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> int:
        if self._rng is None:
            import zlib

            scene = np.round(np.concatenate([state.x, state.y, state.vx]), 3)
            self._rng = np.random.default_rng([self.seed, zlib.crc32(scene.tobytes())])
        return int(self._rng.integers(len(Action)))


class RunEgo:
    """A trained run's greedy policy (its own observation overrides)."""

    def __init__(self, run_dir: str | Path) -> None:
        from marl_ribppo.ppo.config import load_run_config
        from marl_ribppo.ppo.policy import load_policy

        path = Path(run_dir)
        self.name = str(path)
        self.config = load_run_config(path)
        self.policy = load_policy(path, self.config)

    @property
    def continuous(self) -> bool:
        return bool(self.config.variant.continuous)

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        from marl_ribppo.ppo.evaluate import eval_overrides

        on = _check_shield(shield)
        if front_gap is not None:
            _check_shield(front_gap, "front_gap")
        if on and self.continuous:
            raise ConfigError(
                f"ego {self.name}: a continuous-action policy ({self.config.algo}) cannot run "
                "with the shield, which checks meta-actions; use --shield off"
            )
        overrides = eval_overrides(self.config, shield, front_gap)
        overrides.pop("simulator", None)  # the scene's setting, not the ego's stack
        return overrides

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> Any:
        action = self.policy.act(obs, info)
        if isinstance(action, np.ndarray) and action.size == 1:
            return int(action.reshape(()).item())
        return action

    @property
    def batches(self) -> bool:
        """Whether `act_batch` runs one forward pass for many episodes (our greedy PPO
        policies; the Stable-Baselines3 baselines act one by one)."""
        return callable(getattr(self.policy, "act_batch", None))

    def act_batch(self, obs: list[Any], infos: list[dict[str, Any]]) -> list[Any]:
        """The actions of several episodes at once, each the one `act` gives."""
        return list(self.policy.act_batch(obs, infos))  # type: ignore[attr-defined]


@functools.lru_cache(maxsize=4)
def _run_ego(path: str) -> RunEgo:
    import torch

    torch.set_num_threads(1)  # one evaluation per process: no oversubscription, same sums
    return RunEgo(path)


RECORDED = "recorded"


class RecordedEgo:
    """An ego replaying recorded proposals, then the greedy script once they stop applying.

    A counterexample found against a trained ego keeps that ego's proposed and executed
    meta-actions (``ego_actions`` of the replay file), so that it replays without the
    trained checkpoint. At each step the recorded proposal is checked with the episode's
    shield: while the shield executes what it executed when the file was recorded, the
    recorded proposal stands; from the first step where it decides otherwise (a changed
    rule), the ego is the greedy script for the rest of the episode (its recorded future
    no longer describes this episode).
    """

    name = RECORDED

    def __init__(self, proposed: list[int], executed: list[int], shield: Any = None) -> None:
        if len(proposed) != len(executed):
            raise ConfigError(
                f"ego_actions: {len(proposed)} proposed and {len(executed)} executed actions"
            )
        self.proposed = [int(a) for a in proposed]
        self.executed = [int(a) for a in executed]
        self.shield = shield
        self.greedy = GreedyEgo()
        self.reset()

    def overrides(self, shield: str, front_gap: str | None = None) -> dict[str, Any]:
        return shield_overrides(shield, "replace", front_gap)

    def reset(self) -> None:
        self.step = 0
        self.diverged_at: int | None = None

    def act(self, obs: Any, info: dict[str, Any], state: TrafficState, target_lane: int) -> int:
        k = self.step
        self.step += 1
        if self.diverged_at is None and k < len(self.proposed):
            action = self.proposed[k]
            executed = action
            if self.shield is not None:
                executed = int(self.shield.check(state, action, target_lane=target_lane).action)
            if executed == self.executed[k]:
                return action
            self.diverged_at = k
        elif self.diverged_at is None:
            self.diverged_at = k
        return self.greedy.act(obs, info, state, target_lane)


def make_ego(
    ego: str, actions: dict[str, list[int]] | None = None, shield: Any = None, seed: int = 0
) -> EgoDriver:
    """``"greedy"``, ``"faster"``, ``"random"`` (seeded by ``seed``), a run directory (loaded
    once per process), or ``"recorded"`` with ``actions`` ({"proposed", "executed"}) and the
    episode's ``shield`` (`RecordedEgo`)."""
    if ego == GREEDY:
        return GreedyEgo()
    if ego == FASTER:
        return FasterEgo()
    if ego == RANDOM:
        return RandomEgo(seed)
    if ego == RECORDED:
        if not actions:
            raise ConfigError("ego 'recorded' needs the recorded ego_actions")
        return RecordedEgo(actions["proposed"], actions["executed"], shield)
    path = Path(ego)
    if not path.is_dir():
        raise ConfigError(
            f"ego: {ego!r} is neither a scripted ego ({', '.join(map(repr, SCRIPTED))}) nor a "
            "run directory (marl-ribppo train --out DIR)"
        )
    return _run_ego(str(path.resolve()))
