"""Run, campaign, study and adversary directories: one writer at a time, and where each
directory's contents came from.

`locked(DIR)` is held by whatever writes into a directory (training, a falsification
campaign, a study, adversary training). It takes an exclusive ``flock`` on ``DIR/.lock``,
which holds the holder's pid and command line: a second process gets one `DirectoryLocked`
error naming that pid. The kernel drops the lock when its holder dies, however it dies, so
a lock left by a killed process is simply taken over (the file stays, with the last holder's
pid). The lock is re-entrant within a process (``run`` holds it around ``train``); worker
processes forked while it is held share it and die with their parent (`die_with_parent`).

`record_provenance(DIR, kind)` appends one entry per invocation to ``DIR/provenance.json``:
the command line, the working directory, the time, the host, the package versions, and the
git commit of the source tree when it is a git checkout.

`check_output_file` and `check_output_dir` reject, before any work starts, an output path
that cannot be written (a file where a directory is wanted, or the other way round), and
`check_outputs_apart` one that would overwrite what the same command reads (a file it
reads, or anything inside a run directory it reads), and `check_out_kind` an ``--out`` that
holds another command's kind of directory (`DIRECTORY_KINDS`: an ego run, an adversary run,
a campaign, a study, a robust-training run).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

from marl_ribppo.config import ConfigError

LOCK_FILE = ".lock"
PROVENANCE_FILE = "provenance.json"
PACKAGES = (
    "marl-ribppo",
    "numpy",
    "scipy",
    "torch",
    "highway-env",
    "pettingzoo",
    "gymnasium",
    "cvxpy",
)


class DirectoryLocked(ConfigError):
    """Another process holds the directory (the message names its pid)."""


_HELD: dict[Path, tuple[int, int, int]] = {}
"""Locked directories of this process: path -> (pid, file descriptor, depth)."""


def _holder(path: Path) -> str:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return f"process {data['pid']} ({' '.join(data.get('command', []))})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


@contextlib.contextmanager
def locked(directory: Path, what: str = "run") -> Iterator[Path]:
    """Hold the exclusive lock of ``directory`` (created if missing) for the block."""
    import fcntl

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    key = directory.resolve()
    held = _HELD.get(key)
    if held is not None and held[0] == os.getpid():
        _HELD[key] = (held[0], held[1], held[2] + 1)
        try:
            yield directory
        finally:
            pid, fd, depth = _HELD[key]
            _HELD[key] = (pid, fd, depth - 1)
        return
    path = key / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DirectoryLocked(
            f"{directory}: in use by {_holder(path)}; wait until it finishes, or use another "
            f"directory for this {what}"
        ) from None
    os.ftruncate(fd, 0)
    os.write(fd, json.dumps({"pid": os.getpid(), "command": sys.argv, "what": what}).encode())
    _HELD[key] = (os.getpid(), fd, 1)
    try:
        yield directory
    finally:
        pid, fd, depth = _HELD[key]
        if depth > 1:
            _HELD[key] = (pid, fd, depth - 1)
        else:
            del _HELD[key]
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def git_commit(start: Path | None = None) -> str | None:
    """The commit of the git checkout holding ``start`` (this package), with ``+dirty`` when
    the tree has changes; None outside a checkout or without git."""
    where = start or Path(__file__).resolve().parent
    try:
        top = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
        )
        if top.returncode != 0:
            return None
        root, commit = top.stdout.split()
        status = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return commit + ("+dirty" if status.stdout.strip() else "")


def package_versions() -> dict[str, str]:
    """Versions of the interpreter and of the packages results depend on."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def provenance(kind: str) -> dict[str, Any]:
    """One provenance entry for an invocation writing a ``kind`` directory."""
    return {
        "kind": kind,
        "command": list(sys.argv),
        "cwd": os.getcwd(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "versions": package_versions(),
        "git_commit": git_commit(),
    }


def write_json_atomically(path: Path, data: Any, **dump: Any) -> Path:
    """Write ``data`` as JSON (``json.dumps(data, **dump)`` and a newline) through a
    temporary file renamed over ``path``: an interrupted write never leaves half a file."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, **dump) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def record_provenance(directory: Path, kind: str, overrides: dict[str, Any] | None = None) -> Path:
    """Append this invocation's entry to ``DIR/provenance.json`` (written atomically);
    ``overrides`` are the settings a ``--resume --override`` changed (``{name: {"before":
    ..., "after": ...}}``), kept in the entry."""
    path = Path(directory) / PROVENANCE_FILE
    entries: list[Any] = []
    if path.is_file():
        try:
            loaded = json.loads(path.read_text(encoding="utf-8"))
            entries = loaded if isinstance(loaded, list) else [loaded]
        except ValueError:
            entries = []  # a torn file from an older crash: start the record again
    entry = provenance(kind)
    if overrides:
        entry["overrides"] = overrides
    entries.append(entry)
    return write_json_atomically(path, entries, indent=1)


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
"""The formats a figure (``--out`` of a plot) may be written in: matplotlib's, by suffix."""


EGO_RUN = "ego"
ADVERSARY_RUN = "adversary"


def run_kind(directory: Path) -> str | None:
    """What ``directory`` holds, read from its ``config.toml``: `EGO_RUN` (``marl-ribppo
    train``: an ``algo``), `ADVERSARY_RUN` (``marl-ribppo adversary train``: the ``ego`` it
    trained against and its ``hdvs``), or None (no readable run config)."""
    from marl_ribppo.config import read_toml

    file = Path(directory) / "config.toml"
    if not file.is_file():
        return None
    try:
        data = read_toml(file)
    except ConfigError:  # unreadable or malformed: the command's own reader reports it
        return None
    if "hdvs" in data and "ego" in data:
        return ADVERSARY_RUN
    if "algo" in data:
        return EGO_RUN
    return None


def wrong_run_kind(directory: Path, wanted: str) -> str | None:
    """The error message when ``directory`` holds a run of the other kind than ``wanted``
    (`EGO_RUN` or `ADVERSARY_RUN`), with the command that reads it; None otherwise."""
    kind = run_kind(directory)
    if kind is None or kind == wanted:
        return None
    if kind == ADVERSARY_RUN:
        return (
            f"{directory}: holds an adversary run (marl-ribppo adversary train), not an ego "
            f"run; evaluate it with `marl-ribppo adversary evaluate {directory}`, or search "
            f"its scene with `marl-ribppo falsify --family adversary --adversary {directory}`"
        )
    return (
        f"{directory}: holds an ego run (marl-ribppo train), not an adversary run; evaluate it "
        f"with `marl-ribppo evaluate {directory}`, or train an adversary against it with "
        f"`marl-ribppo adversary train --ego {directory}`"
    )


CAMPAIGN_DIR = "campaign"
STUDY_DIR = "study"
ROBUST_DIR = "robust"

DIRECTORY_KINDS: dict[str, tuple[str, str, str]] = {
    EGO_RUN: ("config.toml", "an ego run", "marl-ribppo train"),
    ADVERSARY_RUN: ("config.toml", "an adversary run", "marl-ribppo adversary train"),
    CAMPAIGN_DIR: ("campaign.json", "a campaign", "marl-ribppo falsify"),
    STUDY_DIR: ("study.json", "a study", "marl-ribppo experiment"),
    ROBUST_DIR: ("robust.json", "a robust-training run", "marl-ribppo robust-train"),
}
"""Each kind of directory a command writes: the file that marks it, how messages name it,
and the command that writes it."""


def directory_kind(directory: Path) -> str | None:
    """What ``directory`` holds, by the file that marks each kind (`DIRECTORY_KINDS`): a run
    (`run_kind`), a campaign, a study, a robust-training run; None for none of them."""
    kind = run_kind(directory)
    if kind is not None:
        return kind
    for name, (marker, _, _) in DIRECTORY_KINDS.items():
        if name not in (EGO_RUN, ADVERSARY_RUN) and (Path(directory) / marker).is_file():
            return name
    return None


def check_out_kind(out: Path, wanted: str) -> None:
    """Refuse an ``--out`` that holds another kind of directory than ``wanted`` (a key of
    `DIRECTORY_KINDS`): a command never writes into an ego run, a campaign, a study or a
    robust-training run of another command's."""
    kind = directory_kind(out)
    if kind is None or kind == wanted:
        return
    _, held, cmd = DIRECTORY_KINDS[kind]
    raise ConfigError(
        f"--out {out}: holds {held} ({cmd}), not {DIRECTORY_KINDS[wanted][1]}; choose another --out"
    )


def check_output_file(
    path: Path | None, flag: str, suffixes: str | tuple[str, ...] | None = None
) -> None:
    """A file to write: not a directory, its parent not a file, and, when ``suffixes`` are
    given (``.gif``, `FIGURE_SUFFIXES`), a name ending in one (the format is the suffix's)."""
    if path is None:
        return
    check_writable(path, flag)  # first: a name too long for the file system is one
    if path.is_dir():
        raise ConfigError(f"{flag}: {path} is a directory; give a file name")
    allowed = (suffixes,) if isinstance(suffixes, str) else suffixes
    if allowed is not None and path.suffix.lower() not in allowed:
        raise ConfigError(
            f"{flag}: {path} does not end in {' or '.join(allowed)} (the format written)"
        )
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{flag}: {parent} is a file, so {path} cannot be written")
            break


def check_output_dir(path: Path | None, flag: str) -> None:
    """A directory to write into: not an existing file (nor under one), and writable as
    far as can be told before writing (`check_writable`)."""
    if path is None:
        return
    check_writable(path, flag)
    for candidate in (path, *path.parents):
        if candidate.exists():
            if not candidate.is_dir():
                raise ConfigError(f"{flag}: {candidate} is a file, not a directory")
            break


def check_writable(path: Path, flag: str) -> None:
    """Refuse, before any work, an output path that cannot be written: a component longer
    than the file system allows, a symbolic link that loops or points nowhere (on the path
    or above it), or a deepest existing directory that this process may not write into (a
    read-only directory or file system). A full disk is only found when writing; the
    commands report it as one line too (`marl_ribppo.cli.main`)."""
    path = Path(path)
    for part in path.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise ConfigError(
                f"{flag}: the name {part[:24]}... is {len(os.fsencode(part))} bytes, longer "
                f"than a file name may be ({NAME_MAX})"
            )
    for candidate in (path, *path.parents):
        if os.path.islink(candidate):
            try:
                os.stat(candidate)
            except OSError as exc:
                what = "loops" if exc.errno == errno.ELOOP else "points to nothing"
                raise ConfigError(f"{flag}: {candidate} is a symbolic link that {what}") from None
        if candidate.exists():
            if candidate.is_dir() and _read_only_fs(candidate):
                raise ConfigError(f"{flag}: {candidate} is on a read-only file system")
            if candidate.is_dir() and not os.access(candidate, os.W_OK | os.X_OK):
                raise ConfigError(f"{flag}: {candidate} is not writable (permission denied)")
            return


NAME_MAX = 255
"""The longest file name [bytes] of the file systems the commands write to."""


def _read_only_fs(directory: Path) -> bool:
    try:
        return bool(os.statvfs(directory).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def os_error_line(exc: OSError) -> str:
    """One line for an `OSError` met while writing (a full disk, a directory made read-only
    meanwhile): the file and the system's reason."""
    where = exc.filename if exc.filename is not None else "writing"
    reason = exc.strerror or str(exc)
    return f"{where}: {reason}"


def check_outputs_apart(
    outputs: Iterable[tuple[str, Path | None]], reads: Iterable[tuple[str, Path]]
) -> None:
    """Refuse an output that would destroy an input of the same command, before any work.

    ``outputs`` are (flag, path) pairs (None: not given); ``reads`` are (what, path) pairs
    naming each file or directory the command reads, e.g. ``("ego run", RUN)``. An output
    may not be a read file, nor lie anywhere inside a read directory: the command would
    write over a file it still needs (or that a later command needs: the run's config, its
    checkpoint). Two outputs on the same path are refused too, the second overwriting the
    first. Paths are compared resolved, so relative paths and symbolic links meet.
    """
    sources = [(what, Path(read), Path(read).resolve()) for what, read in reads]
    claimed: dict[Path, str] = {}
    for flag, path in outputs:
        if path is None:
            continue
        target = Path(path).resolve()
        for what, read, source in sources:
            if target == source or _same_file(target, source):
                raise ConfigError(
                    f"{flag}: {path} is the {what}, which this command reads; write it elsewhere"
                )
            if target.is_relative_to(source) and source.is_dir():
                raise ConfigError(
                    f"{flag}: {path} lies inside the {what} {read}, which this command "
                    "reads; write it elsewhere"
                )
        if target in claimed:
            raise ConfigError(f"{flag}: {path} is also the {claimed[target]} output; give another")
        claimed[target] = flag


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are one existing file (a hard link is one too)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def die_with_parent() -> None:
    """Ask the kernel to end this (worker) process when its parent dies (Linux only).

    Called first thing in every worker process: a killed campaign or training run leaves
    no orphans behind, and they exit without tracebacks (SIGTERM's default action, which a
    forked worker gets back here: a handler its parent installed, as torchrl's memory-map
    storages do, would keep it alive through both that signal and a pool's ``terminate``).
    In a process that is not a multiprocessing child it does nothing.
    """
    import multiprocessing

    if multiprocessing.parent_process() is None:
        return  # the main process keeps its own fate
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():  # signal.signal's rule
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return
    pr_set_pdeathsig = 1
    libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() == 1:  # the parent died before the call: do not outlive it
        os._exit(0)
