"""Metrics to CSV and TensorBoard under CleanRL's names, and a terminal progress line.

Keys are namespaced: ``charts/`` (episodic returns, speed, collision rate, learning rate,
steps per second), ``losses/`` (policy, value, entropy, ``approx_kl``, ``clipfrac``) and
``safety/`` (collisions, shield interventions, time in risky areas). ``metrics.csv`` has one
row per logged value (``step, key, value``) so runs of any algorithm share one format, and
it is appended to, so a resumed run continues the same file.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path
from typing import Any


class MetricsLogger:
    """Appends ``step, key, value`` rows to ``metrics.csv`` and, if available, TensorBoard."""

    def __init__(self, run_dir: Path, tensorboard: bool = True) -> None:
        self.path = run_dir / "metrics.csv"
        new = not self.path.exists()
        self._file = self.path.open("a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(["step", "key", "value"])
        self._tb: Any = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # pragma: no cover - tensorboard is a dependency
                self._tb = None
            else:
                self._tb = SummaryWriter(str(run_dir / "tensorboard"))

    def log(self, step: int, key: str, value: float) -> None:
        self._csv.writerow([step, key, f"{float(value):.8g}"])
        if self._tb is not None:
            self._tb.add_scalar(key, float(value), step)

    def log_many(self, step: int, values: dict[str, float]) -> None:
        for key, value in values.items():
            self.log(step, key, value)

    def log_episode(self, step: int, record: dict[str, float]) -> None:
        """One finished episode (an ``info["episode_metrics"]`` record)."""
        self.log_many(
            step,
            {
                "charts/episodic_return": record["return_train"],
                "charts/episodic_return_raw": record["return_raw"],
                "charts/episodic_length": record["length"],
                "charts/mean_speed": record["mean_speed"],
                "charts/speed_var": record["speed_std"] ** 2,
                "safety/collision": record["collision"],
                "safety/risky_time_s": record["risky_time_s"],
                "safety/shield_interventions": record["shield_interventions"],
            },
        )

    def flush(self) -> None:
        self._file.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        self.flush()
        self._file.close()
        if self._tb is not None:
            self._tb.close()


class Progress:
    """One line of progress: steps, steps/s, mean return, collision rate (stderr)."""

    def __init__(self, total: int, start: int = 0, stream: Any = None) -> None:
        self.total = total
        self.start_step = start
        self.t0 = time.perf_counter()
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, step: int, mean_return: float | None, collision_rate: float | None) -> None:
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        rate = (step - self.start_step) / elapsed
        frac = min(step / max(self.total, 1), 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        ret = "   n/a" if mean_return is None else f"{mean_return:6.2f}"
        col = " n/a" if collision_rate is None else f"{collision_rate:4.2f}"
        line = f"[{bar}] {step}/{self.total} steps  {rate:6.1f} steps/s  return {ret}  collisions {col}"
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
