"""The adversaries' training environment: the PettingZoo env seen from the adversaries.

`AdversaryEnv` builds the scenario with the chosen HDV rows as agents (policy
``external``) and the ego behind its own safety stack (shield and MPC) driven by a frozen
ego (`marl_ribppo.egos`: the greedy script or a trained run); the other HDVs stay as the
scenario scripts them. It is a Gymnasium env over the adversary slots:

- observation ``(K, D)``: each adversary's kinematics vector seen from its own seat (zeros
  for an adversary that has crashed), so one policy can be shared (parameter sharing);
- action ``MultiDiscrete([5] * K)``: one meta-action per adversary (ignored for a crashed
  one);
- reward: the sum over the slots; the per-slot rewards are in ``info["adversary_rewards"]``
  with ``info["alive"]`` (the slot acted this step) and ``info["slot_done"]`` (its stream
  ended with this step: it crashed, or the episode ended);
- terminated: the ego terminated (a crash or its goal), which is terminal for every
  adversary, or every adversary has crashed; truncated: the time limit.

On the last step ``info["episode_metrics"]`` sums the episode: the ego's collision and the
rule that decided it, the per-term totals of `marl_ribppo.adversary.reward`, the return.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from marl_ribppo.actions import N_ACTIONS
from marl_ribppo.adversary.reward import TERMS, AdversaryReward, AdversaryWeights
from marl_ribppo.config import ConfigError, deep_merge
from marl_ribppo.responsibility import RULES

RULE_NAMES = tuple(RULES)
"""``episode_metrics["rule"]`` indexes this tuple (-1: the ego did not collide)."""


def adversary_scenario(
    scenario: str | Mapping[str, Any], hdvs: Sequence[int], ego: str, shield: str = "on"
) -> Any:
    """The training scenario: ``hdvs`` as agents, the ego's stack as ``ego`` needs it."""
    from marl_ribppo.egos import make_ego
    from marl_ribppo.scenario import load_scenario

    base = load_scenario(scenario)
    if not hdvs:
        raise ConfigError("hdvs: name at least one HDV row of the scenario to train")
    if not base.hdv:
        raise ConfigError(f"hdvs: the scenario {base.name!r} has no HDVs to train")
    bad = [i for i in hdvs if not 0 <= i < len(base.hdv)]
    if bad:
        which = "HDV 0" if len(base.hdv) == 1 else f"HDVs 0..{len(base.hdv) - 1}"
        raise ConfigError(f"hdvs: the scenario {base.name!r} has {which}, got {bad[0]}")
    config = base.with_hdv_policy_for(tuple(hdvs), "external")
    overrides = make_ego(ego).overrides(shield)
    return load_scenario(deep_merge(config.to_dict(), overrides))


