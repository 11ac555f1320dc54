"""Where a trained ego's evaluation episodes end in a collision, and what led to each.

It replays the greedy evaluation of a run (episode k from seed SEED + k, the policy, the
scenario and the safety stack of the run, as ``marl-ribppo evaluate`` and the study roll
them out) and prints one line per episode that ends in an ego collision:

- the time, the contact's kind (``rear_end`` or ``lateral``) and the responsibility rule
  that judged it (`marl_ribppo.responsibility.responsibility`), and whether the ego is at
  fault;
- the ego's speed and the partner's just before the impact, and the gap to the vehicle
  ahead in the ego's lane ``--window`` seconds before it;
- the ego's peak speed and its peak target speed (the speed FASTER / SLOWER set for the
  MPC) over that window;
- the meta-actions the driver asked for in the last ``--window`` seconds (L left, I idle,
  R right, F faster, S slower), and, where the shield replaced some of them, the actions
  that reached the MPC (``infos["ego_0"]["executed_action"]``).

An episode that ends with the ego off the road (its centre beyond an outer lane's edge,
which only a continuous ego can reach) is a crash of kind and rule ``off_road``, the ego at
fault, with no partner. A continuous ego (the ``ddpg`` baseline) asks for no meta-actions,
so its lines show none.

``--action-noise SIGMA`` adds Gaussian noise of standard deviation SIGMA to each of a
continuous driver's actions, clipped to [-1, 1] (episode k's noise drawn from seed
SEED + k, so a rerun repeats it): the policy as it drove in training, where DDPG explores
with SIGMA = 0.2 (`marl_ribppo.ppo.baselines`).

A summary line counts the collisions, the rules and the episodes in which the MPC got
SLOWER at every one of the ego's last four steps before the impact:

    python docs/study/collisions.py RUN_DIR [--episodes 100] [--seed 10000] [--window 5]
        [--action-noise SIGMA]
"""

from __future__ import annotations

import argparse
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from marl_ribppo import Action
from marl_ribppo.env.gym_env import gym_env
from marl_ribppo.ppo.config import TrainConfig, load_run_config
from marl_ribppo.ppo.evaluate import eval_overrides, torch_threads
from marl_ribppo.responsibility import StateHistory, responsibility
from marl_ribppo.state import TrafficState

LETTERS = {Action.LANE_LEFT: "L", Action.IDLE: "I", Action.LANE_RIGHT: "R"}
LETTERS |= {Action.FASTER: "F", Action.SLOWER: "S"}
BRAKING_STEPS = 4


class Driver(Protocol):
    def reset(self, seed: int) -> None: ...

    def act(self, obs: Any, info: dict[str, Any]) -> Any: ...


@dataclass(frozen=True)
class Crash:
    episode: int
    time: float
    kind: str
    rule: str
    ego_at_fault: bool
    ego_speed: float
    partner_speed: float
    """NaN where there is no partner (an ``off_road`` crash)."""
    gap_before: float
    """Gap [m] to the vehicle ahead in the ego's lane ``window`` s before the impact."""
    peak_speed: float
    peak_target: float
    actions: str
    """The meta-actions the driver asked for, one letter a step."""
    executed: str
    """The meta-actions that passed the shield: ``actions`` with its replacements."""

    def braking(self) -> bool:
        """SLOWER reached the MPC at every one of the last `BRAKING_STEPS` steps."""
        return self.executed.endswith("S" * BRAKING_STEPS)

    def line(self) -> str:
        fault = "ego at fault" if self.ego_at_fault else "other at fault"
        partner = (
            "no partner"
            if math.isnan(self.partner_speed)
            else f"partner {self.partner_speed:5.2f} m/s"
        )
        return (
            f"episode {self.episode:3d} t={self.time:5.1f}s {self.kind:<8} {self.rule:<14} "
            f"{fault:<14} ego {self.ego_speed:5.2f} m/s, {partner}; "
            f"gap before {self.gap_before:6.1f} m; peak speed {self.peak_speed:5.2f}, "
            f"peak target {self.peak_target:5.2f} m/s"
            + (f"; actions {self.actions}" if self.actions else "")
            + (f" (after the shield {self.executed})" if self.executed != self.actions else "")
        )


class NoisyDriver:
    """A continuous driver with Gaussian noise of standard deviation ``sigma`` on each
    action, clipped to the action space [-1, 1], drawn from the episode's seed."""

    def __init__(self, driver: Driver, sigma: float) -> None:
        self.driver, self.sigma = driver, sigma
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.driver.reset(seed)
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any, info: dict[str, Any]) -> Any:
        action = np.asarray(self.driver.act(obs, info), dtype=np.float64)
        noisy = action + self.rng.normal(0.0, self.sigma, action.shape)
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)


