"""Actor-critic networks of the decision network (Section IV.A, Fig. 4) for a PPO learner.

Two architectures with one interface (`ActorCritic`):

``"attention"`` (`AttentionActorCritic`, the paper's risk-attention network)
    Actor (AN): the two-conv trunk on each of the ``k`` stacked frames (shared weights),
    `ChannelAttention` over the frames, `SpatialAttention`, flatten, a ReLU linear layer,
    the logits layer. Critic (CN): its own trunk and attention blocks (separate weights),
    then one linear output layer on ``[features, actor probabilities]``; the paper's
    critic has no hidden linear layer and reads the actor's output beside the state.
``"cnn"`` (`CNNActorCritic`, for the variants without attention)
    The same layers with the attention blocks removed. The ``k`` frames enter the first
    convolution as ``k * C`` channels (early fusion, as in the Nature-DQN / CleanRL Atari
    agents). Running the trunk per frame and concatenating the ``k`` feature maps instead
    would make the hidden linear layer ``k`` times wider (about 1.6 M instead of 0.4 M
    weights for ``k = 4`` on the default 32 x 90 image), so the two architectures would no longer be of matching size;
    with early fusion every layer has the attention network's shape except the first
    convolution's input channels, and the stack still lets the net see motion.

Observations are ``(B, k * C, H, W)`` float tensors with values in [0, 1], frames oldest
first, exactly what `marl_ribppo.observations.raster` draws. Masks are ``(B, n_actions)`` bool (or 0/1
integer) tensors, True where an action is allowed; every row needs one allowed action.
Masked logits are replaced by `MASKED_LOGIT`, so masked actions get probability exactly 0.

The critic's input probabilities are detached: the critic reads the policy as an input,
but its value loss must train only the critic, never move the actor's weights (PPO's
policy gradient is the actor's only teacher). When a mask is given the critic reads the
probabilities of the masked policy, the one actually executed; pass the same masks to
`ActorCritic.get_value` (bootstrap), `ActorCritic.get_action_and_value` (rollout and update)
so that all three see the same value function, or pass none anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.distributions import Categorical

from marl_ribppo.config import ConfigError, check_bounds, param
from marl_ribppo.nets.attention import ChannelAttention, SpatialAttention, layer_init
from marl_ribppo.nets.frames import FrameIndex

ARCHITECTURES = ("attention", "cnn")
"""The kinds `build_actor_critic` builds."""
MASKED_LOGIT = -1e8
"""Logit given to masked actions: exp underflows to exactly 0 in float32, yet stays finite,
so log-probabilities and entropies of the masked distribution stay finite."""


@dataclass(frozen=True)
class NetConfig:
    """Layer sizes shared by both architectures (defaults: small enough for 2 CPU cores)."""

    conv_channels: tuple[int, int] = param((16, 32), lo=1)
    """Output channels of the two trunk convolutions."""
    conv_kernels: tuple[int, int] = param((5, 3), lo=1)
    """Kernel sizes of the two trunk convolutions (padding ``kernel // 2``)."""
    conv_strides: tuple[int, int] = param((4, 2), lo=1)
    """Strides of the two trunk convolutions."""
    hidden: int = param(256, lo=1)
    """Width of the actor's ReLU linear layer."""
    reduction: int = param(4, lo=1)
    """Channel-attention MLP squeeze factor (``c -> c // reduction -> c``)."""
    spatial_kernel: int = param(7, lo=1)
    """Kernel size of the spatial-attention convolutions (odd)."""
    spatial_channels: int = param(8, lo=1)
    """Channels between the two spatial-attention convolutions."""

    def __post_init__(self) -> None:
        check_bounds(self, "NetConfig")
        if self.spatial_kernel % 2 == 0:
            raise ConfigError(
                f"NetConfig.spatial_kernel: must be odd (padding keeps h, w), "
                f"got {self.spatial_kernel}"
            )


DEFAULT_NET = NetConfig()


def count_parameters(module: nn.Module) -> int:
    """Number of trainable scalars in ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def _split_obs_shape(obs_shape: tuple[int, ...], channels_per_frame: int) -> tuple[int, int, int]:
    """``(k * C, H, W)`` -> ``(k, H, W)``, with a clear error for a bad shape."""
    if len(obs_shape) != 3 or any(int(n) < 1 for n in obs_shape):
        raise ValueError(f"obs_shape must be (k * C, H, W) with positive sizes, got {obs_shape}")
    if channels_per_frame < 1 or obs_shape[0] % channels_per_frame:
        raise ValueError(
            f"obs_shape[0] = {obs_shape[0]} is not a whole number of frames of "
            f"channels_per_frame = {channels_per_frame} (C is 4 with the risk channel, 3 without)"
        )
    return obs_shape[0] // channels_per_frame, int(obs_shape[1]), int(obs_shape[2])


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size + 2 * (kernel // 2) - kernel) // stride + 1


class ConvTrunk(nn.Module):
    """The two feature convolutions with ReLUs: ``(N, in, H, W) -> (N, c2, h, w)``."""

    def __init__(self, in_channels: int, height: int, width: int, config: NetConfig) -> None:
        super().__init__()
        (c1, c2), (k1, k2), (s1, s2) = (
            config.conv_channels,
            config.conv_kernels,
            config.conv_strides,
        )
        self.net = nn.Sequential(
            layer_init(nn.Conv2d(in_channels, c1, k1, stride=s1, padding=k1 // 2)),
            nn.ReLU(),
            layer_init(nn.Conv2d(c1, c2, k2, stride=s2, padding=k2 // 2)),
            nn.ReLU(),
        )
        h, w = height, width
        for k, s in ((k1, s1), (k2, s2)):
            h, w = _conv_out(h, k, s), _conv_out(w, k, s)
        self.out_shape = (c2, h, w)
        """Feature-map shape ``(c2, h, w)`` of one input."""

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class AttentionEncoder(nn.Module):
    """Per-frame trunk, channel attention over the frames, spatial attention, flatten."""

    def __init__(
        self, frames: int, channels_per_frame: int, height: int, width: int, config: NetConfig
    ) -> None:
        super().__init__()
        self.frames, self.channels_per_frame = frames, channels_per_frame
        self.trunk = ConvTrunk(channels_per_frame, height, width, config)
        c, h, w = self.trunk.out_shape
        self.channel_attention = ChannelAttention(c, config.reduction)
        self.spatial_attention = SpatialAttention(config.spatial_kernel, config.spatial_channels)
        self.feature_dim = c * h * w

    def forward(self, obs: Tensor, frames: FrameIndex | None = None) -> Tensor:
        """``(B, k * C, H, W) -> (B, c2 * h * w)``; with ``frames`` (``obs`` as its distinct
        frames, `marl_ribppo.nets.frames`) the trunk runs once per distinct frame."""
        b, _, height, width = obs.shape
        if frames is None:
            # One trunk for all frames: fold the frame axis into the batch axis and back.
            per_frame = self.trunk(
                obs.reshape(b * self.frames, self.channels_per_frame, height, width)
            )
            per_frame = per_frame.reshape(b, self.frames, *per_frame.shape[1:])
        else:
            per_frame = frames.features(self.trunk)
        return self.spatial_attention(self.channel_attention(per_frame)).flatten(1)


class StackedEncoder(nn.Module):
    """Trunk on the whole stack as ``k * C`` input channels, flatten (no attention)."""

    def __init__(self, in_channels: int, height: int, width: int, config: NetConfig) -> None:
        super().__init__()
        self.trunk = ConvTrunk(in_channels, height, width, config)
        c, h, w = self.trunk.out_shape
        self.feature_dim = c * h * w

    def forward(self, obs: Tensor, frames: FrameIndex | None = None) -> Tensor:
        """``(B, k * C, H, W) -> (B, c2 * h * w)`` (``frames`` unused: one trunk pass
        sees the whole stack)."""
        return self.trunk(obs).flatten(1)


class Actor(nn.Module):
    """Encoder, ReLU linear layer, logits layer (gain 0.01: a near-uniform initial policy)."""

    def __init__(self, encoder: AttentionEncoder | StackedEncoder, n_actions: int, hidden: int):
        super().__init__()
        self.encoder = encoder
        self.head = nn.Sequential(
            layer_init(nn.Linear(encoder.feature_dim, hidden)),
            nn.ReLU(),
            layer_init(nn.Linear(hidden, n_actions), gain=0.01),
        )

    def forward(self, obs: Tensor, frames: FrameIndex | None = None) -> Tensor:
        """Action logits ``(B, n_actions)``."""
        return self.head(self.encoder(obs, frames))


class Critic(nn.Module):
    """Encoder, then one linear output layer (gain 1) on ``[features, policy]``."""

    def __init__(self, encoder: AttentionEncoder | StackedEncoder, n_actions: int):
        super().__init__()
        self.encoder = encoder
        self.head = layer_init(nn.Linear(encoder.feature_dim + n_actions, 1), gain=1.0)

    def forward(self, obs: Tensor, policy: Tensor, frames: FrameIndex | None = None) -> Tensor:
        """State value ``(B,)`` given the actor's probabilities ``policy`` ``(B, n_actions)``."""
        return self.head(torch.cat((self.encoder(obs, frames), policy), dim=1)).squeeze(-1)


class AttentionActor(Actor):
    """The paper's AN: risk-attention encoder, ReLU linear layer, logits."""

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        channels_per_frame: int,
        config: NetConfig = DEFAULT_NET,
    ) -> None:
        frames, height, width = _split_obs_shape(obs_shape, channels_per_frame)
        encoder = AttentionEncoder(frames, channels_per_frame, height, width, config)
        super().__init__(encoder, n_actions, config.hidden)


