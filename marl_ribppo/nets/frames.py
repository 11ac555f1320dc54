"""The distinct frames of a batch of stacked observations, so that a per-frame trunk runs
once on each (docs/learner.md, "Networks": each distinct frame through the trunks once).

A stacked observation holds the last ``k`` frames of its scene, oldest first
(`marl_ribppo.observations.raster.FrameStack`): the observation of the next step holds
``k - 1`` of them again, shifted by one slot, and an episode's first observation holds its
first frame ``k`` times. The attention networks push every slot through their convolution
trunks; a PPO minibatch of ``M`` observations of one rollout holds far fewer than ``M * k``
distinct frames. `frame_ids` numbers the frames of a rollout, `minibatch_frames` gathers a
minibatch's distinct ones (a `FrameIndex`), and the encoders run their trunk on those alone
and index the features back into the ``(M, k)`` slots: the same function of the same
weights, whose gradient sums the contributions of a repeated frame before the trunk's
backward pass instead of after it (tests/nets/test_frames.py holds both paths to 1e-5).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn


class FrameIndex(NamedTuple):
    """A batch of ``B`` stacked observations as its distinct frames and where they go."""

    pixels: Tensor
    """The distinct frames, ``(U, C, H, W)``."""
    rows: Tensor
    """``(B, k)`` int64: the row of ``pixels`` in each observation's slot, oldest first, so
    ``pixels[rows].reshape(B, k * C, H, W)`` is the batch of observations."""

    def check(self, obs: Tensor, frames: int) -> None:
        """Raise ValueError unless this describes ``obs`` ``(B, frames * C, H, W)``."""
        frame_shape = (obs.shape[1] // frames, *obs.shape[2:])
        if (
            tuple(self.rows.shape) != (obs.shape[0], frames)
            or tuple(self.pixels.shape[1:]) != frame_shape
        ):
            raise ValueError(
                f"FrameIndex: rows {tuple(self.rows.shape)} and frames "
                f"{tuple(self.pixels.shape)} do not describe {obs.shape[0]} observations of "
                f"{frames} frames {frame_shape}"
            )

    def features(self, trunk: nn.Module) -> Tensor:
        """``trunk``'s output for every slot, ``(B, k, c, h, w)``: the trunk on each
        distinct frame once, indexed into the slots."""
        out: Tensor = trunk(self.pixels)[self.rows]
        return out


def frame_ids(obs: Tensor, frames: int) -> Tensor:
    """Numbers for the frames of a rollout's observations ``(T, S, k * C, H, W)`` (``T``
    steps of ``S`` streams, ``k = frames``): ``(T, S, k)`` int64, equal numbers only for
    frames that are equal pixel for pixel.

    A slot takes the number of the frame it was one step before (slot ``j + 1`` of the
    stream's previous observation) when the two are equal, else that of the slot before it
    in the same observation when those are equal (an episode's first stack), else a new
    number. Every link is an exact comparison, so frames that share a number are equal;
    equal frames that no link joins keep numbers of their own (they are only computed twice).
    """
    if obs.ndim != 5 or obs.shape[2] % frames:
        raise ValueError(
            f"frame_ids: expected observations (T, S, {frames} * C, H, W), got {tuple(obs.shape)}"
        )
    steps, streams = int(obs.shape[0]), int(obs.shape[1])
    slots = obs.reshape(steps, streams, frames, -1)
    ids = np.empty((steps, streams, frames), dtype=np.int64)
    following = 0
    for t in range(steps):
        for s in range(streams):
            here, row = slots[t, s], ids[t, s]
            start = 0
            if t > 0:
                before = slots[t - 1, s]
                if torch.equal(here[:-1], before[1:]):  # the usual step: every slot moved on
                    row[:-1] = ids[t - 1, s, 1:]
                    start = frames - 1
            for j in range(start, frames):
                if start == 0 and t > 0 and j < frames - 1 and torch.equal(here[j], before[j + 1]):
                    row[j] = ids[t - 1, s, j + 1]
                elif j > 0 and torch.equal(here[j], here[j - 1]):
                    row[j] = row[j - 1]
                else:
                    row[j] = following
                    following += 1
    return torch.from_numpy(ids)


def minibatch_frames(obs: Tensor, ids: Tensor) -> FrameIndex:
    """The distinct frames of observations ``obs`` ``(M, k * C, H, W)`` whose slots carry
    the numbers ``ids`` ``(M, k)`` (rows of `frame_ids`): each number's pixels taken from its
    first slot."""
    if (
        ids.ndim != 2
        or obs.ndim != 4
        or obs.shape[0] != ids.shape[0]
        or obs.shape[1] % ids.shape[1]
    ):
        raise ValueError(
            f"minibatch_frames: ids {tuple(ids.shape)} do not fit observations {tuple(obs.shape)}"
        )
    rows, frames = int(ids.shape[0]), int(ids.shape[1])
    distinct, index = torch.unique(ids, return_inverse=True)
    places = torch.arange(rows * frames)
    first = torch.full((int(distinct.shape[0]),), rows * frames, dtype=torch.long)
    first = first.scatter_reduce(0, index.reshape(-1), places, reduce="amin")
    per_slot = obs.reshape(rows * frames, -1, *obs.shape[2:])
    return FrameIndex(per_slot.index_select(0, first), index)


__all__ = ["FrameIndex", "frame_ids", "minibatch_frames"]
