"""Named registries: one place per fact (backbones, heads, losses, update rules, methods).

Every choice a config offers, every list a table or report iterates over, and every error that names the
valid options reads its registry, so adding an entry is the only step needed to make it available everywhere.
"""

from __future__ import annotations

from typing import Any, Generic, Iterator, TypeVar

from .errors import ConfigError

T = TypeVar("T")


class Registry(Generic[T]):
    """An ordered name -> entry mapping for one kind of thing (``what`` names it in error messages)."""

    def __init__(self, what: str):
        self.what = what
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T | None = None, *, replace: bool = False):
        """Add ``entry`` as ``name``; used bare (``register(name, cls)``) or as a class decorator."""
        if entry is None:
            return lambda obj: self.register(name, obj, replace=replace)
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.what}: a registry name must be a non-empty string, got {name!r}")
        if name in self._entries and not replace:
            raise ValueError(f"{self.what}: {name!r} is already registered (pass replace=True to override)")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        self._entries.pop(name, None)

    def __getitem__(self, name: str) -> T:
        return self._entries[self.check(name)]

    def check(self, name: Any, field: str | None = None) -> str:
        """``name`` if registered, else a ValueError naming ``field`` (default: the registry's noun)."""
        if not isinstance(name, str) or name not in self._entries:
            raise ConfigError(f"{field or self.what}: unknown {self.what} {name!r}; expected one of {self.names()}")
        return name

    def names(self) -> list[str]:
        return list(self._entries)

    def items(self):
        return self._entries.items()

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.what!r}, {self.names()})"
