"""Metrics to CSV and TensorBoard under CleanRL's names, and a terminal progress line.

Keys are namespaced: ``charts/`` (episodic returns, speed, collision rate, learning rate,
steps per second), ``losses/`` (policy, value, entropy, ``approx_kl``, ``clipfrac``) and
``safety/`` (collisions, shield interventions, time in risky areas). ``metrics.csv`` has one
row per logged value (``step, key, value``) so runs of any algorithm share one format, and
it is appended to, so a resumed run continues the same file.

A kill can leave that file empty (before the first flush), or ending in a line cut off
mid-write. `MetricsLogger` repairs both before it appends (`prepare_metrics_file`), and
`complete_lines` is how readers skip a cut-off last line, so no row is ever read without
its header or glued to half of another one.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

HEADER = ("step", "key", "value")
_HEADER_LINE = ",".join(HEADER).encode() + b"\r\n"  # as csv.writer ends its rows


def complete_lines(lines: Iterable[str]) -> Iterator[str]:
    """The lines that a newline ends: the last one of a file cut off mid-write, or still
    being written by a live run, is left out."""
    for line in lines:
        if line.endswith("\n"):
            yield line


def last_logged_step(path: Path) -> int | None:
    """The largest step of ``path``'s rows (read as `complete_lines` and past the header),
    or None for a file with none, a missing or unreadable one; rows whose step is not a
    number are passed over."""
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            steps = []
            for row in csv.reader(complete_lines(handle)):
                if row and tuple(row) != HEADER:
                    try:
                        steps.append(int(float(row[0])))
                    except ValueError:
                        continue
    except (OSError, UnicodeDecodeError):
        return None
    return max(steps, default=None)


def prepare_metrics_file(path: Path) -> None:
    """Make ``path`` ready to append rows to: created with its header when missing; a file
    without the header (empty: killed before the first flush) gets it in front of whatever
    rows it holds; a last line without its newline (killed mid-write) is dropped. The
    repair is written through a temporary file, so a kill during it loses nothing."""
    if not path.exists():
        path.write_bytes(_HEADER_LINE)  # unbuffered: even a run killed at once has it
        return
    with path.open("rb") as handle:
        first = handle.readline()
        handle.seek(0, os.SEEK_END)
        size = handle.tell()
        last = b""
        if size:
            handle.seek(size - 1)
            last = handle.read(1)
    if _is_header(first) and last == b"\n":
        return
    data = path.read_bytes()
    kept = data[: data.rfind(b"\n") + 1]  # up to the last complete line (nothing: b"")
    if not _is_header(kept.split(b"\n", 1)[0] + b"\n"):
        kept = _HEADER_LINE + kept
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(kept)
    tmp.replace(path)


def _is_header(line: bytes) -> bool:
    return line.endswith(b"\n") and line.rstrip(b"\r\n") == _HEADER_LINE.rstrip(b"\r\n")


class MetricsLogger:
    """Appends ``step, key, value`` rows to ``metrics.csv`` and, if available, TensorBoard."""

    def __init__(self, run_dir: Path, tensorboard: bool = True) -> None:
        self.path = run_dir / "metrics.csv"
        prepare_metrics_file(self.path)
        self._file = self.path.open("a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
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
