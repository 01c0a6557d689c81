"""Log sources: one module per format, registered in :data:`SOURCES`.

A source is a class with ``detect(path, head) -> bool`` (``head``: the first bytes of a
file, empty for folders) and ``read(path, options) -> LogTrack``. ``nkbench list sources``
prints the registry.
"""

from __future__ import annotations

from nkbench.registry import Registry

SOURCES: Registry = Registry("source")


def load_all() -> Registry:
    """Import every source module so that each registers itself; returns the registry."""
    from nkbench.convert.sources import mcap, text, traveluav_folder, ulog  # noqa: F401

    return SOURCES


__all__ = ["SOURCES", "load_all"]
