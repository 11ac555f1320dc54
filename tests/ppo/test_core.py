"""GAE and the clipped PPO loss against hand computations."""

import functools
import math

import numpy as np
import pytest
import torch

from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.core import compute_gae, ppo_loss

approx = functools.partial(pytest.approx, rel=1e-5, abs=1e-6)  # float32 arithmetic


def test_gae_single_env_by_hand():
    # 3 steps, no episode boundary, gamma 0.9, lambda 0.8
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    dones = torch.zeros(3, 1)
    next_value, next_done = torch.tensor([2.0]), torch.tensor([0.0])
    adv, ret = compute_gae(r, v, dones, next_value, next_done, gamma=0.9, gae_lambda=0.8)
    d2 = 2.0 + 0.9 * 2.0 - 1.5  # 2.3
    d1 = 0.0 + 0.9 * 1.5 - 1.0  # 0.35
    d0 = 1.0 + 0.9 * 1.0 - 0.5  # 1.4
    a2 = d2
    a1 = d1 + 0.9 * 0.8 * a2
    a0 = d0 + 0.9 * 0.8 * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2]))
    torch.testing.assert_close(ret, adv + v)


def test_gae_stops_at_episode_boundaries():
    # the observation at t=2 starts a new episode: no bootstrap from it into t=1
    r = torch.tensor([[1.0], [1.0], [1.0]])
    v = torch.tensor([[0.0], [0.0], [5.0]])
    dones = torch.tensor([[0.0], [0.0], [1.0]])
    adv, _ = compute_gae(r, v, dones, torch.tensor([0.0]), torch.tensor([1.0]), 0.99, 0.95)
    assert adv[1, 0].item() == approx(1.0)  # r only: the next state belongs to another episode
    assert adv[2, 0].item() == approx(1.0 - 5.0)  # next_done: no bootstrap
    assert adv[0, 0].item() == approx(1.0 + 0.99 * 0.0 - 0.0 + 0.99 * 0.95 * 1.0)


def test_clipped_surrogate_and_value_loss_by_hand():
    old = torch.log(torch.tensor([0.5, 0.5]))
    new = torch.log(torch.tensor([0.8, 0.2]))  # ratios 1.6 and 0.4
    adv = torch.tensor([1.0, -1.0])
    loss = ppo_loss(
        new,
        old,
        adv,
        new_value=torch.tensor([1.0, 0.0]),
        old_value=torch.tensor([0.5, 0.5]),
        returns=torch.tensor([2.0, 0.0]),
        entropy=torch.tensor([0.3, 0.5]),
        clip_coef=0.2,
        vf_coef=0.5,
        ent_coef=0.01,
        clip_vloss=True,
        norm_adv=False,
    )
    # policy term is max(-A r, -A clip(r)): s0 max(-1.6, -1.2) = -1.2; s1 max(0.4, 0.8) = 0.8
    assert loss.policy.item() == approx((-1.2 + 0.8) / 2)
    # value: s0 unclipped (1-2)^2 = 1, clipped V = 0.5 + clip(0.5) = 0.7 -> (0.7-2)^2 = 1.69 -> 1.69
    #        s1 unclipped 0, clipped 0.5 + clip(-0.5) = 0.3 -> 0.09 -> 0.09
    assert loss.value.item() == approx(0.5 * (1.69 + 0.09) / 2)
    assert loss.entropy.item() == approx(0.4)
    assert loss.total.item() == approx(-0.2 - 0.01 * 0.4 + 0.5 * 0.5 * (1.69 + 0.09) / 2)
    assert loss.clipfrac.item() == approx(1.0)
    log_r = torch.log(torch.tensor([1.6, 0.4]))
    assert loss.approx_kl.item() == approx(((torch.tensor([1.6, 0.4]) - 1) - log_r).mean().item())


def test_value_loss_without_clipping_and_advantage_normalisation():
    lp = torch.zeros(4)
    adv = torch.tensor([1.0, 2.0, 3.0, 4.0])
    loss = ppo_loss(
        lp,
        lp,
        adv,
        torch.zeros(4),
        torch.zeros(4),
        torch.ones(4),
        torch.zeros(4),
        0.2,
        1.0,
        0.0,
        clip_vloss=False,
        norm_adv=True,
    )
    assert loss.value.item() == approx(0.5)
    # ratio 1 everywhere: policy loss = -mean(normalised A) = 0
    assert loss.policy.item() == approx(0.0, abs=1e-7)
    assert math.isclose(loss.approx_kl.item(), 0.0, abs_tol=1e-9)


