"""Read datasets: splits, episode iteration, filters and batched loading of many episodes."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.dataset.info_check import info_problems
from nkbench.dataset.paths import (
    component_problem,
    confinement_problem,
    dataset_file,
    image_ref_problem,
)
from nkbench.errors import DatasetError, SpecError
from nkbench.geometry import yaw_from_quat
from nkbench.spec import HINT_WORDS, check_spec_version

HINT_INDEX = {w: i for i, w in enumerate(HINT_WORDS)}


def fixed_list_to_numpy(col: pa.ChunkedArray | pa.Array, width: int) -> np.ndarray:
    """(N, width) numpy view of a FixedSizeList column (nulls become NaN)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if arr.null_count:
        out = np.full((len(arr), width), np.nan)
        valid = np.asarray(arr.is_valid())
        vals = arr.filter(pa.array(valid)).flatten().to_numpy(zero_copy_only=False)
        out[valid] = vals.reshape(-1, width)
        return out
    return arr.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)


def read_info(path: str | Path) -> dict[str, Any]:
    """Load and version-check ``meta/info.json`` of a dataset directory."""
    root = Path(path)
    if not root.exists():
        raise DatasetError(f"{root}: no such directory")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a directory")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{root}: not an nkbench dataset (meta/info.json is missing)")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise SpecError(f"{info_path}: unreadable JSON ({e})") from None
    if not isinstance(info, dict):
        raise SpecError(f"{info_path}: not a JSON object")
    check_spec_version(info.get("spec_version"), str(info_path))
    for name in ("lookahead", "splits"):  # what every reader needs
        if name not in info:
            raise SpecError(f"{info_path}: missing field {name!r}")
    problems = info_problems(info)
    if problems:
        name, problem = problems[0]
        more = f" (and {len(problems) - 1} more; see nkbench validate)" if len(problems) > 1 else ""
        raise SpecError(f"{info_path}: {name}: {problem}{more}")
    return info


@dataclass
class Episode:
    """One episode: its episodes-table row (``meta``) and its step arrays."""

    meta: dict[str, Any]
    timestamps: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray
    waypoints: np.ndarray
    lookahead: np.ndarray  # (T, K, 3)
    stop: np.ndarray
    features: np.ndarray | None = None  # (T, V, D)
    velocities: np.ndarray | None = None
    hints: list[str | None] | None = None
    image_refs: list[list[str]] | None = None

    @property
    def episode_index(self) -> int:
        return int(self.meta["episode_index"])

    @property
    def episode_id(self) -> str:
        return str(self.meta["episode_id"])

    @property
    def n_steps(self) -> int:
        return len(self.timestamps)

    @property
    def reference_path(self) -> np.ndarray:
        return np.asarray(self.meta["reference_path"], dtype=np.float64).reshape(-1, 3)

    @property
    def yaw(self) -> np.ndarray:
        return yaw_from_quat(self.orientations)


@dataclass
class EpisodeBatch:
    """Many episodes padded to a common length T (``mask`` marks real steps).

    Arrays are numpy; :meth:`to_torch` converts them. Hints are indices into HINT_WORDS
    (-1 where there is none).
    """

    episode_index: np.ndarray  # (B,)
    lengths: np.ndarray  # (B,)
    mask: np.ndarray  # (B, T) bool
    positions: np.ndarray  # (B, T, 3)
    yaw: np.ndarray  # (B, T)
    orientations: np.ndarray  # (B, T, 4)
    waypoints: np.ndarray  # (B, T, 3)
    lookahead: np.ndarray  # (B, T, K, 3)
    stop: np.ndarray  # (B, T) bool
    hints: np.ndarray  # (B, T) int64
    features: np.ndarray | None  # (B, T, V, D) float32
    instructions: list[str]
    meta: pd.DataFrame
    reference_paths: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.episode_index)

    def to_torch(self, device: str = "cpu") -> dict[str, Any]:
        """The array fields as torch tensors (float32 for geometry) on ``device``."""
        import torch

        out: dict[str, Any] = {}
        for name in ("episode_index", "lengths", "hints"):
            out[name] = torch.as_tensor(getattr(self, name), dtype=torch.long, device=device)
        for name in ("mask", "stop"):
            out[name] = torch.as_tensor(getattr(self, name), dtype=torch.bool, device=device)
        for name in ("positions", "yaw", "orientations", "waypoints", "lookahead"):
            out[name] = torch.as_tensor(getattr(self, name), dtype=torch.float32, device=device)
        out["features"] = (
            None
            if self.features is None
            else torch.as_tensor(self.features, dtype=torch.float32, device=device)
        )
        out["instructions"] = self.instructions
        return out


