"""A per-world quantity derived from the batched state, kept until the state changes.

A training step resets a few worlds out of hundreds; recomputing the whole batch's observation,
rotations and signals for them cost more than the step's own physics bookkeeping. `RowCache`
recomputes only the rows of the worlds that changed since it was filled.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

_NO_ROWS = np.zeros(0, dtype=np.int64)

Rows = slice | np.ndarray


class RowCache:
    """`get()` -> {name: [B, ...] array}, from `compute(rows) -> {name: [len(rows), ...]}`.

    `clear()` when every world changed (a step), `mark(ids)` when some did (resets). With
    `copy_on_write` a refresh of some rows builds new arrays, so a value handed out before stays
    as it was (callers may keep last step's signals); otherwise the rows are written in place
    (for values that never leave their owner unless copied).
    """

    def __init__(self, compute: Callable[[Rows], dict[str, np.ndarray]],
                 copy_on_write: bool = False):
        self._compute, self._copy = compute, copy_on_write
        self._value: dict[str, np.ndarray] | None = None
        self._stale = _NO_ROWS

    def clear(self) -> None:
        self._value, self._stale = None, _NO_ROWS

    def mark(self, ids: np.ndarray) -> None:
        if self._value is not None:
            self._stale = np.union1d(self._stale, np.asarray(ids, dtype=np.int64))

    @property
    def filled(self) -> bool:
        """Whether a value is held (maybe with stale rows)."""
        return self._value is not None

    def peek(self) -> dict[str, np.ndarray] | None:
        """The held value as it is (stale rows included), for in-place edits of fields that
        do not depend on the state; None when empty."""
        return self._value

    def get(self) -> dict[str, np.ndarray]:
        if self._value is None:
            self._value = self._compute(slice(None))
        elif len(self._stale):
            rows, fresh = self._stale, self._compute(self._stale)
            value = {k: v.copy() for k, v in self._value.items()} if self._copy else self._value
            for k, v in fresh.items():
                value[k][rows] = v
            self._value = value
        self._stale = _NO_ROWS
        return self._value
