"""The distinct frames of stacked observations (`marl_ribppo.nets.frames`): numbering,
gathering, and the per-frame trunk run once per distinct frame against the plain path."""

import numpy as np
import pytest
import torch

from marl_ribppo.cli import main
from marl_ribppo.nets import build_actor_critic
from marl_ribppo.nets.frames import FrameIndex, frame_ids, minibatch_frames
from marl_ribppo.observations.raster import FrameStack
from marl_ribppo.ppo import core
from marl_ribppo.ppo.config import TrainConfig
from marl_ribppo.ppo.core import Rollout, adam, ppo_update

K, C, H, W = 4, 4, 16, 24


def stacked_rollout(steps, streams, seed, reset_chance=0.15, still_chance=0.1):
    """Observations (T, S, K * C, H, W) as FrameStack makes them: episodes that start
    with their first frame K times, some steps whose new frame repeats the last one."""
    rng = np.random.default_rng(seed)
    obs = torch.zeros((steps, streams, K * C, H, W))
    for s in range(streams):
        stack, last = FrameStack(K), None
        for t in range(steps):
            frame = (rng.random((C, H, W)) < 0.2).astype(np.float32)
            if last is not None and rng.random() < still_chance:
                frame = last
            if t == 0 or rng.random() < reset_chance:
                obs[t, s] = torch.from_numpy(stack.reset(frame))
            else:
                obs[t, s] = torch.from_numpy(stack.push(frame))
            last = frame
    return obs


def test_frame_numbers_by_hand():
    a, b, c, d = (torch.full((1, 2, 2), float(v)) for v in range(4))
    stack = FrameStack(3)
    observations = [
        stack.reset(a.numpy()),  # [a, a, a]
        stack.push(b.numpy()),  # [a, a, b]
        stack.push(b.numpy()),  # [a, b, b]: a still scene repeats its frame
        stack.push(c.numpy()),  # [b, b, c]
        stack.reset(d.numpy()),  # [d, d, d]: a new episode
    ]
    obs = torch.stack([torch.from_numpy(o) for o in observations])[:, None]
    ids = frame_ids(obs, 3)[:, 0].tolist()
    assert ids == [[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 2], [3, 3, 3]]


@pytest.mark.parametrize("seed", range(4))
def test_frames_that_share_a_number_are_equal_and_the_stack_links_them(seed):
    steps, streams = 40, 3
    obs = stacked_rollout(steps, streams, seed)
    ids = frame_ids(obs, K)
    assert ids.shape == (steps, streams, K) and ids.dtype == torch.int64
    slots = obs.reshape(steps, streams, K, C, H, W)
    first = {}
    for t in range(steps):
        for s in range(streams):
            for j in range(K):
                number = int(ids[t, s, j])
                if number in first:
                    assert torch.equal(slots[t, s, j], first[number]), (t, s, j)
                else:
                    first[number] = slots[t, s, j]
    # a frame moved on by one slot keeps its number
    for t in range(1, steps):
        for s in range(streams):
            for j in range(K - 1):
                if torch.equal(slots[t, s, j], slots[t - 1, s, j + 1]):
                    assert ids[t, s, j] == ids[t - 1, s, j + 1]
    # numbers are 0.. in order of appearance, and far fewer than the slots
    assert sorted(first) == list(range(len(first))) and len(first) < steps * streams * 2


def test_minibatch_frames_gather_the_observations_exactly():
    obs = stacked_rollout(30, 2, seed=5)
    ids = frame_ids(obs, K).reshape(-1, K)
    flat = obs.reshape(-1, K * C, H, W)
    picked = torch.randperm(flat.shape[0], generator=torch.Generator().manual_seed(0))[:20]
    frames = minibatch_frames(flat[picked], ids[picked])
    assert frames.pixels.shape == (len(torch.unique(ids[picked])), C, H, W)
    assert torch.equal(frames.pixels[frames.rows].reshape(20, K * C, H, W), flat[picked])


def attention_net(seed=0):
    torch.manual_seed(seed)
    return build_actor_critic("attention", (K * C, H, W), 5, C)


def minibatch(seed=1, size=24):
    obs = stacked_rollout(32, 2, seed)
    ids = frame_ids(obs, K).reshape(-1, K)
    flat = obs.reshape(-1, K * C, H, W)
    picked = torch.randperm(flat.shape[0], generator=torch.Generator().manual_seed(seed))[:size]
    generator = torch.Generator().manual_seed(seed)
    mask = torch.rand((size, 5), generator=generator) < 0.7
    mask[:, 2] = True
    actions = torch.randint(5, (size,), generator=generator)
    return flat[picked], ids[picked], mask, actions


