"""What a training run ends with: its result, or the interruption after its checkpoint.

Its own module so that every learner (`marl_ribppo.ppo.trainer`, `marl_ribppo.ppo.baselines`,
`marl_ribppo.adversary.trainer`) and the registry of `marl_ribppo.ppo.learners` share them
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class TrainingInterrupted(Exception):
    """Raised after Ctrl-C once the checkpoint has been written."""

    def __init__(self, global_step: int) -> None:
        super().__init__(f"interrupted at step {global_step}; checkpoint saved")
        self.global_step = global_step


@dataclass
class TrainResult:
    """What a finished (or resumed and finished) training run reached."""

    run_dir: Path
    global_step: int
    updates: int
    episodes: int


__all__ = ["TrainResult", "TrainingInterrupted"]