class AttentionCritic(Critic):
    """The paper's CN: its own risk-attention encoder, one output layer on [features, policy]."""

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        channels_per_frame: int,
        config: NetConfig = DEFAULT_NET,
    ) -> None:
        frames, height, width = _split_obs_shape(obs_shape, channels_per_frame)
        encoder = AttentionEncoder(frames, channels_per_frame, height, width, config)
        super().__init__(encoder, n_actions)


class ActorCritic(nn.Module):
    """The interface a CleanRL-style PPO loop uses; subclasses set ``actor`` and ``critic``."""

    actor: Actor
    critic: Critic
    config: NetConfig
    """The layer sizes the network was built with (saved in checkpoints)."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, channels_per_frame: int) -> None:
        super().__init__()
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.frames = _split_obs_shape(obs_shape, channels_per_frame)[0]
        self.obs_shape = tuple(int(n) for n in obs_shape)
        self.n_actions = n_actions
        self.channels_per_frame = channels_per_frame

    per_frame: bool = False
    """Whether the encoders run their trunk on each stacked frame apart (the attention
    network), so that `forward`'s ``frames`` saves work."""

    @property
    def n_params(self) -> int:
        """Trainable scalars of actor and critic together."""
        return count_parameters(self)

    def _check_obs(self, obs: Tensor) -> None:
        if obs.ndim != 4 or tuple(obs.shape[1:]) != self.obs_shape:
            raise ValueError(
                f"expected observations of shape (B, {', '.join(map(str, self.obs_shape))}), "
                f"got {tuple(obs.shape)}"
            )
        if not obs.is_floating_point():
            raise TypeError(f"expected float observations in [0, 1], got dtype {obs.dtype}")

    def _check_frames(self, obs: Tensor, frames: FrameIndex | None) -> None:
        if frames is not None:
            frames.check(obs, self.frames)

    def _masked_logits(self, logits: Tensor, mask: Tensor | None) -> Tensor:
        if mask is None:
            return logits
        if tuple(mask.shape) != tuple(logits.shape):
            raise ValueError(
                f"mask must have shape (B, n_actions) = {tuple(logits.shape)}, "
                f"got {tuple(mask.shape)}"
            )
        allowed = mask.to(device=logits.device, dtype=torch.bool)
        if not bool(allowed.any(dim=1).all()):
            raise ValueError("every mask row needs at least one allowed (True) action")
        return torch.where(allowed, logits, torch.full_like(logits, MASKED_LOGIT))

    def logits(
        self, obs: Tensor, mask: Tensor | None = None, frames: FrameIndex | None = None
    ) -> Tensor:
        """The actor's logits ``(B, n_actions)`` alone (masked ones `MASKED_LOGIT`), the
        same numbers as `forward`'s: what acting needs, without running the critic."""
        self._check_obs(obs)
        self._check_frames(obs, frames)
        return self._masked_logits(self.actor(obs, frames), mask)

    def forward(
        self, obs: Tensor, mask: Tensor | None = None, frames: FrameIndex | None = None
    ) -> tuple[Tensor, Tensor]:
        """``(logits (B, n_actions), value (B,))``; masked logits are `MASKED_LOGIT`.

        ``frames``: the same observations as their distinct frames
        (`marl_ribppo.nets.frames.minibatch_frames`), for a network whose trunk runs per
        frame (`per_frame`): its trunks then run once per distinct frame, the same outputs
        to float rounding in less time when frames repeat. The early-fusion network
        ignores it."""
        logits = self.logits(obs, mask, frames)
        policy = torch.softmax(logits, dim=-1).detach()  # the value loss must not move the actor
        return logits, self.critic(obs, policy, frames)

    def get_value(self, obs: Tensor, mask: Tensor | None = None) -> Tensor:
        """State values ``(B,)``."""
        return self.forward(obs, mask)[1]

    def get_action_and_value(
        self,
        obs: Tensor,
        action: Tensor | None = None,
        mask: Tensor | None = None,
        generator: torch.Generator | None = None,
        frames: FrameIndex | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(action, log_prob, entropy, value)``, each of shape (B,).

        Without ``action``, samples one from the (masked) policy, drawing from ``generator``
        when one is given (else from torch's global generator); with ``action`` (B,), returns
        its log-probabilities under the current policy. The entropy is the masked
        distribution's. ``frames`` as in `forward`.
        """
        logits, value = self.forward(obs, mask, frames)
        dist = Categorical(logits=logits)
        if action is None:
            if generator is None:
                action = dist.sample()
            else:
                action = torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)
        action = action.long()
        return action, dist.log_prob(action), dist.entropy(), value


class AttentionActorCritic(ActorCritic):
    """RIBPPO's risk-attention actor-critic: `AttentionActor` and `AttentionCritic`."""

    per_frame = True

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        channels_per_frame: int,
        config: NetConfig = DEFAULT_NET,
    ) -> None:
        super().__init__(obs_shape, n_actions, channels_per_frame)
        self.config = config
        self.actor = AttentionActor(obs_shape, n_actions, channels_per_frame, config)
        self.critic = AttentionCritic(obs_shape, n_actions, channels_per_frame, config)


class CNNActorCritic(ActorCritic):
    """Plain CNN actor-critic of matching size: the attention network without attention."""

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        channels_per_frame: int,
        config: NetConfig = DEFAULT_NET,
    ) -> None:
        super().__init__(obs_shape, n_actions, channels_per_frame)
        self.config = config
        _, height, width = _split_obs_shape(obs_shape, channels_per_frame)
        channels = int(obs_shape[0])
        self.actor = Actor(
            StackedEncoder(channels, height, width, config), n_actions, config.hidden
        )
        self.critic = Critic(StackedEncoder(channels, height, width, config), n_actions)


def build_actor_critic(
    kind: str,
    obs_shape: tuple[int, ...],
    n_actions: int,
    channels_per_frame: int,
    config: NetConfig = DEFAULT_NET,
) -> ActorCritic:
    """Build the ``"attention"`` or ``"cnn"`` actor-critic for ``(k * C, H, W)`` observations."""
    if kind == "attention":
        return AttentionActorCritic(obs_shape, n_actions, channels_per_frame, config)
    if kind == "cnn":
        return CNNActorCritic(obs_shape, n_actions, channels_per_frame, config)
    raise ValueError(f"unknown network kind {kind!r}; choose one of {', '.join(ARCHITECTURES)}")
