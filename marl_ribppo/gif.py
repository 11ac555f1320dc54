"""Animated GIFs of episodes: one frame per policy step, shown for one policy period."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def save_gif(path: str | Path, frames: Sequence[np.ndarray], policy_frequency: float) -> Path:
    """Write ``frames`` (RGB arrays, one per policy step) to ``path``; each frame is shown
    for ``1 / policy_frequency`` seconds, so the GIF plays in real time."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("save_gif: no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    duration_ms = 1000.0 / float(policy_frequency)
    imageio.mimsave(path, [np.asarray(f) for f in frames], duration=duration_ms, loop=0)
    return path