def _check_damage(path: Path, t: pa.Table) -> None:
    problem = table_problem(t)
    if problem is not None:
        raise DatasetError(f"{path}: {problem}")


def _check_columns(path: Path, t: pa.Table, table: str, sizes: dict[str, int]) -> None:
    """Required columns present and every spec column of its spec type (what the readers
    convert with fixed widths); validate lists every problem, this names the first."""
    from nkbench.spec import load_table_spec, parse_arrow_type

    for col in load_table_spec(table).columns:
        if col.name not in t.column_names:
            if col.required:
                raise DatasetError(f"{path}: required column {col.name!r} is missing")
            continue
        try:
            want = parse_arrow_type(col.type, sizes)
        except SpecError:  # a size this dataset does not define (no views)
            continue
        got = t.schema.field(col.name).type
        if not got.equals(want):
            raise DatasetError(f"{path}: column {col.name!r} has type {got}, the spec says {want}")


def image_ref_problems(col: pa.ChunkedArray | pa.Array, root: Path | None = None) -> list[str]:
    """The problem of each bad distinct entry of an ``image_refs`` column (see
    :func:`~nkbench.dataset.paths.image_ref_problem`; ``root`` also checks the files)."""
    values = pc.unique(pc.list_flatten(col)).to_pylist()
    return [p for v in values if (p := image_ref_problem(v, root)) is not None]


def _check_image_refs(path: Path, t: pa.Table) -> None:
    # Once per steps file: a reader never hands out a path that leaves the dataset.
    if "image_refs" in t.column_names:
        bad = image_ref_problems(t.column("image_refs"))
        if bad:
            more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
            raise DatasetError(f"{path}: image_refs {bad[0]}{more}")


