"""Channel and spatial attention blocks of the risk-attention network (Section IV.A, Fig. 5).

Both blocks compute a gate in (0, 1) with a final `torch.nn.Sigmoid` module (its attribute is
``gate``) and multiply it into the features. `ChannelAttention.attention_weights` and
`SpatialAttention.attention_weights` return the gate alone, for inspection and tests; a
forward hook on ``gate`` sees (and may replace) exactly the tensor that is multiplied in.
"""

from __future__ import annotations

import math
from typing import TypeVar

import torch
from torch import Tensor, nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)


def layer_init(layer: ModuleT, gain: float = math.sqrt(2), bias: float = 0.0) -> ModuleT:
    """Orthogonal weights with ``gain`` and constant biases (CleanRL's ``layer_init``)."""
    weight = getattr(layer, "weight", None)
    if isinstance(weight, Tensor):
        nn.init.orthogonal_(weight, gain)
    layer_bias = getattr(layer, "bias", None)
    if isinstance(layer_bias, Tensor):
        nn.init.constant_(layer_bias, bias)
    return layer


def _check_features(name: str, x: Tensor, ndim: int, layout: str) -> None:
    if x.ndim != ndim:
        raise ValueError(f"{name} expects a {ndim}-d tensor {layout}, got shape {tuple(x.shape)}")


class ChannelAttention(nn.Module):
    """Channel attention over a short sequence of frames (the paper's Fig. 5, upper branch).

    Input ``(B, T, c, h, w)``: the conv features of the ``T`` frames an observation stacks,
    oldest first. For every frame, a global max-pool and a global average-pool over
    ``(h, w)`` each give a ``c``-vector; one MLP shared by both (``c -> c // reduction -> c``
    with a ReLU between) maps each and the two results are summed into the frame's channel
    descriptor. The ``T`` descriptors run through a GRU with hidden size ``c`` from a zero
    state; the sigmoid of its last hidden state gives one weight per channel, ``(B, c)``,
    which is multiplied into the LAST frame's features. Output ``(B, c, h, w)``.

    Why the recurrence runs over the frame stack and not across environment steps: PPO
    shuffles transitions into minibatches, so a hidden state carried from step to step
    would have to be stored with the rollout, replayed by truncated backpropagation through
    time over contiguous stored sequences, and reset at every episode boundary. The frame
    stack already gives each sample a genuine temporal sequence (the last ``T`` frames of
    the scene), so the GRU sees how the scene moved while every forward pass stays
    stateless and each transition can be trained on alone, in any order. With ``T = 1`` the
    block is a one-step GRU from the zero state: still a valid gate, only without motion.

    The GRU's hidden state is a tanh output in (-1, 1), so the weights lie in
    (sigmoid(-1), sigmoid(1)) = (0.269, 0.731): the block rescales channels relative to
    each other by at most a factor of about 2.7, it cannot shut a channel fully.
    """

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        if channels < 1 or reduction < 1:
            raise ValueError(
                f"ChannelAttention needs channels >= 1 and reduction >= 1, "
                f"got channels={channels}, reduction={reduction}"
            )
        self.channels = channels
        squeezed = max(1, channels // reduction)
        # CleanRL-style init: gain sqrt(2) before a ReLU, 1 elsewhere, zero biases; the GRU
        # gets orthogonal weights with gain 1, as in CleanRL's recurrent PPO.
        self.mlp = nn.Sequential(
            layer_init(nn.Linear(channels, squeezed)),
            nn.ReLU(),
            layer_init(nn.Linear(squeezed, channels), gain=1.0),
        )
        self.gru = nn.GRU(channels, channels, batch_first=True)
        self.gate = nn.Sigmoid()
        for name, p in self.gru.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(p, 1.0)
            else:
                nn.init.zeros_(p)

    def descriptors(self, x: Tensor) -> Tensor:
        """Per-frame channel descriptors ``mlp(maxpool) + mlp(avgpool)``, shape (B, T, c)."""
        _check_features("ChannelAttention", x, 5, "(B, T, c, h, w)")
        if x.shape[2] != self.channels:
            raise ValueError(
                f"ChannelAttention was built for {self.channels} channels, got {x.shape[2]}"
            )
        pooled_max = x.amax(dim=(-2, -1))
        pooled_avg = x.mean(dim=(-2, -1))
        return self.mlp(pooled_max) + self.mlp(pooled_avg)

    def attention_weights(self, x: Tensor) -> Tensor:
        """Channel weights in (0, 1) for features ``(B, T, c, h, w)``, shape (B, c)."""
        _, last_hidden = self.gru(self.descriptors(x))  # (1, B, c): one layer, one direction
        return self.gate(last_hidden[0])

    def forward(self, x: Tensor) -> Tensor:
        """Gate the last frame's features: ``(B, T, c, h, w) -> (B, c, h, w)``."""
        weights = self.attention_weights(x)
        return x[:, -1] * weights[:, :, None, None]


class SpatialAttention(nn.Module):
    """Spatial attention (the paper's Fig. 5, lower branch).

    Input ``(B, c, h, w)``. The channel-wise max and mean give a ``(B, 2, h, w)`` map; two
    convolutions (``2 -> 8 -> 1``, kernel ``kernel_size``, zero padding that keeps ``h`` and
    ``w``, a ReLU between) and a sigmoid turn it into one weight per location,
    ``(B, 1, h, w)``, multiplied into every channel. Output ``(B, c, h, w)``.
    """

    def __init__(self, kernel_size: int = 7, hidden_channels: int = 8) -> None:
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(
                f"SpatialAttention.kernel_size must be odd and >= 1 (padding keeps h, w), "
                f"got {kernel_size}"
            )
        if hidden_channels < 1:
            raise ValueError(
                f"SpatialAttention.hidden_channels must be >= 1, got {hidden_channels}"
            )
        pad = kernel_size // 2
        self.conv1 = layer_init(nn.Conv2d(2, hidden_channels, kernel_size, padding=pad))
        self.conv2 = layer_init(nn.Conv2d(hidden_channels, 1, kernel_size, padding=pad), gain=1.0)
        self.gate = nn.Sigmoid()

    def attention_weights(self, x: Tensor) -> Tensor:
        """Location weights in (0, 1) for features ``(B, c, h, w)``, shape (B, 1, h, w)."""
        _check_features("SpatialAttention", x, 4, "(B, c, h, w)")
        pooled = torch.cat(
            (x.amax(dim=1, keepdim=True), x.mean(dim=1, keepdim=True)), dim=1
        )  # (B, 2, h, w)
        return self.gate(self.conv2(torch.relu(self.conv1(pooled))))

    def forward(self, x: Tensor) -> Tensor:
        """Gate every location of ``(B, c, h, w)`` features; same shape out."""
        return x * self.attention_weights(x)
