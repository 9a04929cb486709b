"""Building the learning dataclass configs from plain dicts (YAML/JSON/CLI), strictly.

Every config in `learning/` is a dataclass with defaults. `from_dict` rejects unknown keys with a
message naming the valid ones (a typo such as ``clip_parm`` must not silently fall back to the
default), turns lists into tuples for tuple-typed fields and recurses into nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config dict does not fit its dataclass (unknown key, wrong shape)."""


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
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-dict view of a config (tuples kept), suitable for logging or a checkpoint."""
    return dataclasses.asdict(cfg)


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
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        for a in args:  # the first alternative that accepts it
            if dataclasses.is_dataclass(a) and isinstance(value, dict):
                return from_dict(a, value)
            if typing.get_origin(a) is tuple and isinstance(value, (list, tuple)):
                return tuple(value)
        return value
    if origin is tuple and isinstance(value, (list, tuple)):
        return tuple(value)
    if origin is tuple:
        raise ConfigError(f"{where}: expected a list/tuple, got {value!r}")
    return value