class Dataset:
    """An nkbench dataset on disk.

    Args:
        path: Dataset directory (with ``meta/info.json``).
    """

    def __init__(self, path: str | Path) -> None:
        self.root = Path(path)
        for rel in ("meta/info.json", "episodes.parquet"):  # a symlink to another dataset's
            problem = confinement_problem(self.root, rel)
            if problem is not None:
                raise DatasetError(f"{self.root}: {problem}")
        self.info = read_info(self.root)
        ep_path = self.root / "episodes.parquet"
        try:
            self._episodes = pq.read_table(ep_path)
        except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
            raise DatasetError(f"{ep_path}: unreadable ({e})") from None
        _check_damage(ep_path, self._episodes)
        _check_columns(ep_path, self._episodes, "episodes", self._sizes())
        self._meta = self._episodes.drop_columns(["reference_path"]).to_pandas()
        self._check_episode_table(ep_path)
        self._steps_cache: dict[str, pa.Table] = {}

    def _check_episode_table(self, ep_path: Path) -> None:
        # What the step lookups below rely on; validate checks the rest of the contract.
        m = self._meta
        idx = m["episode_index"].to_numpy()
        if not np.array_equal(idx, np.arange(len(m))):
            raise DatasetError(f"{ep_path}: episode_index is not 0..N-1 in order (duplicates?)")
        bad = m.index[(m["n_steps"] < 1) | (m["row_group"] < 0)]
        if len(bad):
            i = int(bad[0])
            raise DatasetError(
                f"{ep_path}: episode {i}: n_steps {int(m.at[i, 'n_steps'])} / row_group "
                f"{int(m.at[i, 'row_group'])} (need n_steps >= 1 and row_group >= 0)"
            )

    def _sizes(self) -> dict[str, int]:
        sizes = {"K": self.k}
        if self.info.get("views"):
            sizes |= {"V": len(self.view_names), "D": self.feature_dim}
        return sizes

    # -- metadata
    @property
    def fingerprint(self) -> str:
        return str(self.info.get("fingerprint", ""))

    @property
    def splits(self) -> list[str]:
        return sorted(self.info.get("splits", {}))

    @property
    def k(self) -> int:
        return int(self.info["lookahead"]["k"])

    @property
    def fly(self) -> int:
        return int(self.info["lookahead"]["fly"])

    @property
    def view_names(self) -> list[str]:
        v = self.info.get("views")
        return list(v["names"]) if v else []

    @property
    def feature_dim(self) -> int:
        v = self.info.get("views")
        return int(v["feature_dim"]) if v else 0

    @property
    def has_scenes(self) -> bool:
        return bool(self.info.get("scenes")) and (self.root / "scenes").is_dir()

    def scene_dir(self, scene_id: str) -> Path:
        """Directory of one scene's files."""
        problem = component_problem(scene_id)
        if problem is None:
            problem = confinement_problem(self.root, f"scenes/{scene_id}")
        if problem is not None:
            raise DatasetError(f"{self.root}: scene_id {problem}")
        d = self.root / "scenes" / scene_id
        if not d.is_dir():
            raise DatasetError(f"{self.root}: scene {scene_id!r} is missing from scenes/")
        return d

    def image_file(self, ref: str) -> Path:
        """The file an ``image_refs`` entry names, refused unless it is inside the dataset.

        Raises:
            DatasetError: ``ref`` is empty, a reference into the source log (not a file of
                the dataset), not a path under ``images/``, leads outside the dataset or is
                missing.
        """
        if not ref or "#" in ref:
            raise DatasetError(
                f"{self.root}: image_refs {repr(ref)[:120]} names no file of the dataset"
                + (" (a reference into the source log)" if ref else "")
            )
        problem = image_ref_problem(ref, self.root)
        if problem is not None:
            raise DatasetError(f"{self.root}: image_refs {problem}")
        return self.root / ref

    def episodes(self, split: str | None = None, difficulty: str | None = None) -> pd.DataFrame:
        """The episodes table (without reference paths), optionally filtered."""
        df = self._meta
        if split is not None:
            if split not in self.splits:
                raise DatasetError(
                    f"{self.root}: no split {split!r}; available: {', '.join(self.splits)}"
                )
            df = df[df["split"] == split]
        if difficulty is not None:
            df = df[df["difficulty"] == difficulty]
        return df.reset_index(drop=True)

    def __len__(self) -> int:
        return len(self._meta)

    def reference_path(self, episode_index: int) -> np.ndarray:
        """Dense reference path (N, 3) of one episode."""
        cell = self._episodes.column("reference_path")[int(episode_index)]
        return fixed_list_to_numpy(cell.values, 3)

    def reference_paths(self, episode_indices: Sequence[int]) -> list[np.ndarray]:
        col = self._episodes.column("reference_path").combine_chunks()
        return [fixed_list_to_numpy(col[int(i)].values, 3) for i in episode_indices]

    # -- steps
    def _steps_file(self, rel: str) -> pa.Table:
        if rel not in self._steps_cache:
            p = dataset_file(self.root, rel, "episodes.parquet: steps_file")
            try:
                t = pq.read_table(p)
            except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
                raise DatasetError(f"{p}: unreadable ({e})") from None
            _check_damage(p, t)
            _check_columns(p, t, "steps", self._sizes())
            _check_image_refs(p, t)
            self._steps_cache[rel] = t
        return self._steps_cache[rel]

    def _episode_rows(self, indices: Sequence[int]) -> list[pa.Table]:
        meta = self._meta.set_index("episode_index", drop=False)
        out = []
        by_file: dict[str, list[int]] = {}
        for i in indices:
            by_file.setdefault(meta.at[int(i), "steps_file"], []).append(int(i))
        tables: dict[int, pa.Table] = {}
        for rel, idxs in by_file.items():
            t = self._steps_file(rel)
            # Row offsets of each row group follow from the episodes' n_steps in file order.
            in_file = self._meta[self._meta["steps_file"] == rel].sort_values("row_group")
            starts = dict(
                zip(
                    in_file["episode_index"].to_numpy(),
                    np.concatenate([[0], np.cumsum(in_file["n_steps"].to_numpy())[:-1]]),
                    strict=True,
                )
            )
            for i in idxs:
                start, n = int(starts[i]), int(meta.at[i, "n_steps"])
                if start + n > t.num_rows:
                    raise DatasetError(
                        f"{self.root / rel}: episode {i} needs rows {start}..{start + n - 1}, "
                        f"the file has {t.num_rows} (n_steps in episodes.parquet disagree)"
                    )
                tables[i] = t.slice(start, n)
        for i in indices:
            out.append(tables[int(i)])
        return out

    def check_steps(self, episode_indices: Sequence[int]) -> None:
        """Read the step files of these episodes and check their columns and row ranges, so
        a caller fails before writing anything (the tables stay cached for loading).

        Raises:
            DatasetError: a file is unreadable, lacks a required column, or is shorter than
                the episodes table says.
        """
        self._episode_rows(episode_indices)

    def _to_episode(self, meta: dict[str, Any], t: pa.Table, ref: np.ndarray) -> Episode:
        k = self.k
        names = t.column_names
        feats = None
        if "features" in names and t.column("features").null_count < len(t):
            v, d = len(self.view_names), self.feature_dim
            feats = fixed_list_to_numpy(t.column("features"), v * d).reshape(-1, v, d)
            feats = feats.astype(np.float32, copy=False)
        vel = None
        if "velocity" in names and t.column("velocity").null_count < len(t):
            vel = fixed_list_to_numpy(t.column("velocity"), 3)
        meta = dict(meta)
        meta["reference_path"] = ref
        return Episode(
            meta=meta,
            timestamps=t.column("timestamp").to_numpy(),
            positions=fixed_list_to_numpy(t.column("position"), 3),
            orientations=fixed_list_to_numpy(t.column("orientation"), 4),
            waypoints=fixed_list_to_numpy(t.column("waypoint"), 3),
            lookahead=fixed_list_to_numpy(t.column("lookahead"), 3 * k).reshape(-1, k, 3),
            stop=t.column("stop").to_numpy(zero_copy_only=False),
            features=feats,
            velocities=vel,
            hints=t.column("hint").to_pylist() if "hint" in names else None,
            image_refs=t.column("image_refs").to_pylist() if "image_refs" in names else None,
        )

    def load_episodes(self, episode_indices: Sequence[int]) -> list[Episode]:
        """Episodes by index, in the order given."""
        meta = self._meta.set_index("episode_index", drop=False)
        rows = self._episode_rows(episode_indices)
        refs = self.reference_paths(episode_indices)
        return [
            self._to_episode(meta.loc[int(i)].to_dict(), t, r)
            for i, t, r in zip(episode_indices, rows, refs, strict=True)
        ]

    def iter_episodes(
        self, split: str | None = None, difficulty: str | None = None, chunk: int = 256
    ) -> Iterator[Episode]:
        """Iterate episodes (optionally filtered), loading ``chunk`` at a time."""
        idx = self.episodes(split, difficulty)["episode_index"].tolist()
        for i in range(0, len(idx), chunk):
            yield from self.load_episodes(idx[i : i + chunk])

    def load_batch(self, episode_indices: Sequence[int]) -> EpisodeBatch:
        """Many episodes as padded (B, T, ...) arrays, ready for batched models and replay."""
        eps = self.load_episodes(episode_indices)
        return batch_episodes(eps, self.k)


