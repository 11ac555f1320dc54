"""Loading plain dicts (parsed TOML) into frozen dataclasses, with one-line errors.

Every parameter set of the project is a frozen dataclass whose fields carry their bounds in
``field(metadata=...)``. `from_mapping` builds one from a mapping and reports the first
problem as a single `ConfigError` line naming where it is: an unknown key (with the nearest
valid key), a value of the wrong type, or a value out of range.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin

import numpy as np

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is malformed; the message names the key and the problem."""


def param(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[Any, ...] | None = None,
    unit: str = "",
    default_factory: Any = dataclasses.MISSING,
    doc: str = "",
    allow_inf: bool = False,
) -> Any:
    """A dataclass field with its type, bounds and unit checked by `check_bounds`.

    ``doc`` is the one-line help that command lines built from the dataclass show.
    Numbers must be finite unless ``allow_inf`` (NaN is never allowed).
    """
    metadata = {
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
        "unit": unit,
        "doc": doc,
        "allow_inf": allow_inf,
    }
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _range_text(meta: Mapping[str, Any]) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if lo is not None and hi is not None:
        left = "(" if meta.get("lo_open") else "["
        right = ")" if meta.get("hi_open") else "]"
        return f"in {left}{lo}, {hi}{right}{unit}"
    if lo is not None:
        return f"{'>' if meta.get('lo_open') else '>='} {lo}{unit}"
    return f"{'<' if meta.get('hi_open') else '<='} {hi}{unit}"


