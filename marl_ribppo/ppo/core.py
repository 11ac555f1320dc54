"""PPO's arithmetic: generalised advantage estimation and the clipped losses (Algorithm 1).

Kept apart from the training loop so that each piece is checked against hand computations.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    dones: Tensor,
    next_value: Tensor,
    next_done: Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[Tensor, Tensor]:
    """Advantages and returns of a rollout, shape (T, N) each.

    ``dones[t]`` says whether the observation at step t began a new episode (CleanRL's
    convention: the step before it ended one), ``next_done`` the same for the observation
    after the last step. With delta_t = r_t + gamma V(s_{t+1}) (1 - d_{t+1}) - V(s_t),
    A_t = delta_t + gamma lambda (1 - d_{t+1}) A_{t+1}, and returns = A + V.
    (``gae_lambda`` is GAE's lambda, not the risk field's exponent.)
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        if t == steps - 1:
            not_done = 1.0 - next_done
            following = next_value
        else:
            not_done = 1.0 - dones[t + 1]
            following = values[t + 1]
        delta = rewards[t] + gamma * following * not_done - values[t]
        last = delta + gamma * gae_lambda * not_done * last
        advantages[t] = last
    return advantages, advantages + values


class PPOLoss(NamedTuple):
    """The terms of one minibatch update (``total`` is what is minimised)."""

    total: Tensor
    policy: Tensor
    value: Tensor
    entropy: Tensor
    approx_kl: Tensor
    clipfrac: Tensor


def ppo_loss(
    new_log_prob: Tensor,
    old_log_prob: Tensor,
    advantages: Tensor,
    new_value: Tensor,
    old_value: Tensor,
    returns: Tensor,
    entropy: Tensor,
    clip_coef: float,
    vf_coef: float,
    ent_coef: float,
    clip_vloss: bool = True,
    norm_adv: bool = True,
) -> PPOLoss:
    """The clipped surrogate, value loss and entropy bonus (Schulman et al. 2017).

    policy = mean(max(-A r, -A clip(r, 1 - eps, 1 + eps))) with r = exp(new - old);
    value = 0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)) when
    ``clip_vloss``, else 0.5 mean((V - R)^2); total = policy - ent_coef H + vf_coef value.
    ``approx_kl`` is the low-variance estimator mean((r - 1) - log r).
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    if norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    policy_loss = torch.max(
        -advantages * ratio, -advantages * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    ).mean()
    if clip_vloss:
        unclipped = (new_value - returns) ** 2
        clipped_value = old_value + torch.clamp(new_value - old_value, -clip_coef, clip_coef)
        value_loss = 0.5 * torch.max(unclipped, (clipped_value - returns) ** 2).mean()
    else:
        value_loss = 0.5 * ((new_value - returns) ** 2).mean()
    entropy_mean = entropy.mean()
    total = policy_loss - ent_coef * entropy_mean + vf_coef * value_loss
    return PPOLoss(total, policy_loss, value_loss, entropy_mean, approx_kl, clipfrac)
