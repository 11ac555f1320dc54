"""Format versions of the records the commands write, with one migration per older version.

A record (a campaign's ``campaign.json``, a run's ``config.toml``, an adversary run's
``config.toml``, a robust-training run's ``robust.json``, a counterexample file) carries
``format_version``; one without it was written before versions were kept and is version 1.
Reading goes through `RecordFormat.read`: a version above the current one (written by a
newer marl-ribppo) or not a positive integer is one `ConfigError` naming it; an older one
is brought up to date by the record kind's migrations, one function per version, applied
in turn (``migrations[v]`` turns version ``v`` into ``v + 1``). The code that uses a record
then sees the current format only. `FORMATS` lists every kind (docs/architecture.md,
"Records and their versions").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from marl_ribppo.config import ConfigError
from marl_ribppo.registry import Registry

FORMAT_KEY = "format_version"
"""The key of a record's format version."""

Migration = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class RecordFormat:
    """One kind of record: its current version and how each older one is brought up."""

    kind: str
    """What the record is, as an error names it (``campaign``, ``ego run``)."""
    version: int
    """The version this code writes."""
    migrations: Mapping[int, Migration] = field(default_factory=dict)
    """``migrations[v]``: a record of version ``v`` as version ``v + 1`` writes it."""
    doc: str = ""
    """What each migration does, for docs/architecture.md."""

    def __post_init__(self) -> None:
        missing = [v for v in range(1, self.version) if v not in self.migrations]
        if missing:
            raise ValueError(f"{self.kind}: no migration from version {missing[0]}")

    def version_of(self, data: Mapping[str, Any], where: str) -> int:
        """The version a record was written with (1 without the key); a `ConfigError`
        naming ``where`` for one this code cannot read."""
        version = data.get(FORMAT_KEY, 1)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise ConfigError(f"{where}: {FORMAT_KEY} {version!r} is not a format version")
        if version > self.version:
            raise ConfigError(
                f"{where}: {self.kind} format version {version}, newer than the {self.version} "
                "this marl-ribppo reads; upgrade marl-ribppo to read it"
            )
        return version

    def read(self, data: Mapping[str, Any], where: str) -> dict[str, Any]:
        """``data`` (a record as written) in the current format, without the version key."""
        version = self.version_of(data, where)
        out = {k: v for k, v in data.items() if k != FORMAT_KEY}
        for v in range(version, self.version):
            out = self.migrations[v](out)
        return out

    def stamp(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """``data`` as this code writes it: the current version first."""
        return {FORMAT_KEY: self.version, **{k: v for k, v in data.items() if k != FORMAT_KEY}}


FORMATS: Registry[RecordFormat] = Registry("record format", "record formats")
"""Every kind of record, by kind (spaces as hyphens; filled by the modules that write
them)."""


def register_format(fmt: RecordFormat) -> RecordFormat:
    """Add ``fmt`` to `FORMATS` and return it."""
    FORMATS.register(fmt.kind.replace(" ", "-"), fmt)
    return fmt


__all__ = ["FORMATS", "FORMAT_KEY", "RecordFormat", "register_format"]
