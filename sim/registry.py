"""A name -> spec table that code registers into and the CLI, teleop and experiments read.

Controllers (hybrid.controllers), tasks (experiments.task_registry) and disturbance cases
(sim.disturbances) each keep one. A registry reads as a mapping in registration order, so it
stands wherever a dict of names was; names are looked up when used, never copied at import, so
that a spec registered later (a plugin, a test's toy) is known everywhere at once.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

T = TypeVar("T")


class UnknownName(KeyError):
    """A name no spec is registered under; str() is the whole message (not KeyError's repr)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class Registry(Mapping[str, T], Generic[T]):
    """Specs of one kind by name. `register` refuses a name already taken unless `replace`."""

    def __init__(self, kind: str):
        self.kind = kind  # what the error messages call an entry: "controller", "task", ...
        self._specs: dict[str, T] = {}

    def register(self, name: str, spec: T, replace: bool = False) -> T:
        if not isinstance(name, str) or not _plain(name):
            raise ValueError(f"{self.kind} name {name!r}: letters, digits, '_', '-', '.' only")
        if name in self._specs and not replace:
            raise ValueError(f"a {self.kind} named {name!r} is registered already "
                             "(replace=True to replace it)")
        self._specs[name] = spec
        return spec

    def unregister(self, name: str) -> T:
        return self._specs.pop(name)

    def __getitem__(self, name: str) -> T:
        try:
            return self._specs[name]
        except KeyError:
            raise UnknownName(self.unknown(name)) from None

    def unknown(self, name: str) -> str:
        """The message for a name not registered: what was asked for and what there is."""
        return f"unknown {self.kind} {name!r}; one of {', '.join(self._specs)}"

    def names(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._specs))

    def __len__(self) -> int:
        return len(self._specs)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._specs)})"


def _plain(name: str) -> bool:
    return bool(name) and all(c.isalnum() or c in "_-." for c in name)
