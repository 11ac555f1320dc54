"""Tests of `marl_ribppo.nets`: attention blocks and the two actor-critic architectures."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest
import torch
from torch import Tensor, nn
from torch.distributions import Categorical
from torch.utils.hooks import RemovableHandle

from marl_ribppo.nets import (
    ARCHITECTURES,
    MASKED_LOGIT,
    AttentionActor,
    AttentionActorCritic,
    AttentionCritic,
    ChannelAttention,
    CNNActorCritic,
    NetConfig,
    SpatialAttention,
    build_actor_critic,
    count_parameters,
)

N_ACTIONS = 5
H, W = 32, 90  # the default raster
SMALL_HW = (12, 20)  # a small image for the many-sample tests


def _obs(batch: int, shape: tuple[int, ...], seed: int = 0) -> Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand((batch, *shape), generator=g)


def _all_masks(repeat: int) -> Tensor:
    """Every non-empty subset of the actions as a mask row, each ``repeat`` times."""
    rows = [m for m in itertools.product([False, True], repeat=N_ACTIONS) if any(m)]
    return torch.tensor(rows * repeat, dtype=torch.bool)


def _replace_output(module: nn.Module, fn: Callable[[Tensor], Tensor]) -> RemovableHandle:
    """Forward hook that replaces ``module``'s output by ``fn(output)``; returns the handle."""
    return module.register_forward_hook(lambda _m, _inp, out: fn(out))


# ----------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("frames", [1, 4])
def test_channel_attention_shapes(frames: int) -> None:
    torch.manual_seed(0)
    block = ChannelAttention(32, reduction=4)
    x = torch.rand(3, frames, 32, 8, 23)
    weights = block.attention_weights(x)
    assert block(x).shape == (3, 32, 8, 23)
    assert weights.shape == (3, 32)
    # sigmoid of a GRU (tanh-bounded) state: strictly inside (sigmoid(-1), sigmoid(1))
    lo, hi = torch.sigmoid(torch.tensor(-1.0)), torch.sigmoid(torch.tensor(1.0))
    assert bool(((weights > lo) & (weights < hi)).all())


def test_spatial_attention_shapes() -> None:
    torch.manual_seed(0)
    block = SpatialAttention(kernel_size=7)
    x = torch.rand(3, 32, 8, 23)
    assert block(x).shape == x.shape
    weights = block.attention_weights(x)
    assert weights.shape == (3, 1, 8, 23)
    assert bool(((weights > 0) & (weights < 1)).all())


@pytest.mark.parametrize("kind", ARCHITECTURES)
@pytest.mark.parametrize("frames", [1, 4])
def test_network_shapes(kind: str, frames: int) -> None:
    channels = 4 if kind == "attention" else 3
    obs_shape = (frames * channels, H, W)
    torch.manual_seed(0)
    net = build_actor_critic(kind, obs_shape, N_ACTIONS, channels)
    assert net.frames == frames
    # convs of stride 4 and 2 with padding k // 2: 32 x 90 -> 8 x 23 -> 4 x 12
    assert net.actor.encoder.feature_dim == 32 * 4 * 12
    obs = _obs(2, obs_shape)
    logits, value = net(obs)
    assert logits.shape == (2, N_ACTIONS)
    assert value.shape == (2,)
    assert net.get_value(obs).shape == (2,)
    action, log_prob, entropy, value2 = net.get_action_and_value(obs)
    for t in (action, log_prob, entropy, value2):
        assert t.shape == (2,)
    assert action.dtype == torch.int64
    assert torch.equal(value, value2)


def test_actor_and_critic_alone() -> None:
    torch.manual_seed(0)
    actor = AttentionActor((8, H, W), N_ACTIONS, 4)
    critic = AttentionCritic((8, H, W), N_ACTIONS, 4)
    obs = _obs(2, (8, H, W))
    logits = actor(obs)
    assert logits.shape == (2, N_ACTIONS)
    assert critic(obs, torch.softmax(logits, -1)).shape == (2,)
    # separate trunks: no parameter is shared between the two
    assert not {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}


# ------------------------------------------------------------------- gating is real


