"""The actor-critic of a PPO variant, built from a run's config (shared by training and
inference, so that loading a policy never imports the training loop)."""

from __future__ import annotations

from typing import Any

from marl_ribppo.config import from_mapping
from marl_ribppo.nets import DEFAULT_NET, ActorCritic, NetConfig, build_actor_critic
from marl_ribppo.ppo.config import TrainConfig


def build_agent(
    config: TrainConfig,
    obs_shape: tuple[int, ...],
    n_actions: int,
    net: dict[str, Any] | None = None,
) -> ActorCritic:
    """The variant's actor-critic; ``net`` is a saved `NetConfig` mapping (default sizes if None)."""
    sizes = DEFAULT_NET if net is None else from_mapping(NetConfig, net, "net")
    channels_per_frame = obs_shape[0] // config.frame_stack
    return build_actor_critic(
        config.variant.network, obs_shape, n_actions, channels_per_frame, sizes
    )
