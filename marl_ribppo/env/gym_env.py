"""A single-agent Gymnasium view of the ego, with every HDV scripted.

HDVs whose scenario policy is ``external`` follow IDM/MOBIL here, so ``ego_0`` is the only
agent. Registered as ``marl_ribppo/EgoHighway-v0``; Stable-Baselines3 baselines train on it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from marl_ribppo.env.parallel import EGO, HDVPolicySpec, HighwayParallelEnv
from marl_ribppo.scenario import ScenarioConfig, load_scenario


class EgoHighwayEnv(gym.Env[np.ndarray, Any]):
    """The ego's view of `HighwayParallelEnv`: same observation, action, reward and info."""

    # gymnasium declares metadata an instance attribute, so no ClassVar here.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}  # noqa: RUF012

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
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if hdv_policy == "external":
            raise ValueError(
                "gym_env drives every HDV with a script; hdv_policy='external' needs parallel_env"
            )
        config = load_scenario(scenario, **overrides)
        if hdv_policy is None and config.external_hdvs:
            # The scenario's agent HDVs follow IDM/MOBIL here (a given hdv_policy already
            # replaces every HDV's policy).
            config = config.with_hdv_policy_for(config.external_hdvs, "idm")
        par = HighwayParallelEnv(
            config,
            hdv_policy=hdv_policy,
            seed=seed,
            max_cycles=max_cycles,
            render_mode=render_mode,
        )
        self.par_env = par
        self.render_mode = render_mode
        self.observation_space = par.observation_space(EGO)
        self.action_space = par.action_space(EGO)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.par_env.reset(seed=seed, options=options)
        return obs[EGO], infos[EGO]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._ego(*self.par_env.step({EGO: action}))

    def step_begin(self, action: Any) -> None:
        """`step`'s first half (see `HighwayParallelEnv.step_begin`)."""
        self.par_env.step_begin({EGO: action})

    def step_end(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """`step`'s second half, once the frames are simulated."""
        return self._ego(*self.par_env.step_end())

    @staticmethod
    def _ego(
        obs: dict[str, np.ndarray],
        rewards: dict[str, float],
        terms: dict[str, bool],
        truncs: dict[str, bool],
        infos: dict[str, dict[str, Any]],
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return obs[EGO], float(rewards[EGO]), bool(terms[EGO]), bool(truncs[EGO]), infos[EGO]

    def reconfigure(
        self, scenario: str | ScenarioConfig | Mapping[str, Any], **overrides: Any
    ) -> None:
        """Use another scenario from the next `reset` on (see
        `HighwayParallelEnv.reconfigure`); its agent HDVs follow IDM/MOBIL here."""
        config = load_scenario(scenario, **overrides)
        if config.external_hdvs:
            config = config.with_hdv_policy_for(config.external_hdvs, "idm")
        self.par_env.reconfigure(config)

    def render(self) -> np.ndarray | None:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()

    def traffic_state(self) -> Any:
        return self.par_env.traffic_state()

    def episode_summary(self) -> dict[str, Any]:
        return self.par_env.episode_summary()


def gym_env(
    scenario: str | ScenarioConfig | Mapping[str, Any] = "normal",
    *,
    hdv_policy: HDVPolicySpec = None,
    seed: int | None = None,
    max_cycles: int | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> EgoHighwayEnv:
    """The ego as a single-agent Gymnasium env (arguments as `marl_ribppo.parallel_env`)."""
    return EgoHighwayEnv(
        scenario,
        hdv_policy=hdv_policy,
        seed=seed,
        max_cycles=max_cycles,
        render_mode=render_mode,
        **overrides,
    )
