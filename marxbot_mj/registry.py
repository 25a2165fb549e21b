"""A registry of named objects (tasks, stations, experts, policies), as dm_control's `SUITE` and
LeRobot's policy configs are: product code asks for an object by name and asks the object, and a
new one is one `register` call. Each registry is one `Registry` instance in its layer."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Objects of one kind by their `name`; `check` refuses an object it cannot serve."""

    def __init__(self, kind: str, check: Callable[[T], None] | None = None):
        self.kind, self._check, self._items = kind, check, {}

    def register(self, item: T) -> T:
        name = item.name  # type: ignore[attr-defined]
        if name in self._items:
            raise ValueError(f"a {self.kind} named {name!r} is registered already")
        if self._check is not None:
            self._check(item)
        self._items[name] = item
        return item

    def unregister(self, name: str) -> None:
        """Remove one (for tests that register their own)."""
        self.get(name)
        del self._items[name]

    def get(self, name: str) -> T:
        if name not in self._items:
            choices = ", ".join(self._items)
            raise ValueError(f"unknown {self.kind} {name!r}: choose one of {choices}")
        return self._items[name]

    def names(self) -> tuple[str, ...]:
        return tuple(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(tuple(self._items.values()))