def test_zero_channel_weight_zeroes_that_channel() -> None:
    torch.manual_seed(0)
    block = ChannelAttention(8, reduction=2)
    x = torch.rand(2, 4, 8, 5, 6) + 0.1  # strictly positive: a zero can only come from the gate
    plain = block(x)
    assert torch.equal(plain, x[:, -1] * block.attention_weights(x)[:, :, None, None])
    j = 3

    def zero_channel(w: Tensor) -> Tensor:
        w = w.clone()
        w[:, j] = 0.0
        return w

    handle = _replace_output(block.gate, zero_channel)
    try:
        gated = block(x)
    finally:
        handle.remove()
    assert bool((gated[:, j] == 0).all())
    others = [c for c in range(8) if c != j]
    assert torch.equal(gated[:, others], plain[:, others])


def test_zero_spatial_weight_zeroes_that_location() -> None:
    torch.manual_seed(0)
    block = SpatialAttention(kernel_size=3)
    x = torch.rand(2, 6, 5, 7) + 0.1
    plain = block(x)
    assert torch.equal(plain, x * block.attention_weights(x))
    r, c = 2, 4

    def zero_location(w: Tensor) -> Tensor:
        w = w.clone()
        w[..., r, c] = 0.0
        return w

    handle = _replace_output(block.gate, zero_location)
    try:
        gated = block(x)
    finally:
        handle.remove()
    assert bool((gated[..., r, c] == 0).all())
    keep = torch.ones(5, 7, dtype=torch.bool)
    keep[r, c] = False
    assert torch.equal(gated[..., keep], plain[..., keep])


# ------------------------------------------------------------- the time axis is used


def test_channel_attention_depends_on_earlier_frame_order() -> None:
    torch.manual_seed(0)
    block = ChannelAttention(8, reduction=2)
    x = torch.rand(2, 4, 8, 5, 6)
    permuted = x[:, [2, 0, 1, 3]]  # same last frame, earlier frames reordered
    assert torch.equal(permuted[:, -1], x[:, -1])
    w, w_perm = block.attention_weights(x), block.attention_weights(permuted)
    assert (w - w_perm).abs().max() > 1e-4
    assert (block(x) - block(permuted)).abs().max() > 1e-4
    # and the earlier frames matter at all: the full stack differs from the last frame alone
    assert (w - block.attention_weights(x[:, -1:])).abs().max() > 1e-4


def test_channel_attention_single_frame_is_one_gru_step() -> None:
    """With T = 1 the weights are sigmoid(h1), h1 = one GRU step from h0 = 0, computed by hand
    (PyTorch's GRU equations with h0 = 0: h1 = (1 - z) * n)."""
    torch.manual_seed(0)
    block = ChannelAttention(8, reduction=2)
    with torch.no_grad():  # non-zero biases so that every term of the formula counts
        for name, p in block.named_parameters():
            if "bias" in name:
                p.normal_()
    x = torch.rand(3, 1, 8, 5, 6)
    last = x[:, 0]
    lin1, lin2 = block.mlp[0], block.mlp[2]

    def mlp(v: Tensor) -> Tensor:
        return lin2(torch.relu(lin1(v)))

    d = mlp(last.amax(dim=(-2, -1))) + mlp(last.mean(dim=(-2, -1)))
    gru = dict(block.gru.named_parameters())  # gates stacked in PyTorch's order r, z, n
    w_ir, w_iz, w_in = gru["weight_ih_l0"].chunk(3)
    b_ir, b_iz, b_in = gru["bias_ih_l0"].chunk(3)
    b_hr, b_hz, b_hn = gru["bias_hh_l0"].chunk(3)
    r = torch.sigmoid(d @ w_ir.T + b_ir + b_hr)
    z = torch.sigmoid(d @ w_iz.T + b_iz + b_hz)
    n = torch.tanh(d @ w_in.T + b_in + r * b_hn)
    expected = torch.sigmoid((1 - z) * n)
    torch.testing.assert_close(block.attention_weights(x), expected)
    torch.testing.assert_close(block(x), last * expected[:, :, None, None])


def test_attention_network_reads_earlier_frames() -> None:
    torch.manual_seed(0)
    net = AttentionActorCritic((4 * 4, *SMALL_HW), N_ACTIONS, 4)
    obs = _obs(2, (4 * 4, *SMALL_HW))
    frames = obs.reshape(2, 4, 4, *SMALL_HW)
    permuted = frames[:, [1, 0, 2, 3]].reshape(obs.shape)
    logits, value = net(obs)
    logits_p, value_p = net(permuted)
    assert (logits - logits_p).abs().max() > 0
    assert (value - value_p).abs().max() > 0


# ------------------------------------------------------------------- masks, sampling


