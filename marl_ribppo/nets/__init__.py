"""Decision networks of the ego learner (Section IV.A): risk-attention and plain CNN.

Public names::

    ChannelAttention(channels, reduction), SpatialAttention(kernel_size, hidden_channels)
    AttentionActor, AttentionCritic        # the paper's AN and CN
    ActorCritic                            # the PPO interface both architectures share
    AttentionActorCritic, CNNActorCritic   # (obs_shape, n_actions, channels_per_frame, config)
    build_actor_critic(kind, obs_shape, n_actions, channels_per_frame, config)  # "attention" | "cnn"
    NetConfig, DEFAULT_NET, ARCHITECTURES, MASKED_LOGIT, count_parameters(module)

Observations are ``(B, k * C, H, W)`` float32 in [0, 1] (k frames oldest first, C channels
each); masks are ``(B, n_actions)`` bool tensors, True where an action is allowed.
"""

from __future__ import annotations

from marl_ribppo.nets.actor_critic import (
    ARCHITECTURES,
    DEFAULT_NET,
    MASKED_LOGIT,
    ActorCritic,
    AttentionActor,
    AttentionActorCritic,
    AttentionCritic,
    CNNActorCritic,
    NetConfig,
    build_actor_critic,
    count_parameters,
)
from marl_ribppo.nets.attention import ChannelAttention, SpatialAttention

__all__ = [
    "ARCHITECTURES",
    "DEFAULT_NET",
    "MASKED_LOGIT",
    "ActorCritic",
    "AttentionActor",
    "AttentionActorCritic",
    "AttentionCritic",
    "CNNActorCritic",
    "ChannelAttention",
    "NetConfig",
    "SpatialAttention",
    "build_actor_critic",
    "count_parameters",
]
