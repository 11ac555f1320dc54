"""A two-layer MLP actor-critic on flat observations (the learned adversary's network).

Actor and critic are separate ``obs -> 256 -> 256 -> out`` tanh MLPs (CleanRL's MLP agent);
the interface is `ActorCritic`'s: ``get_value``, ``get_action_and_value``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.distributions import Categorical

from marl_ribppo.config import check_bounds, param
from marl_ribppo.nets.attention import layer_init


@dataclass(frozen=True)
class MLPConfig:
    """Sizes of `MLPActorCritic`."""

    hidden: int = param(256, lo=1, hi=4096)
    """Width of both hidden layers."""

    def __post_init__(self) -> None:
        check_bounds(self, "MLPConfig")


class MLPActorCritic(nn.Module):
    """Separate actor and critic MLPs over ``(B, obs_dim)`` float observations."""

    def __init__(self, obs_dim: int, n_actions: int, config: MLPConfig | None = None) -> None:
        super().__init__()
        self.config = config or MLPConfig()
        self.obs_dim, self.n_actions = int(obs_dim), int(n_actions)
        h = self.config.hidden

        def trunk() -> nn.Sequential:
            return nn.Sequential(
                layer_init(nn.Linear(self.obs_dim, h)),
                nn.Tanh(),
                layer_init(nn.Linear(h, h)),
                nn.Tanh(),
            )

        self.actor = nn.Sequential(trunk(), layer_init(nn.Linear(h, n_actions), gain=0.01))
        self.critic = nn.Sequential(trunk(), layer_init(nn.Linear(h, 1), gain=1.0))

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def _check(self, obs: Tensor) -> None:
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"expected observations of shape (B, {self.obs_dim}), got {tuple(obs.shape)}"
            )

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``(logits (B, n_actions), value (B,))``."""
        self._check(obs)
        return self.actor(obs), self.critic(obs).squeeze(-1)

    def get_value(self, obs: Tensor, mask: Tensor | None = None) -> Tensor:
        del mask  # the adversary acts unmasked
        self._check(obs)
        return self.critic(obs).squeeze(-1)

    def get_action_and_value(
        self, obs: Tensor, action: Tensor | None = None, mask: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(action, log_prob, entropy, value)``, each (B,); samples when ``action`` is None."""
        del mask
        logits, value = self.forward(obs)
        dist = Categorical(logits=logits)
        if action is None:
            action = dist.sample()
        action = action.long()
        return action, dist.log_prob(action), dist.entropy(), value

    def greedy(self, obs: Tensor) -> Tensor:
        """The most likely action of each observation (B,)."""
        return torch.argmax(self.forward(obs)[0], dim=-1)


__all__ = ["MLPActorCritic", "MLPConfig"]
