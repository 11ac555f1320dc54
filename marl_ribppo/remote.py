"""Work on Ray: run directories by value, for tasks on machines that do not share the disk,
and one way to start or reach Ray.

`pack_run` reads a run directory (training, adversary, study run) into a `PackedRun`: its
name, its files' bytes and the sha256 of its contents. `unpack_run` writes one under
``$MARL_RIBPPO_RUN_CACHE/<sha256>/<name>/`` (default ``<tmp>/marl_ribppo_runs``; once per
machine and contents: the directory appears by an atomic rename), and `write_into` copies
one into a given directory, each file replaced atomically. Ray tasks of campaigns
(`verification.remote`) and of studies (`marl_ribppo.study.runner`) use them.

`in_flight(ray, items, submit, limit)` keeps at most ``limit`` tasks unfinished and
yields each item with its result as it finishes (campaigns and studies share it).

`connect_ray(workers, address)` starts a new local Ray instance of ``workers`` CPUs
(``address`` None; never a cluster that happens to run on this machine) or connects to
the cluster at ``address``, after checking that something listens there (``ray.init``
alone retries for minutes). Errors are one-line `ConfigError`s, among them a Ray older
than `RAY_MINIMUM`, the oldest version pyproject.toml's ``ray`` extra allows.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from marl_ribppo.config import ConfigError
from marl_ribppo.rundir import LOCK_FILE

T = TypeVar("T")

MAX_RUN_BYTES = 256 * 1024 * 1024
"""Refuse to ship a run directory larger than this (a log folder left in it, say)."""
CACHE_ENV = "MARL_RIBPPO_RUN_CACHE"
"""Where a node unpacks the runs it is sent (default: ``<tmp>/marl_ribppo_runs``)."""
SKIPPED = (LOCK_FILE, "events.out.tfevents")
"""Files a run directory holds that no policy reads (the lock, TensorBoard events)."""


@dataclass(frozen=True)
class PackedRun:
    """A run directory by value: its name, the sha256 of its contents, and its files."""

    name: str
    digest: str
    files: tuple[tuple[str, bytes], ...]


def pack_run(path: str | Path) -> PackedRun:
    """The files of the run directory ``path`` (recursively, `SKIPPED` left out)."""
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(f"{path}: not a run directory")
    files: list[tuple[str, bytes]] = []
    total = 0
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if any(part.startswith(SKIPPED) for part in rel.split("/")):
            continue
        data = file.read_bytes()
        total += len(data)
        if total > MAX_RUN_BYTES:
            raise ConfigError(
                f"{path}: more than {MAX_RUN_BYTES >> 20} MiB to ship to the Ray workers; "
                "move what no policy reads out of the run directory"
            )
        files.append((rel, data))
    digest = hashlib.sha256()
    for rel, data in files:
        digest.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
    return PackedRun(root.resolve().name, digest.hexdigest(), tuple(files))


def unpack_run(packed: PackedRun, root: str | Path | None = None) -> Path:
    """Where ``packed`` lies on this node, written there first if it is not yet."""
    if root is None:
        root = os.environ.get(CACHE_ENV) or Path(tempfile.gettempdir()) / "marl_ribppo_runs"
    base = Path(root)
    final = base / packed.digest / packed.name
    if final.is_dir():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".unpack-", dir=final.parent))
    try:
        for rel, data in packed.files:
            target = staging / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        try:
            os.rename(staging, final)
        except OSError:
            if not final.is_dir():  # not another task's rename of the same contents
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final


def write_into(packed: PackedRun, directory: str | Path) -> Path:
    """Write ``packed``'s files into ``directory`` (created if needed), each through a
    temporary name and a rename, so that a kill leaves every file whole."""
    root = Path(directory)
    for rel, data in packed.files:
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, target)
    return root


def check_reachable(address: str) -> None:
    """A `ConfigError` when nothing listens at a ``host:port`` address; other forms
    (``auto``, ``ray://...``) are left to Ray."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "/" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=10).close()
    except OSError as exc:
        raise ConfigError(
            f"backend ray: cannot start or reach {address}: {exc.strerror or exc} "
            "(is `ray start --head` running there?)"
        ) from None


RAY_MINIMUM = "2.40"
"""The oldest Ray the backend supports: the ``ray`` extra's lower bound (a test checks
they agree) and the version the Ray tests skip below."""


def version_tuple(version: str) -> tuple[int, ...]:
    """The leading numeric release of a version string: "2.40.0rc1" -> (2, 40, 0), so that
    2.9 sorts below 2.40 (which a string comparison gets wrong)."""
    numbers = []
    for part in version.split("."):
        digits = part[: len(part) - len(part.lstrip("0123456789"))]
        if not digits:
            break
        numbers.append(int(digits))
        if len(digits) < len(part):
            break
    return tuple(numbers)


def require_ray() -> Any:
    """The ``ray`` module, imported but not started; one `ConfigError` when Ray is missing,
    shadowed by a folder, or too old. Commands call it before they write anything."""
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "backend ray: Ray is not installed (pip install 'marl-ribppo[ray]'); "
            "use --backend process"
        ) from None
    if not hasattr(ray, "init"):  # a bare folder named ray on sys.path, e.g. Ray's /tmp/ray
        where = ", ".join(getattr(ray, "__path__", [])) or "an unknown location"
        raise ConfigError(
            f"backend ray: `import ray` found a folder, not Ray ({where}); run from another "
            "directory or install Ray (pip install 'marl-ribppo[ray]')"
        )
    found = str(getattr(ray, "__version__", "unknown"))
    if version_tuple(found) < version_tuple(RAY_MINIMUM):
        raise ConfigError(
            f"backend ray: Ray {found} is older than {RAY_MINIMUM}, the oldest marl-ribppo "
            "supports (pip install 'marl-ribppo[ray]')"
        )
    return ray


def connect_ray(workers: int, address: str | None = None) -> tuple[Any, bool]:
    """The ``ray`` module, initialised, and whether this call started it (so that the
    caller shuts it down); an instance the caller already holds is used as it is."""
    ray = require_ray()
    if ray.is_initialized():
        return ray, False
    if address is not None:
        check_reachable(address)
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    try:
        if address is None:  # a new local instance, never a cluster found on this machine
            ray.init(address="local", num_cpus=workers, **options)
        else:
            ray.init(address=address, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = address or "a local Ray instance"
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"backend ray: cannot start or reach {where}: {first}") from None
    return ray, True


def in_flight(
    ray: Any, items: Iterable[T], submit: Callable[[T], Any], limit: int
) -> Iterator[tuple[T, Any]]:
    """``submit(item)`` (an object reference) for the items in order, at most ``limit``
    unfinished at a time; ``(item, result)`` for each as it finishes."""
    queue = iter(items)
    pending: dict[Any, T] = {}
    for item in queue:  # fill the window, then one new task per finished one
        pending[submit(item)] = item
        if len(pending) >= limit:
            break
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        item = pending.pop(done[0])
        for following in queue:
            pending[submit(following)] = following
            break
        yield item, ray.get(done[0])
