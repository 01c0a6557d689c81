"""Log sources: one module per format, registered in :data:`SOURCES`.

A source is a class with ``detect(path, head) -> bool`` (``head``: the first bytes of a
file, empty for folders) and ``read(path, options) -> LogTrack``. ``nkbench list sources``
prints the registry.
"""

from __future__ import annotations

from nkbench.registry import Registry

SOURCES: Registry = Registry("source")
# Every format, in the order messages and --help list them; each registers a source of the
# same name (a test checks the two agree) and has a writer beside its reader.
FORMATS = ("mcap", "ulog", "tum", "euroc", "kitti", "traveluav")


def load_all() -> Registry:
    """Import every source module so that each registers itself; returns the registry."""
    from nkbench.convert.sources import text, traveluav_folder, ulog  # noqa: F401
    from nkbench.convert.sources.mcap import reader  # noqa: F401

    return SOURCES


__all__ = ["FORMATS", "SOURCES", "load_all"]