def test_a_truncated_episode_is_bootstrapped_from_its_final_observation():
    """Hand case, gamma 0.9, lambda 1, two envs over two steps. Env 0 is truncated at step
    1 (time limit) with V(final obs) = 10: its last reward becomes 1 + 0.9 * 10 = 10 and the
    return at step 0 is 1 + 0.9 * 10 = 10. Env 1 terminates at step 1 (a crash): no
    bootstrap, returns 1 + 0.9 * 1 = 1.9 and 1."""
    from marl_ribppo.ppo.core import bootstrap_truncations

    gamma = 0.9
    rewards = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    truncated_only = torch.tensor([True, False])  # env 0 truncated, env 1 terminated
    final_values = torch.tensor([10.0, 99.0])  # env 1's value must not enter
    rewards[1] = bootstrap_truncations(rewards[1], truncated_only, final_values, gamma)
    assert rewards[1].tolist() == pytest.approx([10.0, 1.0])
    values = torch.zeros((2, 2))
    dones = torch.zeros((2, 2))
    next_done = torch.tensor([1.0, 1.0])  # both episodes ended after step 1
    _adv, returns = compute_gae(
        rewards, values, dones, torch.tensor([123.0, 123.0]), next_done, gamma, 1.0
    )
    assert returns[:, 0].tolist() == pytest.approx([1.0 + 0.9 * 10.0, 10.0])
    assert returns[:, 1].tolist() == pytest.approx([1.9, 1.0])


def test_return_normalizer_divides_by_the_running_std_of_the_discounted_return():
    from marl_ribppo.ppo.core import ReturnNormalizer

    norm = ReturnNormalizer(num_envs=2, gamma=0.5)
    out = norm(np.array([2.0, 4.0]), np.array([False, True]))
    # returns g = [2, 4]: Chan's update from (mean 0, var 1, count 1e-4) with a batch of
    # mean 3, var 1, n 2 gives mean ~3 and var ~1 + 9 * 1e-4 / 2.0001 / 2.0001 * 2 ...
    expected_var = (1.0 * 1e-4 + 1.0 * 2 + 9.0 * 1e-4 * 2 / 2.0001) / 2.0001
    assert norm.var == pytest.approx(expected_var)
    assert out.tolist() == pytest.approx(
        [2.0 / np.sqrt(expected_var + 1e-8), 4.0 / np.sqrt(expected_var + 1e-8)]
    )
    assert norm.returns.tolist() == [2.0, 0.0]  # env 1's episode ended: its return restarts
    norm(np.array([1.0, 1.0]), np.array([False, False]))
    assert norm.returns.tolist() == [2.0, 1.0]  # 0.5 * 2 + 1, 0.5 * 0 + 1
    state = norm.state_dict()
    other = ReturnNormalizer(2, 0.5)
    other.load_state_dict(state)
    assert other.state_dict() == state


def test_an_interval_stops_where_its_quantity_does():
    import numpy as np

    from marl_ribppo.ppo.evaluate import (
        FRACTION,
        METRICS,
        NONNEGATIVE,
        format_report,
        mean_interval,
    )

    # Three calm episodes and one with a large speed variance: mean 2.5, sample std 5,
    # t(0.975, 3) = 3.1824, so the t interval is 2.5 -/+ 7.956.
    values = np.array([0.0, 0.0, 0.0, 10.0])
    free = mean_interval(values)
    assert free["mean"] == 2.5 and abs(free["ci_low"] - (2.5 - 7.956)) < 1e-3
    cut = mean_interval(values, bounds=NONNEGATIVE)
    assert cut["ci_low"] == 0.0 and cut["ci_high"] == free["ci_high"]
    share = mean_interval(np.array([1.0, 1.0, 1.0, 0.0]), bounds=FRACTION)
    assert share["ci_high"] == 1.0 and share["ci_low"] < 0.75
    # The report's columns line up whatever the metric's name.
    report = {"algo": "ppo", "scenario": "normal", "episodes": 4, "seed": 0}
    report |= {key: {"mean": 1.0, "ci_low": 0.5, "ci_high": 1.5} for key in METRICS}
    rows = format_report(report).splitlines()[2:]
    assert len(rows) == len(METRICS) and len({row.index("[") for row in rows}) == 1