def gap_ahead(state: TrafficState) -> float:
    """Bumper-to-bumper gap [m] to the nearest vehicle ahead in the ego's lane (inf if none)."""
    ahead = (state.lane == state.lane[0]) & (state.x > state.x[0])
    ahead[0] = False
    gaps = state.x - state.x[0] - 0.5 * (state.length + state.length[0])
    return float(np.min(np.where(ahead, gaps, np.inf)))


def episode(env: Any, driver: Driver, seed: int, index: int, window: float) -> Crash | None:
    """Roll one episode out; its `Crash`, or None if the ego did not collide."""
    obs, info = env.reset(seed=seed)
    driver.reset(seed)
    states = [env.traffic_state()]
    targets: list[float] = []
    actions: list[str] = []
    executed: list[str] = []
    continuous = isinstance(env.action_space, spaces.Box)
    while True:
        action = driver.act(obs, info)
        if not continuous:
            action = int(action)
        obs, _, terminated, truncated, info = env.step(action)
        if not continuous:
            actions.append(LETTERS[Action(action)])
            executed.append(LETTERS[Action(info["executed_action"])])
        targets.append(float(info["target_speed"]))
        states.append(env.traffic_state())
        if terminated or truncated:
            break
    period = 1.0 / env.par_env.config.policy_frequency
    partner: int | None = None
    if info["off_road"]:
        k = len(states) - 1
        kind, rule, at_fault = "off_road", "off_road", True
    else:
        verdict = responsibility(StateHistory(tuple(states), period))
        if verdict.collision is None:
            return None
        k, partner = verdict.collision.step, verdict.collision.partner
        kind, rule, at_fault = verdict.collision.kind, verdict.rule, verdict.ego_at_fault
    before = states[max(k - 1, 0)]
    lookback = max(k - round(window / period), 0)
    return Crash(
        episode=index,
        time=float(states[k].time),
        kind=kind,
        rule=rule,
        ego_at_fault=at_fault,
        ego_speed=float(before.vx[0]),
        partner_speed=math.nan if partner is None else float(before.vx[partner]),
        gap_before=gap_ahead(states[lookback]),
        peak_speed=max(float(s.vx[0]) for s in states[lookback:k]),
        peak_target=max(targets[lookback:k]),
        actions="".join(actions[lookback:k]),
        executed="".join(executed[lookback:k]),
    )


def main(
    run: Path,
    episodes: int = 100,
    seed: int = 10000,
    window: float = 5.0,
    driver: Driver | None = None,
    config: TrainConfig | None = None,
    action_noise: float = 0.0,
) -> list[Crash]:
    """Print and return the crashes of ``episodes`` evaluation episodes of ``run`` (or of
    ``driver`` under ``config``'s scenario and safety stack), with ``action_noise`` on a
    continuous ego's actions (`NoisyDriver`)."""
    from marl_ribppo.ppo.policy import load_policy

    if action_noise < 0.0 or not math.isfinite(action_noise):
        raise SystemExit(f"--action-noise must be a finite number >= 0, got {action_noise}")
    config = config or load_run_config(run)
    driver = driver or load_policy(run, config, "greedy")
    env = gym_env(
        config.scenario, max_cycles=config.max_cycles or None, **eval_overrides(config, None)
    )
    if action_noise > 0.0:
        if not isinstance(env.action_space, spaces.Box):
            env.close()
            raise SystemExit("--action-noise needs a continuous ego (a ddpg run)")
        driver = NoisyDriver(driver, action_noise)
    crashes = []
    with torch_threads(config.torch_threads):  # as in training and `evaluate`
        for k in range(episodes):
            crash = episode(env, driver, seed + k, k, window)
            if crash is not None:
                print(crash.line(), flush=True)
                crashes.append(crash)
    env.close()
    rules = ", ".join(f"{r} {n}" for r, n in Counter(c.rule for c in crashes).most_common())
    print(
        f"{len(crashes)} collisions in {episodes} episodes ({rules or 'none'}); "
        f"{sum(c.ego_at_fault for c in crashes)} with the ego at fault; "
        f"{sum(c.braking() for c in crashes)} after SLOWER at each of the last "
        f"{BRAKING_STEPS} steps"
    )
    return crashes


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run directory (marl-ribppo train)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10000)
    parser.add_argument("--window", type=float, default=5.0, help="seconds before the impact")
    parser.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="Gaussian noise on a continuous ego's actions (DDPG explores with 0.2)",
    )
    args = parser.parse_args()
    main(args.run, args.episodes, args.seed, args.window, action_noise=args.action_noise)
