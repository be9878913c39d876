"""Typed, validated configuration dataclasses: the one validation style of jaxmec.

Every configuration object (``EnvConfig``, ``PhysicalParams``, ``NetworkConfig``,
``PPOConfig``, the baselines' configs, ``TrainConfig``, ...) is a frozen dataclass that
inherits :class:`Validated`. Its fields carry their constraints as metadata, written with
:func:`setting` (range, choices, element range of a tuple), and ``__post_init__`` checks
every field against its type annotation and that metadata, then calls the class's own
:meth:`Validated.check` for constraints between fields. A bad value raises
:class:`~jaxmec.errors.ConfigError` naming the field and what was expected, before
anything is traced by JAX.

:func:`from_dict` builds such a dataclass from a (partial) nested dict (a TOML file, a
run's ``config.json``, ``--set`` overrides), converting lists to tuples, refusing unknown
keys and prefixing every error with the dotted path of the field (``ppo.lr: ...``);
:func:`to_dict` is its inverse. :func:`merge`, :func:`nest_dotted`, :func:`parse_set` and
:func:`load_toml` are the helpers the command line and the sweep files share.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from jaxmec.errors import ConfigError

_META_KEY = "jaxmec"


def setting(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: Sequence[Any] | None = None,
    odd: bool = False,
    factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with constraints checked by :func:`check_fields`.

    ``lo``/``hi``: inclusive bounds (``lo_open``: ``lo`` excluded) for a number, or for each
    element of a tuple of numbers. ``choices``: the allowed values (strings). ``odd``: an
    odd integer. ``factory``: a default factory instead of ``default``.
    """
    meta = {
        _META_KEY: {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": tuple(choices) if choices else None, "odd": odd}
    }
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _is_number(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, int | float)) or _is_np_number(value)


def _is_np_number(value: Any) -> bool:
    kind = getattr(getattr(value, "dtype", None), "kind", None)
    return kind in ("i", "u", "f") and getattr(value, "ndim", 1) == 0


def check_type(name: str, value: Any, tp: Any) -> None:
    """Raise ConfigError unless ``value`` fits the annotation ``tp`` (no conversion)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{name}: expected one of {', '.join(map(repr, typing.get_args(tp)))}; got {value!r}")
        return
    if origin in (typing.Union, types.UnionType):
        _check_union(name, value, tp)
        return
    if tp in _SCALAR_CHECKS:
        _SCALAR_CHECKS[tp](name, value)
        return
    if origin is tuple:
        _check_tuple(name, value, typing.get_args(tp))
        return
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name}: expected a table, got {value!r} ({type(value).__name__})")
        return
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, tp):
            raise ConfigError(f"{name}: expected a {tp.__name__} table, got {value!r}")
        return
    raise ConfigError(f"{name}: unsupported type {_type_name(tp)}")  # pragma: no cover


def _check_union(name: str, value: Any, tp: Any) -> None:
    """``X | Y | ...``: the first member ``value`` fits; with ``X | None`` and a value, ``X``'s own message."""
    args = typing.get_args(tp)
    others = [a for a in args if a is not type(None)]
    if value is not None and len(others) == 1:  # X | None: X's own (more specific) message
        check_type(name, value, others[0])
        return
    for arg in args:
        try:
            check_type(name, value, arg)
            return
        except ConfigError:
            continue
    raise ConfigError(f"{name}: expected {_type_name(tp)}, got {value!r}")


def _check_none(name: str, value: Any) -> None:
    if value is not None:
        raise ConfigError(f"{name}: expected nothing, got {value!r}")


def _check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: expected true/false, got {value!r} ({type(value).__name__})")


def _check_int(name: str, value: Any) -> None:
    kind = getattr(getattr(value, "dtype", None), "kind", None)
    if isinstance(value, bool) or not (isinstance(value, int) or kind in ("i", "u")):
        raise ConfigError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")


def _check_float(name: str, value: Any) -> None:
    if not _is_number(value):
        raise ConfigError(f"{name}: expected a number, got {value!r} ({type(value).__name__})")
    if not math.isfinite(float(value)):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")


def _check_str(name: str, value: Any) -> None:
    if not isinstance(value, str):
        raise ConfigError(f"{name}: expected a string, got {value!r} ({type(value).__name__})")


#: The checks of the scalar annotations, by type.
_SCALAR_CHECKS: dict[Any, Callable[[str, Any], None]] = {
    type(None): _check_none,
    bool: _check_bool,
    int: _check_int,
    float: _check_float,
    str: _check_str,
}


def _check_tuple(name: str, value: Any, args: tuple[Any, ...]) -> None:
    """``tuple[X, ...]`` (any length) or ``tuple[X, Y]`` (fixed), element by element."""
    if not isinstance(value, tuple):
        raise ConfigError(f"{name}: expected a list, got {value!r} ({type(value).__name__})")
    if len(args) == 2 and args[1] is Ellipsis:
        for i, v in enumerate(value):
            check_type(f"{name}[{i}]", v, args[0])
        return
    if len(value) != len(args):
        raise ConfigError(f"{name}: expected {len(args)} values, got {len(value)}")
    for i, (v, a) in enumerate(zip(value, args, strict=True)):
        check_type(f"{name}[{i}]", v, a)