def test_the_shared_frames_give_the_plain_outputs_and_gradients():
    net = attention_net()
    obs, ids, mask, actions = minibatch()
    frames = minibatch_frames(obs, ids)
    assert frames.pixels.shape[0] < obs.shape[0] * K  # the minibatch repeats frames

    def outputs_and_gradients(shared):
        net.zero_grad()
        _, log_prob, entropy, value = net.get_action_and_value(
            obs, actions, mask=mask, frames=shared
        )
        (log_prob.sum() + value.square().sum() - 0.01 * entropy.sum()).backward()
        grads = {n: p.grad.clone() for n, p in net.named_parameters()}
        return (log_prob.detach(), entropy.detach(), value.detach()), grads

    plain, plain_grads = outputs_and_gradients(None)
    shared, shared_grads = outputs_and_gradients(frames)
    for a, b in zip(plain, shared, strict=True):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-5)
    for name, grad in plain_grads.items():
        scale = float(grad.abs().max()) + 1e-12
        # the same sums in another order: float32 rounding of the largest entry
        assert float((shared_grads[name] - grad).abs().max()) <= 1e-4 * scale, name
    logits_plain = net.logits(obs, mask)
    torch.testing.assert_close(net.logits(obs, mask, frames), logits_plain, rtol=0, atol=1e-5)


def test_the_early_fusion_network_ignores_frames():
    torch.manual_seed(0)
    net = build_actor_critic("cnn", (K * C, H, W), 5, C)
    obs, ids, mask, _ = minibatch()
    assert not net.per_frame and attention_net().per_frame
    plain = net(obs, mask)
    shared = net(obs, mask, minibatch_frames(obs, ids))
    assert all(torch.equal(a, b) for a, b in zip(plain, shared, strict=True))


def test_a_minibatch_update_with_shared_frames_moves_the_weights_as_the_plain_one():
    obs = stacked_rollout(16, 2, seed=3)
    steps, streams = obs.shape[:2]
    rollout = Rollout.allocate(steps, streams, (K * C, H, W), 5)
    rollout.obs.copy_(obs)
    generator = torch.Generator().manual_seed(4)
    rollout.actions.copy_(torch.randint(5, (steps, streams), generator=generator))
    rollout.logprobs.fill_(float(np.log(1 / 5)))
    rollout.values.copy_(torch.randn((steps, streams), generator=generator))
    advantages = torch.randn((steps, streams), generator=generator)
    returns = advantages + rollout.values
    hp = TrainConfig(update_epochs=2, num_minibatches=4)
    weights = {}
    for frames in (0, K):
        net = attention_net()
        batch = rollout.batch(steps, advantages, returns, masked=True, frames=frames)
        assert (batch.frame_ids is None) == (frames == 0)
        ppo_update(net, adam(net.parameters(), 1e-3), batch, hp, update=1)
        weights[frames] = net.state_dict()
    start = attention_net().state_dict()
    moved = 0
    for name, plain in weights[0].items():
        torch.testing.assert_close(weights[K][name], plain, rtol=0, atol=1e-5)
        moved += int(not torch.equal(plain, start[name]))
    assert moved > 20  # the update changed the weights it compares


def test_the_batch_keeps_only_valid_rows_and_their_frame_numbers():
    obs = stacked_rollout(6, 2, seed=7)
    rollout = Rollout.allocate(6, 2, (K * C, H, W), 5)
    rollout.obs.copy_(obs)
    zeros = torch.zeros((6, 2))
    every = rollout.batch(6, zeros, zeros, masked=False, frames=K)
    assert every.obs.data_ptr() == rollout.obs.data_ptr()  # all valid: no copy
    rollout.valid[2, 1] = rollout.valid[4, 0] = False
    some = rollout.batch(6, zeros, zeros, masked=False, frames=K)
    keep = rollout.valid.reshape(-1)
    assert torch.equal(some.obs, obs.reshape(-1, K * C, H, W)[keep])
    assert torch.equal(some.frame_ids, frame_ids(obs, K).reshape(-1, K)[keep])


def test_bad_frames_are_clear_errors():
    net = attention_net()
    obs, ids, mask, _ = minibatch(size=6)
    frames = minibatch_frames(obs, ids)
    with pytest.raises(ValueError, match="do not describe 5 observations"):
        net(obs[:5], mask[:5], frames)
    with pytest.raises(ValueError, match="do not describe"):
        net(obs, mask, FrameIndex(frames.pixels[:, :2], frames.rows))
    with pytest.raises(ValueError, match="do not fit observations"):
        minibatch_frames(obs, ids[:3])
    with pytest.raises(ValueError, match=r"expected observations \(T, S, 4 \* C, H, W\)"):
        frame_ids(obs, K)


@pytest.mark.parametrize("algo", ["ribppo-s", "ppo"])
def test_training_shares_frames_for_the_attention_network_only(tmp_path, monkeypatch, algo):
    calls = []
    real = core.minibatch_frames

    def counting(obs, ids):
        frames = real(obs, ids)
        calls.append((obs.shape[0] * ids.shape[1], frames.pixels.shape[0]))
        return frames

    monkeypatch.setattr(core, "minibatch_frames", counting)
    args = ["--algo", algo, "--simulator", "numpy", "--total-steps", "64", "--num-steps", "16"]
    assert main(["train", *args, "--out", str(tmp_path / algo)]) == 0
    if algo == "ppo":
        assert calls == []
    else:
        assert len(calls) == 2 * 4 * 4  # 2 updates of 4 epochs x 4 minibatches
        assert all(distinct < slots for slots, distinct in calls)
