"""A memory of what was touched lately: how a party tells a copy or an answer from news.

Links lose, duplicate and reorder (docs/method.md, "Real links"), so a party keeps
what it sent and what it took: a refusal or a late answer names a setpoint sent a
few round trips ago, and a copy of a chunk arrives up to a delay spread after the
first. None of that needs the distant past. :class:`Recent` forgets a key that
was not touched for ``keep_s`` of session time and keeps at most ``cap`` keys
(the least recently touched go first), so its size follows the rate of new keys
and never the session's length: a sequence touched once an hour ago is gone, one
still in use stays however old it is.

Sans-IO: the caller passes ``now``; nothing here reads a clock.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from typing import Generic, TypeVar

from mmteleop.errors import ConfigError

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

__all__ = ["Recent"]


class Recent(Generic[K, V]):
    """Values by key, each key forgotten ``keep_s`` [s] after it was last touched;
    at most ``cap`` keys."""

    __slots__ = ("_cap", "_items", "_keep_s")

    def __init__(self, keep_s: float, cap: int) -> None:
        if not keep_s > 0.0 or cap < 1:
            raise ConfigError(f"Recent needs keep_s > 0 and cap >= 1, got {keep_s!r}, {cap!r}")
        self._keep_s = keep_s
        self._cap = cap
        self._items: OrderedDict[K, tuple[float, V]] = OrderedDict()  # least recent first

    def touch(self, key: K, now: float, new: Callable[[], V]) -> V:
        """The value of ``key`` (``new()`` if it is not remembered), touched at ``now``;
        keys untouched since ``now - keep_s``, and the least recent beyond ``cap``, go."""
        item = self._items.pop(key, None)
        value = new() if item is None else item[1]
        self._items[key] = (now, value)
        self.forget(now)
        return value

    def forget(self, now: float) -> None:
        """Drop the keys untouched since ``now - keep_s`` and the least recent beyond ``cap``."""
        items = self._items
        while len(items) > self._cap:
            items.popitem(last=False)
        while items:
            t, _ = next(iter(items.values()))
            if now - t <= self._keep_s:
                break
            items.popitem(last=False)

    def get(self, key: K) -> V | None:
        """The value of ``key`` (``None``: not remembered); does not touch it."""
        item = self._items.get(key)
        return None if item is None else item[1]

    def __contains__(self, key: object) -> bool:
        return key in self._items

    def __len__(self) -> int:
        return len(self._items)

    def values(self) -> Iterator[V]:
        """The remembered values, least recently touched first."""
        return (v for _, v in self._items.values())
