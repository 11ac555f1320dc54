"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a dict of tensors and plain Python values (no pickled objects): the model
and optimiser state dicts, the step and update counters, the run's config, the shapes the
model was built for, and the RNG states. It is written to a temporary file in the same
folder and renamed over the old one, so an interruption at any moment leaves either the
previous or the new checkpoint, never a torn file.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path
from typing import Any

# torch loads in the functions, so that the CLI can name CheckpointError without it.

FORMAT_VERSION = 1
CHECKPOINT = "checkpoint.pt"
REQUIRED = (
    "format_version",
    "algo",
    "model",
    "optimizer",
    "global_step",
    "update",
    "obs_shape",
    "n_actions",
)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or does not match the run; the message says which."""


LOAD_ERRORS = (RuntimeError, KeyError, ValueError, TypeError)
"""What building a network from a checkpoint's record and loading its state dicts raise when
they do not fit."""


def misfit(path: Path, what: str, exc: BaseException) -> CheckpointError:
    """The `CheckpointError` for a checkpoint at ``path`` whose contents do not fit ``what``:
    torch's message (several lines) on one line, cut at 300 characters."""
    detail = " ".join(str(exc).split())
    return CheckpointError(f"{path}: {what}: {detail[:300]}")


def restore_training(
    path: Path, what: str, agent: Any, optimizer: Any, data: dict[str, Any]
) -> None:
    """Load a resumed run's network, optimiser and torch RNG state from a loaded checkpoint;
    a `CheckpointError` naming ``path`` when they do not fit the ``what`` network."""
    import torch

    try:
        agent.load_state_dict(data["model"])
        optimizer.load_state_dict(data["optimizer"])
        torch.set_rng_state(data["torch_rng"])
    except LOAD_ERRORS as exc:
        raise misfit(
            path, f"the checkpoint does not fit the {what} network and optimiser", exc
        ) from None


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (temporary file + rename)."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save({"format_version": FORMAT_VERSION, **payload}, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except RuntimeError as exc:  # torch's writer (inline_container.cc) failing: a full disk
        Path(tmp).unlink(missing_ok=True)
        raise OSError(
            errno.EIO, f"the checkpoint could not be written, is the disk full? ({exc})", str(path)
        ) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: Path, algo: str | None = None) -> dict[str, Any]:
    """Read a checkpoint safely; raise `CheckpointError` with the reason on any problem."""
    import torch

    if not path.is_file():
        raise CheckpointError(
            f"{path}: no checkpoint (was the run started? is this a run directory?)"
        )
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        raise CheckpointError(
            f"{path}: corrupt or unreadable checkpoint ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: not a marl-ribppo checkpoint (got {type(data).__name__})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(
            f"{path}: not a marl-ribppo checkpoint (missing {', '.join(missing)})"
        )
    if data["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format {data['format_version']} is not the supported {FORMAT_VERSION}"
        )
    if algo is not None and data["algo"] != algo:
        raise CheckpointError(
            f"{path}: checkpoint is for algo {data['algo']!r}, the run is {algo!r}"
        )
    _check_metadata(path, data)
    bad = non_finite_tensors(data["model"]) + non_finite_tensors(data["optimizer"], "optimizer.")
    if bad:
        raise CheckpointError(
            f"{path}: corrupt checkpoint: {', '.join(bad[:3])}{' ...' if len(bad) > 3 else ''} "
            "hold NaN or infinite values"
        )
    return data


def _check_metadata(path: Path, data: dict[str, Any]) -> None:
    """The counters and shapes a checkpoint records have the types and ranges they must."""
    for key in ("model", "optimizer"):
        if not isinstance(data[key], dict):
            raise CheckpointError(
                f"{path}: corrupt checkpoint: {key} is a {type(data[key]).__name__}, not a state dict"
            )
    for key, low in (("global_step", 0), ("update", 0), ("n_actions", 1)):
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise CheckpointError(
                f"{path}: corrupt checkpoint: {key} = {value!r} is not an integer >= {low}"
            )
    shape = data["obs_shape"]
    if (
        not isinstance(shape, list | tuple)
        or not shape
        or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in shape)
    ):
        raise CheckpointError(
            f"{path}: corrupt checkpoint: obs_shape = {shape!r} is not a list of positive integers"
        )


def non_finite_tensors(tree: Any, prefix: str = "") -> list[str]:
    """Names of the floating-point tensors in a (nested) state dict that are not finite."""
    import torch

    out: list[str] = []
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
            out.append(prefix.rstrip(".") or "tensor")
    elif isinstance(tree, dict):
        for key, value in tree.items():
            out += non_finite_tensors(value, f"{prefix}{key}.")
    elif isinstance(tree, list | tuple):
        for i, value in enumerate(tree):
            out += non_finite_tensors(value, f"{prefix}{i}.")
    return out
