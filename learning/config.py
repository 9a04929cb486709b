"""Building the learning dataclass configs from plain dicts (YAML/JSON/CLI), strictly.

Every config in `learning/` is a dataclass with defaults. `from_dict` rejects unknown keys with a
message naming the valid ones (a typo such as ``clip_parm`` must not silently fall back to the
default), turns lists into tuples for tuple-typed fields and recurses into nested dataclasses.
Scalars must fit their field's type: a float field takes a number or a numeric string (YAML 1.1
reads ``1e-3`` as a string), never NaN or infinity (a field that can be off or unbounded takes
null); an int field takes an integral number below 2**63 in size; bool and str fields take only
their own type. Ranges are the dataclasses' own: their `__post_init__` checks them with the
`require_*` helpers here, and `from_dict` turns any such ValueError into a one-line `ConfigError`
naming the class.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config dict does not fit its dataclass (unknown key, wrong shape or type)."""


INT_LIMIT = 2**63  # numpy's generators and arrays hold integers in int64
_NOT_SCALAR = object()  # the hint is not one of the plain scalar types


def _real(value: Any, where: str, expected: str) -> float:
    """A real number from a number or a numeric string (YAML reads `1e-3` as a string)."""
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ConfigError(f"{where}: expected {expected}, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{where}: expected {expected}, got {value!r}")
    return value


def _scalar(hint: Any, value: Any, where: str) -> Any:
    """`value` as the scalar type `hint` (float, int, bool, str), or _NOT_SCALAR for other hints."""
    if hint is float:
        value = _real(value, where, "a number")
        if not math.isfinite(value):  # a rate or a gain of inf trains, then diverges
            raise ConfigError(f"{where}: expected a finite number, got "
                              f"{'NaN' if math.isnan(value) else value!r}")
        return float(value)
    if hint is int:
        value = _real(value, where, "an integer")
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if not -INT_LIMIT <= int(value) < INT_LIMIT:  # seeds and counts go through int64
            raise ConfigError(f"{where}: expected an integer below 2**63, got {int(value)}")
        return int(value)
    if hint is bool:
        if isinstance(value, bool) or type(value).__name__ == "bool_":
            return bool(value)
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return _NOT_SCALAR


def _tuple(hint: Any, value: Any, where: str) -> tuple:
    args = typing.get_args(hint)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
    if args and len(args) != len(value):
        raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
    if not args:
        return tuple(value)
    return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))


def from_dict(cls: type[T], data: dict[str, Any] | None) -> T:
    """Build dataclass `cls` from `data`; unknown keys raise `ConfigError`."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected a dict, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{cls.__name__}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid keys are: {', '.join(sorted(fields))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints.get(name), value, f"{cls.__name__}.{name}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:  # a range check of the dataclass: one line naming the class
        text = str(exc)
        raise ConfigError(text if text.startswith(cls.__name__) else f"{cls.__name__}: {text}") from None


class FromDict:
    """Mixin of the config dataclasses: `Config.from_dict(data)` is `from_dict(Config, data)`."""

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any] | None) -> T:
        return from_dict(cls, data)


def _values(cfg: Any, name: str) -> tuple:
    value = getattr(cfg, name)
    return tuple(value) if isinstance(value, (tuple, list)) else (value,)


def _require(cfg: Any, names: tuple[str, ...], ok, what: str) -> None:
    for name in names:
        values = [v for v in _values(cfg, name) if v is not None]
        if not all(ok(v) for v in values):
            raise ConfigError(f"{type(cfg).__name__}.{name} must be {what}, got "
                              f"{getattr(cfg, name)!r}")


def require_positive(cfg: Any, *names: str) -> None:
    """Range check for a dataclass's `__post_init__`: every named field (or each of its values)
    is > 0; None passes (it means "off" or "unbounded" wherever a field allows it)."""
    _require(cfg, names, lambda v: v > 0, "> 0")


def require_non_negative(cfg: Any, *names: str) -> None:
    _require(cfg, names, lambda v: v >= 0, ">= 0")


def require_fraction(cfg: Any, *names: str) -> None:
    """Every named field lies in [0, 1]."""
    _require(cfg, names, lambda v: 0 <= v <= 1, "in [0, 1]")


def require_interval(cfg: Any, *names: str) -> None:
    """Every named field is a (low, high) pair with low <= high."""
    for name in names:
        value = getattr(cfg, name)
        if value is not None and not (len(value) == 2 and value[0] <= value[1]):
            raise ConfigError(f"{type(cfg).__name__}.{name} must be (low, high) with low <= high, "
                              f"got {value!r}")


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-dict view of a config (tuples kept), suitable for logging or a checkpoint."""
    return dataclasses.asdict(cfg)


