"""The shape of a dataset's scene files: types and bounds of what the sim and renderer read.

One check for ``validate`` and the scene reader (``nkbench.world.scene_io.load_scene``), so
``nkbench validate`` refuses exactly the scene files eval would: a wrong type, a NaN origin
(whose cell indices the compiled renderer would follow out of its arrays), a resolution of 0
or 1e-9 (a division by zero, a border of 10^11 cells), a landmark without its position. The
bounds are generous (far beyond any real map) and keep the grids the sim builds allocatable.

Each problem is ``(file, message)``: the file within the scene folder (``scene.json``,
``height.npy``, ``objects.parquet``) and what is wrong, the field first.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.errors import DatasetError
from nkbench.spec import MAX_COORD_M, load_table_spec, parse_arrow_type

SCENE_FILES = ("scene.json", "height.npy", "objects.parquet")

MIN_RESOLUTION_M = 0.1  # the sim pads each grid by ~104 m of cells
MAX_RESOLUTION_M = 1000.0
MAX_GRID_SIDE = 1 << 15  # cells per side of height.npy
MAX_GRID_CELLS = 1 << 25  # cells of height.npy (128 MiB of float32)
MAX_HEIGHT_M = 1e5  # |height| of a cell, an object or a landmark
MAX_ITEMS = 1 << 16  # landmarks, texture waves
MAX_OBJECTS = 1 << 20
MAX_TEXT = 1024  # characters of a name, category, colour


def _number(v: Any) -> bool:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond any float (JSON allows 10**400)
        return False


def _within(v: Any, lo: float, hi: float) -> bool:
    return _number(v) and lo <= v <= hi


def _text(v: Any) -> bool:
    return isinstance(v, str) and len(v) <= MAX_TEXT


def _point(v: Any, n: int) -> bool:
    return (
        isinstance(v, list)
        and len(v) == n
        and all(_within(x, -MAX_COORD_M, MAX_COORD_M) for x in v)
    )


def _shown(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:75] + "..."


def scene_json_problems(meta: Any, scene_id: str | None = None) -> list[str]:
    """Problems of a parsed ``scene.json`` (of the scene ``scene_id``, when given: the id the
    dataset knows it by)."""
    if not isinstance(meta, dict):
        return ["not a JSON object"]
    out: list[str] = []
    for key in ("scene_id", "origin", "resolution_m"):
        if key not in meta:
            out.append(f"missing field {key!r}")
    if "scene_id" in meta and not _text(meta["scene_id"]):
        out.append(f"scene_id {_shown(meta['scene_id'])} is not a text")
    elif "scene_id" in meta and scene_id is not None and meta["scene_id"] != scene_id:
        out.append(f"scene_id {_shown(meta['scene_id'])} is not its folder's name {scene_id!r}")
    if "style" in meta and not _text(meta["style"]):
        out.append(f"style {_shown(meta['style'])} is not a text")
    if "origin" in meta and not _point(meta["origin"], 2):
        out.append(
            f"origin {_shown(meta['origin'])} is not [x, y] of finite numbers of magnitude "
            f"at most {MAX_COORD_M:g} m"
        )
    res = meta.get("resolution_m")
    if "resolution_m" in meta and not _within(res, MIN_RESOLUTION_M, MAX_RESOLUTION_M):
        out.append(
            f"resolution_m {_shown(res)} is not a number in "
            f"[{MIN_RESOLUTION_M:g}, {MAX_RESOLUTION_M:g}] m"
        )
    size = meta.get("size")
    if "size" in meta and not (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in size)
    ):
        out.append(f"size {_shown(size)} is not [nx, ny] of positive integers")
    if "ground_z" in meta and not _number(meta["ground_z"]):
        out.append(f"ground_z {_shown(meta['ground_z'])} is not a finite number")
    if "seed" in meta and not (
        isinstance(meta["seed"], int) and not isinstance(meta["seed"], bool)
    ):
        out.append(f"seed {_shown(meta['seed'])} is not an integer")
    out += _landmark_problems(meta.get("landmarks", []))
    out += _texture_problems(meta.get("texture", {}))
    return out


def _landmark_problems(landmarks: Any) -> list[str]:
    if not isinstance(landmarks, list) or len(landmarks) > MAX_ITEMS:
        return [f"landmarks is not a list of at most {MAX_ITEMS} objects"]
    for i, lm in enumerate(landmarks):
        where = f"landmarks[{i}]"
        if not isinstance(lm, dict):
            return [f"{where} is not a JSON object"]
        for key in ("name", "category", "color"):
            if not _text(lm.get(key)):
                return [f"{where}.{key} {_shown(lm.get(key))} is missing or not a text"]
        if not _point(lm.get("position"), 3):
            return [
                f"{where}.position {_shown(lm.get('position'))} is not [x, y, z] of finite "
                f"numbers of magnitude at most {MAX_COORD_M:g} m"
            ]
        for key in ("radius_m", "height_m"):
            if not _within(lm.get(key), 0.0, MAX_HEIGHT_M):
                return [
                    f"{where}.{key} {_shown(lm.get(key))} is not a number in "
                    f"[0, {MAX_HEIGHT_M:g}] m"
                ]
    return []


def _texture_problems(texture: Any) -> list[str]:
    if not isinstance(texture, dict):
        return ["texture is not a JSON object"]
    phase = texture.get("phase", [])
    if not isinstance(phase, list) or len(phase) > MAX_ITEMS or not all(map(_number, phase)):
        return [f"texture.phase is not a list of at most {MAX_ITEMS} finite numbers"]
    if not phase:
        return []
    freq = texture.get("freq")
    if not (
        isinstance(freq, list)
        and len(freq) == len(phase)
        and all(isinstance(f, list) and len(f) == 2 and all(map(_number, f)) for f in freq)
    ):
        return [
            f"texture.freq is not a list of [fx, fy] pairs of finite numbers, one per phase "
            f"({len(phase)})"
        ]
    return []


def height_problems(height: np.ndarray, meta: Any = None) -> list[str]:
    """Problems of the height grid (a memory map is enough for the shape; values are read)."""
    if height.dtype != np.float32 or height.ndim != 2:
        return [f"not a 2-D float32 height grid (dtype {height.dtype}, {height.ndim} dimensions)"]
    ny, nx = height.shape
    if min(ny, nx) < 1 or max(ny, nx) > MAX_GRID_SIDE or ny * nx > MAX_GRID_CELLS:
        return [
            f"a {ny} x {nx} grid (at least 1, at most {MAX_GRID_SIDE} cells a side and "
            f"{MAX_GRID_CELLS} in all)"
        ]
    size = meta.get("size") if isinstance(meta, dict) else None
    if isinstance(size, list) and size != [nx, ny]:
        return [f"a {ny} x {nx} grid, scene.json's size says [nx, ny] = {_shown(size)}"]
    with np.errstate(all="ignore"):
        top = float(np.abs(height).max())
    if not math.isfinite(top) or top > MAX_HEIGHT_M:
        return [f"not a finite height grid of magnitude at most {MAX_HEIGHT_M:g} m"]
    return []


def objects_problems(table: pa.Table) -> list[str]:
    """Problems of ``objects.parquet``: columns and types of data_specs/scenes.json, no nulls,
    allowed values, finite bounded positions and sizes."""
    if table.num_rows > MAX_OBJECTS:
        return [f"{table.num_rows} objects (at most {MAX_OBJECTS})"]
    out: list[str] = []
    for col in load_table_spec("scenes").columns:
        if col.name not in table.column_names:
            if col.required:
                out.append(f"required column {col.name!r} is missing")
            continue
        got, want = table.schema.field(col.name).type, parse_arrow_type(col.type)
        c = table.column(col.name)
        if not got.equals(want):
            out.append(f"column {col.name!r} has type {got}, the spec says {want}")
        elif c.null_count:
            out.append(f"column {col.name!r} holds {c.null_count} nulls")
        elif col.allowed is not None:
            bad = set(pc.unique(c).to_pylist()) - set(col.allowed)
            if bad:
                out.append(f"column {col.name!r} has values {sorted(bad)[:5]} not in {col.allowed}")
    if out:
        return out
    pos = table.column("position").combine_chunks().flatten().to_numpy(zero_copy_only=False)
    with np.errstate(all="ignore"):
        if not (np.isfinite(pos).all() and (np.abs(pos) <= MAX_COORD_M).all()):
            out.append(f"column 'position' is not finite of magnitude at most {MAX_COORD_M:g} m")
        for name in ("radius_m", "height_m"):
            v = table.column(name).to_numpy()
            if not (np.isfinite(v).all() and ((v >= 0) & (v <= MAX_HEIGHT_M)).all()):
                out.append(f"column {name!r} is not in [0, {MAX_HEIGHT_M:g}] m")
    for name in ("category", "color", "kind"):
        if table.num_rows and pc.max(pc.utf8_length(table.column(name))).as_py() > MAX_TEXT:
            out.append(f"column {name!r} holds a text over {MAX_TEXT} characters")
    return out


def scene_folder_problems(
    directory: str | Path, scene_id: str | None = None
) -> tuple[list[tuple[str, str]], tuple[Any, np.ndarray | None, pa.Table | None]]:
    """Read and check one scene folder: ``([(file, problem), ...], (meta, height, objects))``.

    ``height`` is a read-only memory map (its shape is checked before any value is read);
    a file that is missing or unreadable is a problem and its part is None.
    """
    d = Path(directory)
    problems: list[tuple[str, str]] = []
    meta: Any = None
    height: np.ndarray | None = None
    objects: pa.Table | None = None
    for name in SCENE_FILES:
        if not (d / name).is_file():
            problems.append((name, "file is missing"))
    if (d / "scene.json").is_file():
        try:
            meta = json.loads((d / "scene.json").read_text())
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
            problems.append(("scene.json", f"unreadable JSON ({str(e)[:200]})"))
        else:
            problems += [("scene.json", p) for p in scene_json_problems(meta, scene_id)]
    if (d / "height.npy").is_file():
        try:
            height = np.load(d / "height.npy", mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            problems.append(("height.npy", f"unreadable ({str(e)[:200]})"))
        else:
            problems += [("height.npy", p) for p in height_problems(height, meta)]
    if (d / "objects.parquet").is_file():
        try:
            objects = pq.read_table(d / "objects.parquet")
        except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
            problems.append(("objects.parquet", f"unreadable ({str(e).splitlines()[0][:200]})"))
        else:
            damage = table_problem(objects)
            if damage is not None:
                problems.append(("objects.parquet", damage))
                objects = None
            else:
                problems += [("objects.parquet", p) for p in objects_problems(objects)]
    return problems, (meta, height, objects)


def read_scene_files(
    directory: str | Path, scene_id: str | None = None
) -> tuple[dict[str, Any], np.ndarray, pa.Table]:
    """``(meta, height, objects)`` of a scene folder that passes every check (``height`` an
    in-memory copy), else one DatasetError line naming the file and the problem."""
    problems, (meta, height, objects) = scene_folder_problems(directory, scene_id)
    if problems:
        name, problem = problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise DatasetError(f"{Path(directory) / name}: {problem}{more}")
    assert height is not None and objects is not None
    return meta, np.array(height), objects
