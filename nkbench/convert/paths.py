"""Hostile paths: what convert reads stays inside the source folder, what it writes inside --out.

- A symlink inside a source folder (or TravelUAV episode) whose target lies outside it is not
  read unless ``--follow-symlinks`` is given; a folder reached twice (a symlink loop such as
  ``x -> .``) is walked once.
- Names that end up as path components (view names from a topic map or a topic, episode
  ids) are checked to be one plain component, so no ``../`` can lead a write out of --out.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

from nkbench.errors import ConvertError

_COMPONENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")


def safe_component(name: str, what: str, where: str = "") -> str:
    """``name`` if it is one plain path component (letters, digits, ``_ . -``), else an error."""
    if not isinstance(name, str) or not _COMPONENT.fullmatch(name) or name in (".", ".."):
        prefix = f"{where}: " if where else ""
        raise ConvertError(
            f"{prefix}{what} {name!r} is not a plain name (use letters, digits, _ . -; "
            "no '/' or '..')"
        )
    return name


def sanitize_component(name: str, fallback: str = "view") -> str:
    """A plain path component made from ``name`` (unsafe characters become ``_``)."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip(".")[:128]
    return s if s and s[0] != "-" else fallback


def is_inside(path: Path, root: Path) -> bool:
    """Whether ``path``, with every symlink resolved, lies inside ``root`` (also resolved)."""
    try:
        target = path.resolve(strict=False)
        base = root.resolve(strict=False)
    except (OSError, RuntimeError):  # RuntimeError: a symlink loop on older Pythons
        return False
    return target == base or base in target.parents


def check_inside(path: Path, root: Path, follow_symlinks: bool) -> Path:
    """``path`` if reading it cannot leave ``root`` (or ``follow_symlinks``), else an error."""
    if follow_symlinks or is_inside(path, root):
        return path
    raise ConvertError(
        f"{path}: a symlink to outside the source folder {root} (pass --follow-symlinks to read it)"
    )


def walk_files(root: Path, follow_symlinks: bool) -> Iterator[Path]:
    """Every regular file under ``root`` in sorted order, each folder once, symlinks guarded.

    Links leading outside ``root`` are skipped unless ``follow_symlinks``; a folder whose real
    path was already walked (a loop) is skipped either way.
    """
    seen: set[tuple[int, int]] = set()

    def visit(d: Path) -> Iterator[Path]:
        try:
            st = d.stat()
        except OSError:
            return
        key = (st.st_dev, st.st_ino)
        if key in seen:
            return
        seen.add(key)
        try:
            entries = sorted(os.scandir(d), key=lambda e: e.name)
        except OSError:
            return
        for e in entries:
            p = Path(e.path)
            if e.is_symlink() and not follow_symlinks and not is_inside(p, root):
                continue
            try:
                if e.is_dir():
                    yield from visit(p)
                elif e.is_file():
                    yield p
            except OSError:
                continue

    yield from visit(root)