def jsonable(value: Any) -> Any:
    """`value` with tuples as lists and numpy scalars as Python ones, for json.dumps."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and getattr(value, "shape", None) == ():  # numpy scalar
        return value.item()
    return value


def _coerce(hint: Any, value: Any, where: str) -> Any:
    if hint is None:
        return value
    if dataclasses.is_dataclass(hint) and isinstance(value, dict):
        return from_dict(hint, value)
    if dataclasses.is_dataclass(hint) and isinstance(value, str) and hasattr(hint, "preset"):
        try:  # a named preset, e.g. randomization: robust
            return hint.preset(value)
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    scalar = _scalar(hint, value, where)
    if scalar is not _NOT_SCALAR:
        return scalar
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        errors = []
        for a in args:  # the first alternative that accepts it
            if dataclasses.is_dataclass(a) and isinstance(value, dict):
                return from_dict(a, value)
            if typing.get_origin(a) is tuple and isinstance(value, (list, tuple)):
                return _tuple(a, value, where)
            if a in (float, int, bool, str):
                try:
                    return _scalar(a, value, where)
                except ConfigError as exc:
                    errors.append(exc)
        if errors and all(a in (float, int, bool, str) or typing.get_origin(a) is tuple
                          for a in args):
            raise errors[0]
        return value
    if origin is tuple and isinstance(value, (list, tuple)):
        return _tuple(hint, value, where)
    if origin is tuple:
        raise ConfigError(f"{where}: expected a list/tuple, got {value!r}")
    return value


def read_config_file(path: str | Path) -> dict[str, Any]:
    """A config dict from a .json, .yaml or .yml file (the top level must be a mapping)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        data = yaml.safe_load(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """`key.sub=value` -> (["key", "sub"], value): the value in TOML syntax (a bare word that
    is not TOML is a string, so paths need no quotes); a list entry by its index, e.g.
    `controllers.0.checkpoint=...`."""
    key, sep, raw = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path):
        raise ConfigError(f"--set {text!r}: expected key.sub=value")
    import tomllib

    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict:
    """`data` with each `--set key.sub=value` applied (a copy; nested tables created as
    needed). Unknown keys are left to the dataclass's strict loading to name."""
    import copy

    out = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        node: Any = out
        for i, part in enumerate(path[:-1]):
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(f"--set {text!r}: {'.'.join(path[:i])} has entries "
                                      f"0..{len(node) - 1}, not {part!r}")
                node = node[int(part)]
            else:
                if node.get(part) is None:
                    node[part] = {}
                node = node[part]
            if not isinstance(node, (dict, list)):
                raise ConfigError(f"--set {text!r}: {'.'.join(path[:i + 1])} is a value, "
                                  "not a table")
        last = path[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"--set {text!r}: no entry {last!r}")
            node[int(last)] = value
        else:
            node[last] = value
    return out


def changed_keys(old: Any, new: Any) -> list[str]:
    """The dotted keys whose values differ between two configs (dataclasses or dicts)."""
    def flat(value: Any, prefix: str = "") -> dict[str, Any]:
        if dataclasses.is_dataclass(value):
            value = dataclasses.asdict(value)
        if isinstance(value, dict):
            out: dict[str, Any] = {}
            for k, v in value.items():
                out.update(flat(v, f"{prefix}{k}."))
            return out
        return {prefix[:-1]: jsonable(value)}

    a, b = flat(old), flat(new)
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
