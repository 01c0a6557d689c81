"""What dataset validation returns: a verdict plus every problem found, each naming the
file (:func:`nkbench.dataset.validate.validate` fills it; the per-file checks add to it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Problem:
    """One problem: the file (relative to the dataset root) and what is wrong."""

    file: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"


@dataclass
class ValidationReport:
    """The verdict of :func:`validate` with every problem found."""

    path: Path
    problems: list[Problem] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, file: str, message: str) -> None:
        self.problems.append(Problem(file, message))

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "ok": self.ok,
            "problems": [{"file": p.file, "message": p.message} for p in self.problems],
            "stats": self.stats,
        }