class AdversaryEnv(gym.Env[np.ndarray, np.ndarray]):
    """See the module docstring."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | Mapping[str, Any],
        hdvs: Sequence[int],
        ego: str = "greedy",
        shield: str = "on",
        weights: AdversaryWeights | None = None,
        seed: int | None = None,
        max_cycles: int | None = None,
    ) -> None:
        from marl_ribppo.egos import make_ego
        from marl_ribppo.env.parallel import EGO, HighwayParallelEnv, hdv_agent_name

        self.config = adversary_scenario(scenario, hdvs, ego, shield)
        self.env = HighwayParallelEnv(self.config, seed=seed, max_cycles=max_cycles)
        self.ego = make_ego(ego)
        self.slots = [hdv_agent_name(i) for i in hdvs]
        self.rows = tuple(int(i) + 1 for i in hdvs)
        self._ego_name = EGO
        dim = int(np.prod(self.env.observation_space(self.slots[0]).shape or (0,)))
        self.obs_dim = dim
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (len(self.slots), dim), np.float32)
        self.action_space = gym.spaces.MultiDiscrete([N_ACTIONS] * len(self.slots))
        self.reward = AdversaryReward(
            self.rows,
            1.0 / self.config.policy_frequency,
            self.config.speed_limit,
            weights or AdversaryWeights(),
        )
        self._obs: dict[str, np.ndarray] = {}
        self._infos: dict[str, Any] = {}

    def _stack(self, observations: Mapping[str, np.ndarray]) -> np.ndarray:
        out = np.zeros((len(self.slots), self.obs_dim), dtype=np.float32)
        for k, slot in enumerate(self.slots):
            if slot in observations:
                out[k] = np.asarray(observations[slot], dtype=np.float32).reshape(-1)
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, self._infos = self.env.reset(seed=seed, options=options)
        self.ego.reset()
        self.reward.reset(self.env.traffic_state())
        self._totals = np.zeros(len(TERMS))
        self._return = 0.0
        self._length = 0
        self._speeds: list[float] = []
        self._collision: dict[str, Any] = {}
        alive = self._alive()
        self._alive_before = alive
        return self._stack(self._obs), {"alive": alive, "alive_next": alive}

    def _alive(self) -> np.ndarray:
        return np.array([slot in self.env.agents for slot in self.slots])

    @property
    def par_env(self) -> Any:
        """The PettingZoo env underneath (what `marl_ribppo.env.vector.BatchedVectorEnv`
        puts on its batched simulator)."""
        return self.env

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._end(self.env.step(self._begin(action)))

    def step_begin(self, action: np.ndarray) -> None:
        """`step`'s first half: the ego's and the adversaries' commands (see
        `HighwayParallelEnv.step_begin`)."""
        self.env.step_begin(self._begin(action))

    def step_end(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """`step`'s second half, once the frames are simulated."""
        return self._end(self.env.step_end())

    def _begin(self, action: np.ndarray) -> dict[str, Any]:
        """The step's actions: the frozen ego's and each live adversary's."""
        ego = self._ego_name
        self._alive_before = self._alive()
        state = self.env.traffic_state()
        actions: dict[str, Any] = {}
        if ego in self.env.agents:
            actions[ego] = self.ego.act(
                self._obs.get(ego), self._infos.get(ego, {}), state, self.env.ego_target_lane()
            )
        for k, slot in enumerate(self.slots):
            if slot in self.env.agents:
                actions[slot] = int(np.asarray(action).reshape(-1)[k])
        return actions

    def _end(self, outputs: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The adversaries' rewards and the episode's bookkeeping from the env's outputs."""
        ego = self._ego_name
        alive = self._alive_before
        self._obs, _, terminations, truncations, self._infos = outputs
        new = self.env.traffic_state()
        ego_info = self._infos.get(ego, {})
        outcome = self.reward.step(new, float(ego_info.get("risk", 0.0)))
        rewards = outcome.rewards * alive
        if outcome.ego_collision is not None and not self._collision:
            self._collision = {
                "rule": outcome.ego_collision,
                "partner": outcome.ego_partner,
                "ego_at_fault": outcome.ego_at_fault,
            }
        now_alive = self._alive()
        ego_terminated = bool(terminations.get(ego, False))
        terminated = ego_terminated or not now_alive.any()
        truncated = (not terminated) and bool(truncations.get(ego, False))
        done = terminated or truncated
        info: dict[str, Any] = {
            "adversary_rewards": rewards.astype(np.float64),
            "alive": alive,
            "alive_next": now_alive,
            "slot_done": alive & (~now_alive | done),
        }
        self._totals += (outcome.terms * alive[:, None]).sum(axis=0)
        self._return += float(rewards.sum())
        self._length += 1
        self._speeds.append(float(new.vx[0]))
        if done:
            info["episode_metrics"] = self._episode_metrics(new)
        return self._stack(self._obs), float(rewards.sum()), terminated, truncated, info

    def _episode_metrics(self, state: Any) -> dict[str, float]:
        collision = self._collision
        rule = collision.get("rule")
        partner_is_adversary = collision.get("partner") in self.rows
        metrics = {
            "return": self._return,
            "length": float(self._length),
            "ego_collision": float(bool(collision)),
            "ego_at_fault": float(
                bool(collision.get("ego_at_fault")) and rule not in ("simultaneous", "no_mover")
            ),
            "ego_at_fault_with_adversary": float(
                bool(collision.get("ego_at_fault"))
                and partner_is_adversary
                and rule not in ("simultaneous", "no_mover")
            ),
            "adversary_fault": float(
                bool(collision) and partner_is_adversary and not collision.get("ego_at_fault")
            ),
            "shared_fault": float(rule in ("simultaneous", "no_mover")),
            "adversary_crashed": float(bool(np.any(state.crashed[list(self.rows)]))),
            "rule": float(RULE_NAMES.index(rule)) if rule in RULE_NAMES else -1.0,
            "ego_mean_speed": float(np.mean(self._speeds)) if self._speeds else 0.0,
        }
        for name, total in zip(TERMS, self._totals, strict=True):
            metrics[f"term/{name}"] = float(total)
        return metrics

    def close(self) -> None:
        self.env.close()
