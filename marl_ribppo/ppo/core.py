"""PPO's arithmetic: generalised advantage estimation, the clipped losses, the minibatch
update and the learning-rate schedule (Algorithm 1), shared by every PPO learner: the ego's
(`marl_ribppo.ppo.trainer`) and the adversaries' (`marl_ribppo.adversary.trainer`), which
also share the loop around them (`marl_ribppo.ppo.loop`).

Kept apart from the training loops so that each piece is checked against hand computations,
and so that a fix to PPO lands in every learner at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from torch import Tensor

from marl_ribppo.nets.frames import frame_ids, minibatch_frames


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


def bootstrap_truncations(
    rewards: Tensor, truncated: Tensor, final_values: Tensor, gamma: float
) -> Tensor:
    """Rewards with ``gamma V(s_final)`` added where an episode was truncated, shape (N,).

    GAE cuts the return at every episode end (``done = terminated or truncated``). A
    termination is a real end, but a truncation (the time limit) is not: the episode would
    have gone on, so its last reward gets the discounted value of the final observation,
    which same-step autoreset reports in ``infos["final_obs"]`` (Pardo et al. 2018, "Time
    Limits in Reinforcement Learning"; Stable-Baselines3 does the same). ``truncated`` is
    True only for truncations that are not also terminations; ``final_values`` holds
    V(s_final) there (any value elsewhere).
    """
    return rewards + gamma * final_values * truncated.to(rewards.dtype)


class ReturnNormalizer:
    """Training rewards divided by a running standard deviation of the discounted return.

    Per environment, ``g <- gamma g + r`` (reset to 0 after an episode ends); the variance of
    every ``g`` seen is tracked with Chan's parallel update, and the reward fed to PPO is
    ``r / sqrt(var + eps)``. Returns then have unit scale whatever the reward weights, so
    the value function's targets are O(1) and its clipped loss (``clip_coef`` on value
    changes) can follow them; this is gymnasium's ``NormalizeReward`` and CleanRL's
    continuous-control recipe. The statistics are part of the checkpoint.
    """

    def __init__(self, num_envs: int, gamma: float, epsilon: float = 1e-8) -> None:
        import numpy as np

        self.gamma = gamma
        self.epsilon = epsilon
        self.returns = np.zeros(num_envs)
        self.mean = 0.0
        self.var = 1.0
        self.count = 1e-4

    def __call__(self, rewards: Any, dones: Any) -> Any:
        """Scale one step of rewards (N,); ``dones`` (N,) marks episodes that just ended."""
        import numpy as np

        rewards = np.asarray(rewards, dtype=np.float64)
        self.returns = self.returns * self.gamma + rewards
        self._update(self.returns)
        self.returns[np.asarray(dones, dtype=bool)] = 0.0
        return rewards / np.sqrt(self.var + self.epsilon)

    def _update(self, x: Any) -> None:
        batch_mean, batch_var, n = float(x.mean()), float(x.var()), x.size
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta * delta * self.count * n / total
        self.var = m2 / total
        self.count = total

    def state_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.mean, self.var, self.count = (float(state[k]) for k in ("mean", "var", "count"))


class PPOSettings(Protocol):
    """The hyperparameters `ppo_update` and `set_learning_rate` read (the ego's
    `TrainConfig` and the adversary's `AdversaryConfig` both have them, read-only)."""

    @property
    def seed(self) -> int: ...

    @property
    def learning_rate(self) -> float: ...

    @property
    def anneal_lr(self) -> bool: ...

    @property
    def anneal_start(self) -> int: ...

    @property
    def total_steps(self) -> int: ...

    @property
    def update_epochs(self) -> int: ...

    @property
    def num_minibatches(self) -> int: ...

    @property
    def clip_coef(self) -> float: ...

    @property
    def vf_coef(self) -> float: ...

    @property
    def ent_coef(self) -> float: ...

    @property
    def max_grad_norm(self) -> float: ...

    @property
    def clip_vloss(self) -> bool: ...

    @property
    def norm_adv(self) -> bool: ...

    @property
    def target_kl(self) -> float: ...


@dataclass
class Rollout:
    """One update's storage over ``streams`` (an env, or an adversary slot of an env):
    tensors of shape ``(steps, streams, ...)`` (CleanRL's buffers).

    ``starts[t]`` marks a stream whose episode (or an adversary's life) starts at ``t``
    (GAE cuts there); ``valid[t]`` whether the stream's transition at ``t`` counts (False
    for an adversary that has crashed or a departed agent, whose slot keeps stepping);
    ``masks`` the shield's action masks (all True without a shield).
    """

    obs: Tensor
    actions: Tensor
    logprobs: Tensor
    rewards: Tensor
    starts: Tensor
    values: Tensor
    valid: Tensor
    masks: Tensor

    @classmethod
    def allocate(
        cls, steps: int, streams: int, obs_shape: tuple[int, ...], n_actions: int
    ) -> Rollout:
        return cls(
            obs=torch.zeros((steps, streams, *obs_shape)),
            actions=torch.zeros((steps, streams), dtype=torch.long),
            logprobs=torch.zeros((steps, streams)),
            rewards=torch.zeros((steps, streams)),
            starts=torch.zeros((steps, streams)),
            values=torch.zeros((steps, streams)),
            valid=torch.ones((steps, streams), dtype=torch.bool),
            masks=torch.ones((steps, streams, n_actions), dtype=torch.bool),
        )

    def batch(
        self, steps: int, advantages: Tensor, returns: Tensor, masked: bool, frames: int = 0
    ) -> Batch:
        """The first ``steps`` steps flattened over time and streams, the invalid
        transitions dropped, with their ``advantages`` and ``returns`` (same shape as the
        rewards); the action masks when ``masked``; with ``frames`` > 1 (observations that
        stack that many frames), the frames' numbers (`marl_ribppo.nets.frames.frame_ids`)."""
        valid = self.valid[:steps].reshape(-1)
        every = bool(valid.all())  # then the flattened storage itself, not a copy

        def flat(x: Tensor, *shape: int) -> Tensor:
            x = x[:steps].reshape(-1, *shape)
            return x if every else x[valid]

        ids = frame_ids(self.obs[:steps], frames) if frames > 1 else None
        return Batch(
            obs=flat(self.obs, *self.obs.shape[2:]),
            actions=flat(self.actions),
            logprobs=flat(self.logprobs),
            advantages=flat(advantages),
            returns=flat(returns),
            values=flat(self.values),
            masks=flat(self.masks, self.masks.shape[-1]) if masked else None,
            frame_ids=None if ids is None else flat(ids, frames),
        )


class Batch(NamedTuple):
    """One update's transitions, flattened over time and streams (invalid ones dropped)."""

    obs: Tensor
    actions: Tensor
    logprobs: Tensor
    advantages: Tensor
    returns: Tensor
    values: Tensor
    masks: Tensor | None = None
    """The shield's action masks (B, n_actions), or None for an unmasked policy."""
    frame_ids: Tensor | None = None
    """(B, k) numbers of the observations' stacked frames (`Rollout.batch`'s ``frames``):
    `ppo_update` then runs a per-frame trunk once per distinct frame of a minibatch."""


def ppo_update(
    agent: Any, optimizer: torch.optim.Optimizer, batch: Batch, hp: PPOSettings, update: int
) -> tuple[PPOLoss, float] | None:
    """``update_epochs`` epochs of minibatch PPO on ``batch``: the last minibatch's loss and
    the mean clip fraction, or None for an empty batch (every stream was invalid).

    The minibatch order comes from a generator keyed by ``(seed, update)``, so a resumed
    run draws what the uninterrupted one would. An epoch whose last approximate KL exceeds
    ``target_kl`` (> 0) ends the update early.
    """
    size = int(batch.obs.shape[0])
    if size == 0:
        return None
    minibatch = max(1, size // hp.num_minibatches)
    order = np.arange(size)
    clipfracs: list[float] = []
    shuffler = np.random.default_rng([hp.seed, update])
    loss: PPOLoss | None = None
    for _epoch in range(hp.update_epochs):
        shuffler.shuffle(order)
        for start in range(0, size, minibatch):
            idx = torch.as_tensor(order[start : start + minibatch])
            mask = batch.masks[idx] if batch.masks is not None else None
            obs = batch.obs.index_select(0, idx)  # the same rows, a faster copy than obs[idx]
            shared = {}  # only for a batch with frame numbers: the adversaries' MLP takes none
            if batch.frame_ids is not None:
                shared["frames"] = minibatch_frames(obs, batch.frame_ids[idx])
            _, new_logprob, entropy, new_value = agent.get_action_and_value(
                obs, batch.actions[idx], mask=mask, **shared
            )
            loss = ppo_loss(
                new_logprob,
                batch.logprobs[idx],
                batch.advantages[idx],
                new_value.flatten(),
                batch.values[idx],
                batch.returns[idx],
                entropy,
                hp.clip_coef,
                hp.vf_coef,
                hp.ent_coef,
                clip_vloss=hp.clip_vloss,
                norm_adv=hp.norm_adv,
            )
            optimizer.zero_grad()
            loss.total.backward()
            torch.nn.utils.clip_grad_norm_(agent.parameters(), hp.max_grad_norm)
            optimizer.step()
            clipfracs.append(float(loss.clipfrac))
        if hp.target_kl > 0 and loss is not None and float(loss.approx_kl) > hp.target_kl:
            break
    assert loss is not None
    return loss, float(np.mean(clipfracs))


def adam(parameters: Any, learning_rate: float) -> torch.optim.Adam:
    """Every PPO learner's optimiser: Adam with CleanRL's ``eps = 1e-5``, its fused kernel
    (one pass over all the weights; a step of the attention network's 425k weights took
    0.5 ms against 2.5 ms for the per-tensor loop on one thread, docs/learner.md)."""
    return torch.optim.Adam(parameters, lr=learning_rate, eps=1e-5, fused=True)


def learning_rate_share(global_step: int, start: int, total: int) -> float:
    """The share of the learning rate at ``global_step`` of a linear schedule from 1 at
    ``start`` to 0 at ``total`` (1 before ``start``)."""
    return 1.0 - min(max(global_step - start, 0) / (total - start), 1.0)


def set_learning_rate(optimizer: torch.optim.Optimizer, hp: PPOSettings, global_step: int) -> float:
    """Set and return the learning rate of the update that starts at ``global_step``.

    Annealed linearly from ``anneal_start`` (0: the run's first step) to ``total_steps``,
    so a resumed run with a larger ``total_steps`` continues the schedule smoothly, and a
    run continued from other weights with ``anneal_start`` at their step count starts from
    the full learning rate.
    """
    lr = hp.learning_rate
    if hp.anneal_lr:
        lr *= learning_rate_share(global_step, hp.anneal_start, hp.total_steps)
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr


def episode_records(infos: dict[str, Any]) -> list[dict[str, float]]:
    """The ``info["episode_metrics"]`` dicts of the vector env's environments whose episode
    just ended (same-step autoreset reports them in ``final_info``)."""
    final = infos.get("final_info")
    if not final or "episode_metrics" not in final:
        return []
    episode, present = final["episode_metrics"], final["_episode_metrics"]
    keys = [k for k in episode if not k.startswith("_")]
    return [{k: float(episode[k][i]) for k in keys} for i in np.flatnonzero(present)]