def _check_number(where: str, value: float, meta: Mapping[str, Any]) -> None:
    """Range and finiteness of a number (printed as given: an int field's value as an int)."""
    if math.isnan(value) or (math.isinf(value) and not meta.get("allow_inf")):
        raise ConfigError(f"{where}: must be a finite number, got {value}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad = False
    if lo is not None:
        bad = value <= lo if meta.get("lo_open") else value < lo
    if hi is not None:
        bad = bad or (value >= hi if meta.get("hi_open") else value > hi)
    if bad:
        raise ConfigError(f"{where}: must be {_range_text(meta)}, got {value}")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(where: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    """``value`` checked against the annotation ``tp`` (numbers normalised to int / float)."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in get_args(tp):
            return None
        members = [a for a in get_args(tp) if a is not type(None)]
        errors = []
        for arg in members:
            try:
                return _coerce(where, value, arg, meta)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise ConfigError(f"{where}: must be a number, got {type(value).__name__} {value!r}")
        number = float(value)
        _check_number(where, number, meta)
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ConfigError(f"{where}: must be an integer, got {type(value).__name__} {value!r}")
        _check_number(where, int(value), meta)
        return int(value)
    if tp is bool:
        if not isinstance(value, bool | np.bool_):
            raise ConfigError(
                f"{where}: must be true or false, got {type(value).__name__} {value!r}"
            )
        return bool(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, tuple | list):
            raise ConfigError(f"{where}: must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{where}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: must have {len(args)} entries, got {len(value)}")
        return tuple(
            _coerce(f"{where}[{i}]", v, a, meta)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, tp):
            raise ConfigError(f"{where}: must be a {tp.__name__}, got {type(value).__name__}")
        return value
    return value


def check_bounds(obj: Any, where: str | None = None) -> None:
    """Check (and normalise) every field of a frozen dataclass instance against its
    annotation and its `param` metadata; call it from ``__post_init__``.

    Numbers must be numbers (not bools), integers integers, within the field's bounds and
    finite unless the field allows infinity; strings must be among the field's choices.
    Values are normalised in place: ints to ``float`` for float fields, numpy scalars to
    Python numbers, lists to tuples. The first problem raises one `ConfigError` naming
    ``where.field``.
    """
    prefix = where or type(obj).__name__
    hints = _hints(type(obj))  # type: ignore[arg-type]
    for f in dataclasses.fields(obj):
        meta = f.metadata
        value = getattr(obj, f.name)
        here = f"{prefix}.{f.name}"
        tp = hints.get(f.name, Any)
        checked = _coerce(here, value, tp, meta)
        if meta.get("choices") is not None and checked not in meta["choices"]:
            raise ConfigError(_not_a_choice(here, checked, meta["choices"]))
        if checked is not value:
            object.__setattr__(obj, f.name, checked)


def deep_merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``overrides`` merged in, tables key by key (lists replaced).

    Neither argument is modified; the result shares no mutable value with either.
    """
    out: dict[str, Any] = {}
    for key, value in base.items():  # base's keys in its order, then the new ones
        if key not in overrides:
            out[key] = plain_copy(value)
        elif isinstance(value, Mapping) and isinstance(overrides[key], Mapping):
            out[key] = deep_merge(value, overrides[key])
        else:
            out[key] = plain_copy(overrides[key])
    for key, value in overrides.items():
        if key not in out:
            out[key] = plain_copy(value)
    return out


_ATOMS = (str, int, float, bool, type(None))


def plain_copy(value: Any) -> Any:
    """A deep copy of configuration data: dicts, lists and tuples rebuilt (their exact
    types), strings, numbers, booleans and None shared (immutable), anything else
    `copy.deepcopy`'d. What `copy.deepcopy` gives for such data, in a fraction of its time
    (no memo: a value that appears twice becomes two copies)."""
    kind = type(value)
    if kind in _ATOMS:
        return value
    if kind is dict:
        return {key: plain_copy(item) for key, item in value.items()}
    if kind is list:
        return [plain_copy(item) for item in value]
    if kind is tuple:
        return tuple(plain_copy(item) for item in value)
    return copy.deepcopy(value)


def _not_a_choice(where: str, value: Any, choices: tuple[Any, ...]) -> str:
    """The error for a value outside a field's choices, with the nearest one if any."""
    options = ", ".join(repr(c) for c in choices)
    names = [c for c in choices if isinstance(c, str)]
    match = difflib.get_close_matches(str(value), names, n=1, cutoff=0.5)
    hint = f"; did you mean {match[0]!r}?" if match else ""
    return f"{where}: must be one of {options}, got {value!r}{hint}"


def nearest_key(key: str, valid: list[str]) -> str:
    """' (did you mean X?)' for the closest valid key, or ''."""
    match = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    return f"; did you mean {match[0]!r}?" if match else f"; valid keys: {', '.join(sorted(valid))}"


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return getattr(tp, "__name__", str(tp))


def _convert(where: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        members = [a for a in get_args(tp) if a is not type(None)]
        if value is None and len(members) < len(get_args(tp)):
            return None
        errors = []
        for arg in members:
            try:
                return _convert(where, value, arg, meta)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if tp is Any:
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: must be a table, got {type(value).__name__} {value!r}")
        return from_mapping(tp, value, where)
    if origin is tuple:
        args: tuple[Any, ...] = get_args(tp)
        if not isinstance(value, list | tuple):
            if len(args) == 2 and args[1] is not Ellipsis and args[0] is args[1] is float:
                # A scalar where a [low, high] range is expected: a fixed value.
                number = _convert(where, value, float, meta)
                return (number, number)
            raise ConfigError(f"{where}: must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(f"{where}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: must have {len(args)} entries, got {len(value)}")
        out = tuple(
            _convert(f"{where}[{i}]", v, a, meta)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
        if len(args) == 2 and args[0] is args[1] is float and out[0] > out[1]:
            raise ConfigError(f"{where}: range [low, high] has low > high: {list(value)}")
        return out
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: must be a table, got {type(value).__name__} {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(
                f"{where}: must be true or false, got {type(value).__name__} {value!r}"
            )
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(
                    f"{where}: must be an integer, got {type(value).__name__} {value!r}"
                )
        _check_number(where, int(value), meta)
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: must be a number, got {type(value).__name__} {value!r}")
        _check_number(where, float(value), meta)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {type(value).__name__} {value!r}")
        if meta.get("choices") is not None and value not in meta["choices"]:
            raise ConfigError(_not_a_choice(where, value, meta["choices"]))
        return value
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{where}: must be {_type_name(tp)}, got {type(value).__name__} {value!r}")


RESUMABLE = ("total_steps", "checkpoint_every", "torch_threads")
"""The settings ``--resume`` may change in a saved training config."""


def resumed(
    cls: type[T],
    saved: Mapping[str, Any],
    changes: Mapping[str, Any],
    where: str,
    override: bool = False,
) -> T:
    """The saved config ``saved`` with ``changes`` applied; a change to any setting outside
    `RESUMABLE` is one `ConfigError` naming them all, unless ``override``."""
    differ = sorted(k for k, v in changes.items() if k in saved and saved[k] != v)
    refused = [k for k in differ if k not in RESUMABLE]
    if refused and not override:
        raise ConfigError(
            f"--resume continues the saved config; these settings differ from it: "
            f"{', '.join(refused)} (only {', '.join(RESUMABLE)} may change, unless "
            "--override is given)"
        )
    return from_mapping(cls, {**saved, **changes}, where)


def changed_settings(
    before: Mapping[str, Any], after: Mapping[str, Any], skip: Iterable[str] = RESUMABLE
) -> dict[str, dict[str, Any]]:
    """The settings whose parsed values differ between two configs, by dotted name
    (``reward.ego_at_fault``), as ``{name: {"before": ..., "after": ...}}``; top-level
    names in ``skip`` and settings that only one of them has are left out."""
    out: dict[str, dict[str, Any]] = {}

    def walk(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str) -> None:
        for key in sorted(set(a) & set(b)):
            if not prefix and key in skip:
                continue
            x, y = a[key], b[key]
            if isinstance(x, Mapping) and isinstance(y, Mapping):
                walk(x, y, f"{prefix}{key}.")
            elif x != y:
                out[f"{prefix}{key}"] = {"before": x, "after": y}

    walk(before, after, "")
    return out


def check_resumed_settings(
    file: Path | str, trained: Mapping[str, Any], now: Mapping[str, Any], override: bool
) -> dict[str, dict[str, Any]]:
    """The settings of ``now`` (the config a resume will train with) that differ from
    ``trained`` (what the checkpoint trained with), outside `RESUMABLE`: one `ConfigError`
    naming each unless ``override``; returned, for the run's provenance, when it is."""
    changed = changed_settings(trained, now)
    if changed and not override:
        shown = "; ".join(f"{k} {v['before']!r} -> {v['after']!r}" for k, v in changed.items())
        raise ConfigError(
            f"{file}: differs from the config its checkpoint trained with ({shown}); restore "
            "it, train a new run with the new settings, or resume with --override to apply "
            "them (recorded in provenance.json)"
        )
    return changed


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build the dataclass ``cls`` from ``data``, checking keys, types and bounds."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: must be a table, got {type(data).__name__}")
    hints = _hints(cls)  # type: ignore[arg-type]
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        here = f"{where}.{key}" if where else str(key)
        if key not in fields:
            raise ConfigError(f"{here}: unknown key {key!r}{nearest_key(str(key), list(fields))}")
        kwargs[key] = _convert(here, value, hints[key], fields[key].metadata)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        # Messages from __post_init__ name the field relative to the table: prefix the table.
        text = str(exc)
        raise ConfigError(
            f"{where}.{text}" if where and not text.startswith(where) else text
        ) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None


def to_mapping(obj: Any) -> Any:
    """The inverse of `from_mapping`: nested dicts, lists and scalars (TOML-compatible)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if value is None:
                continue
            out[f.name] = to_mapping(value)
        return out
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj


# --------------------------------------------------------------------------- flags


def add_config_flags(
    parser: Any,
    cls: type,
    skip: tuple[str, ...] = (),
    required: tuple[str, ...] = (),
    more_help: Mapping[str, str] | None = None,
) -> None:
    """One flag per field of the config dataclass ``cls`` (``--total-steps``...), each
    defaulting to None (unset: the dataclass's default applies), with the field's ``doc``
    (and ``more_help``'s text for it) as its help. A bool field is ``--x / --no-x``, a tuple
    of ints takes a comma-separated list (``--hdvs 0,1``); fields in ``required`` must be
    given; mappings and nested tables have no flag (``--config F``, or the command's own
    ``NAME=VALUE`` flags), nor have the fields in ``skip``. Every command that has a config
    dataclass builds its flags here, so the dataclass is the one source of names, defaults,
    bounds and help."""
    import argparse

    extra = dict(more_help or {})
    for f in dataclasses.fields(cls):
        text = str(f.type)
        if f.name in skip or text.startswith(("dict", "Mapping")) or _is_table(f):
            continue
        flag = "--" + f.name.replace("_", "-")
        doc = f.metadata.get("doc", "")
        if f.name in extra:
            doc = f"{doc}: {extra[f.name]}" if doc else extra[f.name]
        default = f.default if f.default is not dataclasses.MISSING else "see the docs"
        if f.name in required or default is None:  # None: the doc says what unset means
            tail = ""
            kwargs: dict[str, Any] = {"required": True} if f.name in required else {"default": None}
        else:
            shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
            tail, kwargs = f" (default: {shown})", {"default": None}
        if text in ("bool", str(bool)):
            parser.add_argument(
                flag, dest=f.name, action=argparse.BooleanOptionalAction, help=doc + tail, **kwargs
            )
            continue
        if text.startswith("tuple[int"):
            parser.add_argument(
                flag,
                dest=f.name,
                type=_int_list,
                metavar="I[,J...]",
                help=doc + tail,
                **kwargs,
            )
            continue
        kind = {"int": int, "float": float}.get(text.split(" ")[0], str)
        choices = [str(c) for c in f.metadata.get("choices") or () if c is not None]
        # choices are checked by the dataclass (with the nearest one on a typo), not argparse
        parser.add_argument(
            flag,
            dest=f.name,
            type=kind,
            metavar="{" + ",".join(choices) + "}" if choices else f.name.upper(),
            help=doc + tail,
            **kwargs,
        )


def _is_table(f: Any) -> bool:
    return (
        f.default is dataclasses.MISSING
        and f.default_factory is not dataclasses.MISSING
        and (dataclasses.is_dataclass(f.default_factory))
    )


def _int_list(text: str) -> list[int]:
    import argparse

    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 0,1, got {text!r}") from None


def config_from_flags(
    args: Any,
    cls: type,
    where: str,
    base: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Any:
    """The config ``cls`` from ``base`` (a TOML file's table or a saved config), the flags
    given (`add_config_flags`; they win) and ``extra`` (values the command parsed itself,
    such as ``NAME=VALUE`` flags), in that order of precedence, merged once. A bad value is
    one `ConfigError` naming both the flag and the field (``--budget (campaign.budget):
    ...``)."""
    data = dict(base or {})
    given: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        value = getattr(args, f.name, None)
        if value is not None:
            data[f.name] = value
            given[f.name] = "--" + f.name.replace("_", "-")
    data.update(extra or {})
    try:
        return from_mapping(cls, data, where)
    except ConfigError as exc:
        text = str(exc)
        for name, flag in given.items():
            prefix = f"{where}.{name}:"
            if text.startswith(prefix):
                raise ConfigError(f"{flag} ({where}.{name}):{text[len(prefix) :]}") from None
        raise


def read_toml(path: Any, what: str = "") -> dict[str, Any]:
    """The table of the TOML file ``path``; one `ConfigError` naming the file (after
    ``what``, e.g. ``--config``) when it is missing or unreadable, not UTF-8, or malformed."""
    import tomllib
    from pathlib import Path

    file = Path(path)
    where = f"{what}: {file}" if what else str(file)
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{where}: file not found") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{where}: not UTF-8 text (byte {exc.start}); TOML files are UTF-8"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: malformed TOML: {exc}") from None
