"""One registry per extension point: a name-to-object mapping that every choice list reads.

Specs (`verification.specs.SPECS`), manoeuvre families (`verification.families.FAMILIES`)
and samplers (`verification.samplers.SAMPLERS`) are each one `Registry`. The CLI's choices
and help, the benchmark's lists, the matrix's default opponents and robust training's
opponent pool are read from them when they are needed, never copied, so an object added
with `Registry.register` (by a plugin, or a test) is seen everywhere at once.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import TypeVar

from marl_ribppo.config import ConfigError, nearest_key

T = TypeVar("T")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*")
"""A registered name: usable in a comma-separated list and on a command line as it is."""


class Registry(dict[str, T]):
    """Objects by name, in registration order (the order every derived list keeps).

    It is a plain ``dict`` for reading (``in``, iteration, ``[]`` raising ``KeyError``);
    `register` adds an entry and refuses to rebind a taken name to another object, and
    `lookup` is the user-facing read: one `ConfigError` naming the nearest registered name.
    """

    def __init__(self, kind: str, plural: str, entries: Mapping[str, T] | None = None) -> None:
        super().__init__()
        self.kind = kind
        """What one entry is, for messages (``spec``)."""
        self.plural = plural
        """The same in the plural (``specs``)."""
        for name, obj in (entries or {}).items():
            self.register(name, obj)

    def register(self, name: str, obj: T) -> T:
        """Add ``obj`` under ``name`` (not yet bound to another object);
        returns ``obj``, so that it also serves as a decorator's tail."""
        if not isinstance(name, str) or _NAME.fullmatch(name) is None:
            raise ValueError(
                f"{self.kind} name must be letters, digits, '_', '-' or '.' (starting with "
                f"a letter or digit), got {name!r}"
            )
        known = self.get(name)
        if known is not None and known is not obj:
            raise ValueError(f"{self.kind} name {name!r} is taken")
        self[name] = obj
        return obj

    def unregister(self, name: str) -> None:
        """Remove ``name`` (a `KeyError` if it is not registered)."""
        del self[name]

    def lookup(self, name: str, extra: Iterable[str] = ()) -> T:
        """The entry called ``name``; otherwise a `ConfigError` naming the nearest of the
        registered names and ``extra`` (names the caller resolves itself)."""
        try:
            return self[name]
        except (KeyError, TypeError):
            valid = [*self, *extra]
            hint = nearest_key(str(name), valid).replace("valid keys", self.plural)
            raise ConfigError(f"unknown {self.kind} {name!r}{hint}") from None

    def names(self) -> tuple[str, ...]:
        """The registered names, in registration order."""
        return tuple(self)


__all__ = ["Registry"]