def _settings(**changes):
    from types import SimpleNamespace

    base = dict(
        seed=0,
        learning_rate=1e-3,
        anneal_lr=True,
        anneal_start=0,
        total_steps=100,
        update_epochs=3,
        num_minibatches=2,
        clip_coef=0.2,
        vf_coef=0.5,
        ent_coef=0.0,
        max_grad_norm=0.5,
        clip_vloss=True,
        norm_adv=True,
        target_kl=0.0,
    )
    return SimpleNamespace(**{**base, **changes})


def _batch(size):
    from marl_ribppo.ppo.core import Batch

    g = torch.Generator().manual_seed(1)
    return Batch(
        obs=torch.randn(size, 4, generator=g),
        actions=torch.randint(0, 5, (size,), generator=g),
        logprobs=torch.full((size,), math.log(0.2)),
        advantages=torch.randn(size, generator=g),
        returns=torch.randn(size, generator=g),
        values=torch.zeros(size),
    )


def test_ppo_update_runs_every_minibatch_of_every_epoch_unless_the_kl_stops_it():
    from marl_ribppo.nets.mlp import MLPActorCritic, MLPConfig
    from marl_ribppo.ppo.core import ppo_update

    def steps_taken(hp, size=8):
        torch.manual_seed(0)
        agent = MLPActorCritic(4, 5, MLPConfig(8))
        optimizer = torch.optim.Adam(agent.parameters(), lr=1e-2)
        calls = []
        step = optimizer.step
        optimizer.step = lambda *a, **k: (calls.append(1), step(*a, **k))[1]
        result = ppo_update(agent, optimizer, _batch(size), hp, update=1)
        return len(calls), result

    # 3 epochs of 8 / 2 = 4-transition minibatches: 6 optimiser steps
    n, (loss, clipfrac) = steps_taken(_settings())
    assert n == 6 and 0.0 <= clipfrac <= 1.0 and math.isfinite(loss.total.item())
    # the first epoch moves the policy, so any positive KL above 1e-12 ends the update
    assert steps_taken(_settings(target_kl=1e-12))[0] == 2
    # an empty batch (every stream invalid, as an adversary whose slots all crashed): no step
    assert steps_taken(_settings(), size=0) == (0, None)


def test_the_schedule_is_the_same_function_for_every_learner():
    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.ppo.core import set_learning_rate

    optimizer = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1.0)
    assert set_learning_rate(optimizer, _settings(), 25) == pytest.approx(0.75e-3)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(0.75e-3)
    assert set_learning_rate(optimizer, _settings(anneal_start=50), 25) == 1e-3
    adversary = AdversaryConfig(total_steps=1000)
    assert set_learning_rate(optimizer, adversary, 250) == pytest.approx(0.75 * 3e-4)
    with pytest.raises(ConfigError, match="anneal_start"):
        AdversaryConfig(total_steps=1000, anneal_start=1000)


def test_a_rollouts_batch_keeps_the_valid_transitions_in_time_major_order():
    from marl_ribppo.ppo.core import Rollout

    ro = Rollout.allocate(3, 2, (1,), 5)
    ro.obs[:, :, 0] = torch.tensor([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
    ro.valid[1, 0] = False  # stream 0's adversary crashed at step 1
    ro.valid[2, 1] = False
    adv = torch.arange(6.0).reshape(3, 2)
    batch = ro.batch(3, adv, adv + 10.0, masked=True)
    assert batch.obs[:, 0].tolist() == [0.0, 1.0, 3.0, 4.0]
    assert batch.advantages.tolist() == [0.0, 1.0, 3.0, 4.0]
    assert batch.returns.tolist() == [10.0, 11.0, 13.0, 14.0]
    assert batch.masks is not None and batch.masks.shape == (4, 5)
    assert ro.batch(2, adv[:2], adv[:2], masked=False).masks is None
