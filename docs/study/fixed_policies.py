"""Returns of fixed and scripted policies under the paper study's settings.

It drives the ego of a study run (``normal``, the shield as an action mask, the MPC's
front-gap constraint off: the paper spec's settings for the shielded variants) on the
study's evaluation episodes (seeds 10000 + k) with these policies, each falling back to the
next allowed action when the mask forbids its first choice:

- ``faster``: FASTER, else IDLE (what the collapsed greedy policies of docs/study.md do);
- ``idle``: IDLE, else SLOWER (keeps its target speed and lane);
- ``slower``: SLOWER, else IDLE (slows to a crawl);
- ``greedy``: the scripted greedy ego of ``marl_ribppo.egos`` (FASTER, or a lane change to
  the lane with the longer gap and the faster leader), else IDLE, else SLOWER.

For each it prints the mean undiscounted return (the raw R_t), the mean return discounted
with the trainer's gamma = 0.99, the collision episodes, and the mean speed, the speed
variance and the lane changes per km as `marl-ribppo evaluate` computes them. A reward
under which ``faster`` earns more than ``idle`` makes crashing the better policy, whatever
the learner. FASTER and SLOWER step from the previous target (``--speed-step-from
target``, the study's first two rounds) or from the ego's speed (``speed``, the spec as it
ships). The shield's lane-keeping rule is ``--lane-keeping headway`` (the default, the
study's first three rounds), ``closing`` (the spec as it ships) or ``rss``; ``--scenario``
names another flow or a scenario file, whose other shield parameters count:

    python docs/study/fixed_policies.py 30
    python docs/study/fixed_policies.py 30 --reward collision=3 --reward speed_range=20,30
    python docs/study/fixed_policies.py 100 --speed-step-from speed
    python docs/study/fixed_policies.py 100 --speed-step-from speed --lane-keeping closing

``--trace STEPS`` prints instead each policy's speed over the first STEPS steps (0.5 s each)
of the first episode, which shows how hard SLOWER brakes and FASTER accelerates:

    python docs/study/fixed_policies.py --trace 12 --policy slower --speed-step-from speed
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marl_ribppo import Action
from marl_ribppo.config import deep_merge
from marl_ribppo.egos import greedy_action
from marl_ribppo.env.gym_env import gym_env
from marl_ribppo.ppo.envs import EpisodeMetrics
from marl_ribppo.ppo.evaluate import eval_overrides, summarise
from marl_ribppo.shield.core import LANE_KEEPING_RULES
from marl_ribppo.study.spec import Run, load_spec

GAMMA = 0.99
Chooser = Callable[[Any, Any], tuple[Action, ...]]
"""(env.par_env, info) -> the policy's actions in order of preference."""

POLICIES: dict[str, Chooser] = {
    "faster": lambda par, info: (Action.FASTER, Action.IDLE),
    "idle": lambda par, info: (Action.IDLE, Action.SLOWER),
    "slower": lambda par, info: (Action.SLOWER, Action.IDLE),
    "greedy": lambda par, info: (
        greedy_action(par.traffic_state(), par.ego_target_lane()),
        Action.IDLE,
        Action.SLOWER,
    ),
}


@dataclass(frozen=True)
class Outcome:
    policy: str
    ret: float
    discounted: float
    collisions: int
    episodes: int
    mean_speed: float
    speed_var: float
    lane_changes_per_km: float

    def line(self) -> str:
        return (
            f"{self.policy:>6}: return {self.ret:7.2f}  discounted {self.discounted:6.2f}  "
            f"collisions {self.collisions}/{self.episodes}  mean speed {self.mean_speed:6.2f} m/s"
            f"  speed variance {self.speed_var:6.2f}  lane changes {self.lane_changes_per_km:4.1f}/km"
        )


