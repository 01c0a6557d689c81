"""One small generic registry with helpful misses (used for sources, models and metrics)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

from nkbench.errors import RegistryError

T = TypeVar("T")


class Registry(Generic[T]):
    """A named mapping of entries with a decorator to register them.

    Args:
        kind: What the registry holds, used in error messages ("model", "source", ...).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}
        self._help: dict[str, str] = {}

    def register(self, name: str, help: str = "") -> Callable[[T], T]:
        """Register the decorated object under ``name``."""

        def decorator(obj: T) -> T:
            if name in self._entries and self._entries[name] is not obj:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self._entries[name] = obj
            doc = help or (getattr(obj, "__doc__", None) or "").strip().split("\n")[0]
            self._help[name] = doc
            return obj

        return decorator

    def add(self, name: str, obj: T, help: str = "") -> None:
        """Register ``obj`` under ``name`` without a decorator."""
        self.register(name, help)(obj)

    def get(self, name: str) -> T:
        """Return the entry ``name``; on a miss the error lists the known names."""
        try:
            return self._entries[name]
        except KeyError:
            known = ", ".join(sorted(self._entries)) or "(none)"
            raise RegistryError(f"unknown {self.kind} {name!r}; available: {known}") from None

    def describe(self, name: str) -> str:
        """One-line description of an entry."""
        return self._help.get(name, "")

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._entries)