@pytest.mark.parametrize("kind", ARCHITECTURES)
def test_masked_sampling_never_picks_a_masked_action(kind: str) -> None:
    obs_shape = (2 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = build_actor_critic(kind, obs_shape, N_ACTIONS, 4)
    mask = _all_masks(repeat=8)  # all 31 non-empty masks, 248 rows
    obs = _obs(len(mask), obs_shape)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for draw in range(10):
            generator = gen if draw % 2 else None  # both sampling paths
            action, log_prob, entropy, value = net.get_action_and_value(
                obs, mask=mask, generator=generator
            )
            assert bool(mask[torch.arange(len(mask)), action].all())
            for t in (log_prob, entropy, value):
                assert bool(torch.isfinite(t).all())
        # the masked distribution is the softmax over the allowed actions only
        logits, _ = net(obs, mask=mask)
        assert bool((logits[~mask] == MASKED_LOGIT).all())
        probs = torch.softmax(logits, -1)
        assert bool((probs[~mask] == 0).all())
        raw = net.actor(obs)
        allowed_probs = torch.softmax(raw.masked_fill(~mask, float("-inf")), -1)
        torch.testing.assert_close(probs, allowed_probs)
        p_log_p = torch.where(mask, allowed_probs * allowed_probs.log(), torch.zeros(()))
        _, _, entropy, _ = net.get_action_and_value(obs, mask=mask)
        torch.testing.assert_close(entropy, -p_log_p.sum(-1))
        # single-action masks: a certain action, zero entropy
        single = mask.sum(-1) == 1
        assert bool((entropy[single].abs() < 1e-6).all())


@pytest.mark.parametrize("kind", ARCHITECTURES)
def test_acting_runs_the_actor_alone_with_the_logits_of_the_full_pass(kind: str) -> None:
    obs_shape = (3 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = build_actor_critic(kind, obs_shape, N_ACTIONS, 3)
    mask = _all_masks(repeat=2)
    obs = _obs(len(mask), obs_shape, seed=3)
    critic_calls: list[int] = []
    handle = net.critic.register_forward_hook(lambda *_: critic_calls.append(1))
    with torch.no_grad():
        for m in (None, mask):
            full, _ = net(obs, mask=m)
            assert len(critic_calls) == 1
            alone = net.logits(obs, mask=m)
            assert len(critic_calls) == 1  # the critic did not run
            assert torch.equal(alone, full)
            critic_calls.clear()
    handle.remove()


def test_given_actions_are_evaluated() -> None:
    obs_shape = (2 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = AttentionActorCritic(obs_shape, N_ACTIONS, 4)
    mask = _all_masks(repeat=1)
    obs = _obs(len(mask), obs_shape)
    allowed_action = mask.float().argmax(-1)  # the first allowed action of each row
    with torch.no_grad():
        action, log_prob, entropy, _ = net.get_action_and_value(obs, allowed_action, mask=mask)
        assert torch.equal(action, allowed_action)
        logits, _ = net(obs, mask=mask)
        torch.testing.assert_close(log_prob, Categorical(logits=logits).log_prob(allowed_action))
        torch.testing.assert_close(entropy, Categorical(logits=logits).entropy())
        # without a mask: the plain policy's log-probabilities
        every = torch.arange(N_ACTIONS).repeat(len(mask) // N_ACTIONS + 1)[: len(mask)]
        _, log_prob, _, _ = net.get_action_and_value(obs, every)
        torch.testing.assert_close(log_prob, Categorical(logits=net.actor(obs)).log_prob(every))
        # integer masks are accepted like bool masks
        _, log_prob_int, _, _ = net.get_action_and_value(obs, allowed_action, mask=mask.int())
        assert bool(torch.isfinite(log_prob_int).all())


def test_sampling_with_a_generator_is_reproducible() -> None:
    obs_shape = (4, *SMALL_HW)
    torch.manual_seed(0)
    net = CNNActorCritic(obs_shape, N_ACTIONS, 4)
    obs = _obs(64, obs_shape)
    a1 = net.get_action_and_value(obs, generator=torch.Generator().manual_seed(5))[0]
    a2 = net.get_action_and_value(obs, generator=torch.Generator().manual_seed(5))[0]
    assert torch.equal(a1, a2)


def test_bad_inputs_give_clear_errors() -> None:
    obs_shape = (2 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = AttentionActorCritic(obs_shape, N_ACTIONS, 4)
    obs = _obs(2, obs_shape)
    with pytest.raises(ValueError, match="at least one allowed"):
        net.get_action_and_value(obs, mask=torch.tensor([[True] * 5, [False] * 5]))
    with pytest.raises(ValueError, match="mask must have shape"):
        net(obs, mask=torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="expected observations of shape"):
        net(_obs(2, (4, *SMALL_HW)))
    with pytest.raises(TypeError, match="float observations"):
        net((obs * 255).to(torch.uint8))
    with pytest.raises(ValueError, match="whole number of frames"):
        AttentionActorCritic((10, *SMALL_HW), N_ACTIONS, 4)
    with pytest.raises(ValueError, match="unknown network kind"):
        build_actor_critic("transformer", obs_shape, N_ACTIONS, 4)
    with pytest.raises(ValueError, match="spatial_kernel: must be odd"):
        NetConfig(spatial_kernel=4)
    with pytest.raises(ValueError, match="hidden"):
        NetConfig(hidden=0)


# ------------------------------------------------------------- critic/actor coupling


@pytest.mark.parametrize("kind", ARCHITECTURES)
def test_value_loss_does_not_reach_the_actor(kind: str) -> None:
    obs_shape = (2 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = build_actor_critic(kind, obs_shape, N_ACTIONS, 4)
    obs = _obs(4, obs_shape)
    mask = torch.tensor([[True, False, True, True, False]] * 4)
    _, _, _, value = net.get_action_and_value(obs, mask=mask)
    (value**2).mean().backward()
    assert all(p.grad is None for p in net.actor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.critic.parameters())


@pytest.mark.parametrize("kind", ARCHITECTURES)
def test_critic_reads_the_policy(kind: str) -> None:
    """The critic's output layer takes the actor's probabilities: moving them moves the value."""
    obs_shape = (2 * 4, *SMALL_HW)
    torch.manual_seed(0)
    net = build_actor_critic(kind, obs_shape, N_ACTIONS, 4)
    obs = _obs(3, obs_shape)
    with torch.no_grad():
        before = net.get_value(obs)
        logits_layer = net.actor.head[-1]
        assert isinstance(logits_layer, nn.Linear)
        logits_layer.bias.add_(torch.tensor([5.0, 0.0, 0.0, 0.0, -5.0]))
        assert (net.get_value(obs) - before).abs().min() > 0


# ---------------------------------------------------------------- determinism, size


@pytest.mark.parametrize("kind", ARCHITECTURES)
def test_same_seed_same_network(kind: str) -> None:
    obs_shape = (2 * 4, *SMALL_HW)
    nets = []
    for seed in (7, 7, 8):
        torch.manual_seed(seed)
        nets.append(build_actor_critic(kind, obs_shape, N_ACTIONS, 4))
    a, b, c = (n.state_dict() for n in nets)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    obs = _obs(3, obs_shape)
    out_a, out_b = nets[0](obs), nets[1](obs)
    assert torch.equal(out_a[0], out_b[0]) and torch.equal(out_a[1], out_b[1])


def _expected_params(frames: int, channels: int, attention: bool) -> int:
    """Hand count for the default `NetConfig` on a 32 x 90 image (feature map 32 x 4 x 12:
    conv 5x5 stride 4 pad 2 gives 8 x 23, conv 3x3 stride 2 pad 1 gives 4 x 12)."""
    in_channels = channels if attention else frames * channels
    trunk = (in_channels * 16 * 5 * 5 + 16) + (16 * 32 * 3 * 3 + 32)
    channel_att = (32 * 8 + 8) + (8 * 32 + 32) + 3 * (32 * 32 + 32 * 32 + 32 + 32)  # MLP + GRU
    spatial_att = (2 * 8 * 7 * 7 + 8) + (8 * 1 * 7 * 7 + 1)
    encoder = trunk + (channel_att + spatial_att if attention else 0)
    features = 32 * 4 * 12
    actor = encoder + (features * 256 + 256) + (256 * N_ACTIONS + N_ACTIONS)
    critic = encoder + (features + N_ACTIONS) + 1
    return actor + critic


def test_parameter_counts_match_and_are_comparable() -> None:
    torch.manual_seed(0)
    attention = AttentionActorCritic((4 * 4, H, W), N_ACTIONS, 4)
    cnn = CNNActorCritic((3 * 4, H, W), N_ACTIONS, 3)
    assert attention.n_params == count_parameters(attention) == _expected_params(4, 4, True)
    assert cnn.n_params == _expected_params(4, 3, False)
    ratio = attention.n_params / cnn.n_params
    assert 1 / 1.5 < ratio < 1.5