def batch_episodes(eps: list[Episode], k: int) -> EpisodeBatch:
    """Pad a list of episodes into an :class:`EpisodeBatch`."""
    b = len(eps)
    if b == 0:
        raise DatasetError("cannot batch zero episodes")
    lengths = np.array([e.n_steps for e in eps], dtype=np.int64)
    t = int(lengths.max())
    mask = np.arange(t)[None, :] < lengths[:, None]

    def pad(get, shape, dtype, fill=0.0):
        out = np.full((b, t, *shape), fill, dtype=dtype)
        for i, e in enumerate(eps):
            out[i, : e.n_steps] = get(e)
        return out

    feats = None
    if all(e.features is not None for e in eps):
        v, d = eps[0].features.shape[1:]
        feats = pad(lambda e: e.features, (v, d), np.float32)
    hints = np.full((b, t), -1, dtype=np.int64)
    for i, e in enumerate(eps):
        if e.hints is not None:
            hints[i, : e.n_steps] = [HINT_INDEX.get(h, -1) if h else -1 for h in e.hints]
    # Pad orientation with identity so padded steps stay valid rotations.
    orient = pad(lambda e: e.orientations, (4,), np.float64)
    orient[~mask] = (1.0, 0.0, 0.0, 0.0)
    return EpisodeBatch(
        episode_index=np.array([e.episode_index for e in eps], dtype=np.int64),
        lengths=lengths,
        mask=mask,
        positions=pad(lambda e: e.positions, (3,), np.float64),
        yaw=pad(lambda e: e.yaw, (), np.float64),
        orientations=orient,
        waypoints=pad(lambda e: e.waypoints, (3,), np.float32),
        lookahead=pad(lambda e: e.lookahead, (k, 3), np.float32),
        stop=pad(lambda e: e.stop, (), bool, False),
        hints=hints,
        features=feats,
        instructions=[str(e.meta.get("instruction", "")) for e in eps],
        meta=pd.DataFrame(
            [{k2: v2 for k2, v2 in e.meta.items() if k2 != "reference_path"} for e in eps]
        ),
        reference_paths=[e.reference_path for e in eps],
    )