def parse_reward(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as a ``[reward]`` table; ``a,b`` is a pair of numbers."""
    table: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--reward expects KEY=VALUE, got {item!r}")
        parts = [float(p) for p in value.split(",")]
        table[key.strip()] = parts[0] if len(parts) == 1 else parts
    return table


def choose(first_choices: tuple[Action, ...], mask: Any) -> int:
    for action in first_choices:
        if mask is None or mask[action]:
            return int(action)
    return int(np.flatnonzero(mask)[0])


def paper_env(
    speed_step_from: str,
    reward: dict[str, Any] | None = None,
    scenario: str = "normal",
    lane_keeping: str = "headway",
) -> Any:
    """The ego env of a shielded study run (``normal/ppo-s``), as the docstring says, on
    ``scenario`` (a name or a TOML file; ``normal`` by default)."""
    spec = load_spec("paper")
    config = spec.train_config(Run("normal", "ppo-s", 0))
    overrides = deep_merge(
        eval_overrides(config, None),
        {
            "ego": {"speed_step_from": speed_step_from},
            "shield": {"params": {"lane_keeping": lane_keeping}},
        },
    )
    if reward:
        overrides = deep_merge(overrides, {"reward": reward})
    return EpisodeMetrics(gym_env(scenario, **overrides), balanced=False)


def speed_trace(policy: str, steps: int, speed_step_from: str = "target") -> list[float]:
    """The ego's speed [m/s] at the start of the first evaluation episode and after each of
    its first ``steps`` steps under ``policy`` (fewer if the episode ends sooner)."""
    env = paper_env(speed_step_from)
    par = env.unwrapped.par_env  # type: ignore[attr-defined]
    _, info = env.reset(seed=load_spec("paper").eval_seed)
    speeds = [float(par.traffic_state().vx[0])]
    for _ in range(steps):
        action = choose(POLICIES[policy](par, info), info.get("action_mask"))
        _, _, terminated, truncated, info = env.step(action)
        speeds.append(float(info["speed"]))
        if terminated or truncated:
            break
    env.close()
    return speeds


def main(
    episodes: int,
    reward: dict[str, Any] | None = None,
    speed_step_from: str = "target",
    policies: Sequence[str] = tuple(POLICIES),
    scenario: str = "normal",
    lane_keeping: str = "headway",
) -> list[Outcome]:
    spec = load_spec("paper")
    env = paper_env(speed_step_from, reward, scenario, lane_keeping)
    par = env.unwrapped.par_env  # type: ignore[attr-defined]
    outcomes = []
    for name in policies:
        policy = POLICIES[name]
        discounted, records = [], []
        for k in range(episodes):
            _, info = env.reset(seed=spec.eval_seed + k)
            done, disc, weight = False, 0.0, 1.0
            while not done:
                action = choose(policy(par, info), info.get("action_mask"))
                _, r, terminated, truncated, info = env.step(action)
                disc, weight = disc + weight * r, weight * GAMMA
                done = terminated or truncated
            records.append(info["episode_metrics"])
            discounted.append(disc)
        report = summarise(records, spec.eval_seed)
        outcome = Outcome(
            name,
            report["return_raw"]["mean"],
            float(np.mean(discounted)),
            int(sum(r["collision"] for r in records)),
            episodes,
            report["mean_speed"]["mean"],
            report["speed_var"]["mean"],
            report["lane_changes_per_km"]["mean"],
        )
        print(outcome.line(), flush=True)
        outcomes.append(outcome)
    env.close()
    return outcomes


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes", type=int, nargs="?", default=30)
    parser.add_argument("--reward", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--speed-step-from", choices=("target", "speed"), default="target")
    parser.add_argument("--policy", action="append", choices=tuple(POLICIES), default=None)
    parser.add_argument("--scenario", default="normal", help="a scenario name or TOML file")
    parser.add_argument(
        "--lane-keeping", choices=LANE_KEEPING_RULES, default="headway", help="the shield's rule"
    )
    parser.add_argument(
        "--trace",
        type=int,
        default=0,
        metavar="STEPS",
        help="print each policy's speed over the first STEPS steps of the first episode instead",
    )
    args = parser.parse_args()
    if args.trace:
        for name in args.policy or tuple(POLICIES):
            trace = speed_trace(name, args.trace, args.speed_step_from)
            print(f"{name:>6}: " + " ".join(f"{v:.2f}" for v in trace))
        raise SystemExit(0)
    main(
        args.episodes,
        parse_reward(args.reward),
        args.speed_step_from,
        args.policy or tuple(POLICIES),
        args.scenario,
        args.lane_keeping,
    )