def _check_meta(name: str, value: Any, meta: dict[str, Any]) -> None:
    choices = meta.get("choices")
    if choices is not None and value is not None and value not in choices:
        raise ConfigError(f"{name}: expected one of {', '.join(map(str, choices))}; got {value!r}")
    lo, hi, lo_open = meta.get("lo"), meta.get("hi"), meta.get("lo_open", False)
    items = [(name, value)]
    if isinstance(value, tuple):
        items = [(f"{name}[{i}]", v) for i, v in enumerate(value)]
    for item_name, v in items:
        if v is None or not _is_number(v):
            continue
        fv = float(v)
        if (lo is not None and (fv < lo or (lo_open and fv == lo))) or (hi is not None and fv > hi):
            low = "-inf" if lo is None else f"{lo:g}"
            high = "inf" if hi is None else f"{hi:g}"
            bracket = "(" if lo_open else "["
            raise ConfigError(f"{item_name}: expected a value in {bracket}{low}, {high}], got {v}")
    if meta.get("odd") and isinstance(value, int) and value % 2 == 0:
        raise ConfigError(f"{name}: expected an odd number, got {value}")


def check_fields(obj: Any) -> None:
    """Check every field of dataclass instance ``obj`` against its annotation and :func:`setting` metadata."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        check_type(f.name, value, hints[f.name])
        _check_meta(f.name, value, f.metadata.get(_META_KEY, {}))


class Validated:
    """Mixin of jaxmec's frozen config dataclasses: fields checked on construction.

    Subclasses override :meth:`check` for constraints between fields (raise ConfigError
    naming the field).
    """

    def __post_init__(self) -> None:
        check_fields(self)
        self.check()

    def check(self) -> None:
        """Constraints between fields (none by default)."""


# ----------------------------------------------------------------------------- dict <-> dataclass
def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Convert ``value`` (from TOML/JSON) towards the annotation ``tp``: lists -> tuples, nested tables."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                out = _coerce(name, value, arg)
                check_type(name, out, arg)
                return out
            except ConfigError:
                continue
        return value
    if tp is float and _is_number(value):
        return float(value)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(args) == len(value):
            return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args, strict=True)))
        return tuple(value)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return from_dict(tp, value, name)
    return value


def from_dict(cls: type, data: Any, prefix: str = "") -> Any:
    """Construct the :class:`Validated` dataclass ``cls`` from a (partial) dict, validating every key.

    Errors name the dotted field (``prefix.key``). An instance of ``cls`` is returned as is.
    """
    if isinstance(data, cls):
        return data
    where = prefix or "config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix + '.' if prefix else ''}{unknown[0]}: unknown key (known keys of {where}: "
            f"{', '.join(sorted(fields))})"
        )
    kwargs = {}
    for key, value in data.items():
        default = fields[key].default
        if dataclasses.is_dataclass(default) and isinstance(value, dict):
            # A partial table overrides the field's own default (which may differ from the class's).
            value = merge(to_dict(default), value)
        kwargs[key] = _coerce(f"{prefix}.{key}" if prefix else key, value, hints[key])
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if not prefix:
            raise
        text = str(exc)
        # Errors of nested tables already carry their own dotted path.
        raise ConfigError(text if text.startswith(prefix + ".") else f"{prefix}.{text}") from exc


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain nested dict of a dataclass (tuples as lists), the inverse of :func:`from_dict`."""

    def conv(x: Any) -> Any:
        if isinstance(x, tuple | list):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(dataclasses.asdict(obj))


def field_names(cls: type) -> tuple[str, ...]:
    """The init field names of dataclass ``cls``."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.init)


# ----------------------------------------------------------------------------- helpers
def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge, ``over`` wins."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def nest_dotted(key: str, value: Any, into: dict[str, Any] | None = None) -> dict[str, Any]:
    """Set ``into["a"]["b"]["c"] = value`` for ``key = "a.b.c"`` (creating tables); returns ``into``.

    Raises ConfigError if a part of the path is already a value, not a table.
    """
    out: dict[str, Any] = {} if into is None else into
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: {part} is not a table")
    node[parts[-1]] = value
    return out


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``["ppo.lr=1e-3", "env.reward='mos'"]`` -> nested dict; values parsed as TOML.

    A value that is not valid TOML is taken as a bare string (``env.reward=mos``).
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE (e.g. ppo.lr=1e-3)")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        try:
            nest_dotted(key, value, out)
        except ConfigError as exc:
            raise ConfigError(f"--set {item!r}: {exc}") from exc
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dict (ConfigError naming the file on failure)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: config file not found") from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"{p}: is a directory, not a TOML file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config file: {exc.strerror or exc}") from exc
