"""Dataset validation: a verdict plus every problem found, each naming the file.

Checks the whole contract of data_specs/: info.json fields and version, schemas and Arrow
types of every table, spec version in parquet key-value metadata, allowed values, NaN/inf,
timestamps, row groups against the episodes table, counts against info.json, the fingerprint.
The per-file checks live beside it: ``episodes_check``, ``steps_check`` (both over
``table_check``'s schema, value and NaN/inf checks), ``info_check``, ``scene_check``; the
verdict is a ``validation_report.ValidationReport``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.dataset.episodes_check import check_episodes
from nkbench.dataset.fingerprint import ASSET_DIRS, dataset_fingerprint
from nkbench.dataset.info_check import info_problems
from nkbench.dataset.paths import component_problem, confinement_problem
from nkbench.dataset.scene_check import scene_folder_problems
from nkbench.dataset.steps_check import check_steps
from nkbench.dataset.validation_report import ValidationReport
from nkbench.errors import DatasetError, SpecError
from nkbench.spec import check_spec_version

INFO_FIELDS = (
    "spec_version",
    "creator",
    "frames",
    "step_rule",
    "lookahead",
    "views",
    "columns",
    "splits",
    "scenes",
    "source",
    "fingerprint",
)
TOP_FILES = ("meta/info.json", "episodes.parquet")  # read before anything else
_MAX_PER_KIND = 20  # problems of one kind per file before summarising


def validate(path: str | Path) -> ValidationReport:
    """Validate a dataset directory against the spec.

    Raises:
        DatasetError: the path is missing or not a dataset at all.
        SpecError: the dataset has a spec version this package cannot read.
    """
    root = Path(path)
    if not root.exists():
        raise DatasetError(f"{root}: no such directory")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a directory")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{root}: not an nkbench dataset (meta/info.json is missing)")
    rep = ValidationReport(root)
    for rel in TOP_FILES:
        problem = confinement_problem(root, rel)
        if problem is not None:
            rep.add(rel, problem)
    if not rep.ok:
        return rep  # never read another folder's info or episodes
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        rep.add("meta/info.json", f"unreadable JSON ({e})")
        return rep
    if not isinstance(info, dict):
        rep.add("meta/info.json", "not a JSON object")
        return rep
    try:
        check_spec_version(info.get("spec_version"), str(info_path))
    except SpecError as e:
        if "newer" in str(e):
            raise
        rep.add("meta/info.json", str(e).split(": ", 1)[-1])
        return rep
    for name in INFO_FIELDS:
        if name not in info:
            rep.add("meta/info.json", f"missing field {name!r}")
    for name, problem in info_problems(info):
        rep.add("meta/info.json", f"{name}: {problem}")
    if not rep.ok:
        return rep

    sizes = _sizes(info, rep)
    # Damaged values (inf, 1e300) are what validate reports; numpy's overflow warnings on
    # the way would only repeat them as noise.
    with np.errstate(all="ignore"):
        episodes = check_episodes(root, info, sizes, rep)
        check_steps(root, info, sizes, episodes, rep)
        _check_scenes(root, info, rep)
    if not _check_confined(root, rep):
        return rep  # the fingerprint would read the files outside
    expected = dataset_fingerprint(root, info)
    if info.get("fingerprint") != expected:
        rep.add(
            "meta/info.json",
            f"fingerprint mismatch: recorded {info.get('fingerprint')}, content gives {expected}",
        )
    return rep


_VERIFIED: set[tuple[Any, ...]] = set()  # datasets this process validated, by file stamps


def _stamps(root: Path) -> tuple[Any, ...]:
    """What identifies a dataset's files without reading them: path, size and mtime of
    info.json and of every file the fingerprint reads (a change means a fresh validation)."""
    files = [root / "meta" / "info.json", root / "episodes.parquet"]
    for sub in ("steps", "scenes", *ASSET_DIRS):
        if (root / sub).is_dir():
            files.extend(sorted((root / sub).rglob("*")))
    out: list[Any] = [str(root.resolve())]
    for p in files:
        try:
            st = p.lstat()
        except OSError:
            continue
        out.append((p.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns, st.st_mode))
    return tuple(out)


def open_checked(path: str | Path) -> Any:
    """The :class:`~nkbench.dataset.Dataset` at ``path`` once :func:`validate` passes it.

    What eval, train and report read goes through here: every validator check (schema,
    finiteness, ranges, counts, sizes, paths confined to the dataset) and the fingerprint
    recomputed from the bytes, so a run's recorded fingerprint is the content's. Validation is
    remembered per process until a file changes (size, mtime), so repeated runs on one dataset
    (reproduce workers) pay it once.

    Raises:
        DatasetError: the first problem, in one line naming its file (``nkbench validate``
            lists them all).
    """
    from nkbench.dataset.reader import Dataset

    root = Path(path)
    if not (root / "meta" / "info.json").is_file():
        return Dataset(root)  # the reader's own one-line error for a missing dataset
    key = _stamps(root)
    if key not in _VERIFIED:
        rep = validate(root)
        if not rep.ok:
            # The most upstream file's problem first: a bad episodes.parquet row also shows
            # as a mismatch in its steps file, and the cause is the row.
            upstream = {"meta/info.json": 0, "episodes.parquet": 1}
            p = min(rep.problems, key=lambda pr: upstream.get(pr.file, 2))
            more = len(rep.problems) - 1
            tail = f" (+{more} more problems; `nkbench validate {root}` lists them)" if more else ""
            raise DatasetError(f"{root / p.file}: {p.message}{tail}")
        _VERIFIED.add(key)
    return Dataset(root)


def _sizes(info: dict[str, Any], rep: ValidationReport) -> dict[str, int]:
    sizes: dict[str, int] = {}
    try:
        sizes["K"] = int(info["lookahead"]["k"])
    except (KeyError, TypeError, ValueError):
        rep.add("meta/info.json", "lookahead.k missing or not an integer")
    views = info.get("views")
    if views:
        try:
            sizes["V"] = len(views["names"])
            sizes["D"] = int(views["feature_dim"])
            chans = views.get("channels") or []
            if chans and sum(int(c["size"]) for c in chans) != sizes["D"]:
                rep.add("meta/info.json", "views.channels sizes do not sum to views.feature_dim")
        except (KeyError, TypeError, ValueError):
            rep.add("meta/info.json", "views needs names and feature_dim")
    return sizes


def _check_confined(root: Path, rep: ValidationReport) -> bool:
    """Every data file the fingerprint reads is inside the dataset (no symlink out); False
    when one is not."""
    ok = True
    for sub in ("steps", "scenes", *ASSET_DIRS):
        if (root / sub).is_symlink() or (root / sub).is_dir():
            problem = confinement_problem(root, sub)
            if problem is not None:
                rep.add(sub, problem)
                ok = False
                continue
            for p in (root / sub).rglob("*"):
                if p.is_symlink():
                    rel = p.relative_to(root).as_posix()
                    problem = confinement_problem(root, rel)
                    if problem is not None:
                        rep.add(rel, problem)
                        ok = False
    return ok


def _check_scenes(root: Path, info: dict[str, Any], rep: ValidationReport) -> None:
    scenes = info.get("scenes")
    if not scenes:
        return
    for sid in scenes.get("ids", []):
        problem = component_problem(sid) or confinement_problem(root, f"scenes/{sid}")
        if problem is not None:
            rep.add("meta/info.json", f"scene id {problem}")
            continue
        d = root / "scenes" / sid
        if not d.is_dir():
            rep.add(f"scenes/{sid}", "scene directory is missing")
            continue
        # The checks the scene reader runs (eval, figures): validate refuses what they would.
        for name, problem in scene_folder_problems(d, sid)[0]:
            rep.add(f"scenes/{sid}/{name}", problem)
