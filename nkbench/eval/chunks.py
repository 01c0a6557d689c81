"""The chunk store of a run directory: ``RUN/.partial/``, resume, and the final files.

Layout while running: ``RUN/.partial/`` holds ``identity.json`` (the settings that decide the
content) and one ``episodes-NNNNN.parquet`` / ``steps-NNNNN.parquet`` pair per committed
chunk (each written to a temp sibling, then renamed). When every chunk is there the chunks
are concatenated into ``RUN/episodes.parquet`` and ``RUN/steps.parquet``, ``run.json`` is
written last, and ``.partial/`` is removed. ``resume`` skips the committed chunks.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from nkbench.atomic import write_parquet, write_text
from nkbench.dataset.arrow_damage import table_problem
from nkbench.errors import EvalError
from nkbench.eval.config import EvalConfig
from nkbench.eval.plan import Plan
from nkbench.eval.provenance import run_json

PARTIAL = ".partial"


def chunk_paths(partial: Path, index: int) -> tuple[Path, Path]:
    """(episodes, steps) files of chunk ``index``."""
    return partial / f"episodes-{index:05d}.parquet", partial / f"steps-{index:05d}.parquet"


def write_chunk(table: pa.Table, path: Path) -> None:
    """Write one chunk table (scratch for --resume)."""
    # Chunk files are scratch for --resume: written plain (no compression, no dictionaries,
    # which cost more time than they save space on float columns).
    # Arrow's own list field names, so a chunk read back equals the table written
    # (the final files must not depend on which chunks a --resume read back).
    write_parquet(
        table, path, compression="none", use_dictionary=False, use_compliant_nested_type=False
    )


def _write_final(table: pa.Table, path: Path, **kw: Any) -> None:
    # Dictionary encoding only where it pays: the string columns (hints, ids, labels).
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    write_parquet(table, path, compression="zstd", use_dictionary=strings, **kw)


# run.json fields that decide a run's content (what a finished run is compared on by --resume).
_CONTENT_KEYS = (
    "model",
    "split",
    "level",
    "mode",
    "localization",
    "stop_policy",
    "seed",
    "sim",
    "metrics_version",
    "settings",
    "shard",
    "episodes",
)


def _corrupt(out: Path, what: str) -> EvalError:
    return EvalError(
        f"{out}: resume state is corrupt ({what}); overwrite=True (on the command line, --overwrite) starts the run again"
    )


def _read_json(path: Path, out: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _corrupt(out, f"{path.name} is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _corrupt(out, f"{path.name} is unreadable: {e}") from None


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def check_finished(out: Path, wanted: dict[str, Any]) -> None:
    """Refuse ``--resume`` of a finished run whose recorded settings differ from ``wanted``."""
    prev = _read_json(out / "run.json", out)
    if not isinstance(prev, dict):
        raise _corrupt(out, "run.json is not a JSON object")
    diff = []
    for key in _CONTENT_KEYS:
        diff += _differences(prev.get(key), wanted.get(key), f"{key}.")
    prev_fp = (
        (prev.get("dataset") or {}).get("fingerprint")
        if isinstance(prev.get("dataset"), dict)
        else None
    )
    if prev_fp != wanted["dataset"]["fingerprint"]:
        diff.append("dataset.fingerprint")
    diff = [d.replace("settings.", "") if d.startswith("settings.") else d for d in diff]
    if diff:
        shown = ", ".join(diff[:6]) + (f" (+{len(diff) - 6} more)" if len(diff) > 6 else "")
        raise EvalError(
            f"{out}: resuming (--resume) a finished run made with other settings ({shown}); use the "
            "original ones, another out (--out), or overwrite=True (--overwrite)"
        )


def check_chunks(out: Path, partial: Path, n_chunks: int) -> None:
    """Every committed chunk pair must be readable parquet, or the resume state is corrupt."""
    for i in range(n_chunks):
        for path in chunk_paths(partial, i):
            if not path.is_file():
                continue
            try:
                pq.read_metadata(path)
            except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
                first = str(e).splitlines()[0] if str(e) else type(e).__name__
                raise _corrupt(out, f"chunk file {path.name} is unreadable: {first}") from None


def prepare_out(
    cfg: EvalConfig, identity: dict[str, Any], finished: dict[str, Any] | None = None
) -> tuple[Path, bool]:
    """Create or reuse RUN/.partial; returns (partial dir, already complete).

    ``finished`` is the run.json this run would write; ``--resume`` of a finished run
    compares it with the recorded one and refuses a difference.
    """
    out = cfg.out
    partial = out / PARTIAL
    if out.exists() and not out.is_dir():
        raise EvalError(f"{out}: exists and is not a directory")
    if out.exists() and cfg.resume:
        if (out / "run.json").is_file() and not partial.exists():
            prev = _read_json(out / "run.json", out)
            if not isinstance(prev, dict):
                raise _corrupt(out, "run.json is not a JSON object")
            if prev.get("complete") is True:
                if finished is not None:
                    check_finished(out, finished)
                return partial, True
        if partial.is_dir():
            prev_id = _read_json(partial / "identity.json", out)
            if not isinstance(prev_id, dict):
                raise _corrupt(out, "identity.json is not a JSON object")
            if prev_id != identity:
                diff = sorted(k for k in identity if identity.get(k) != prev_id.get(k))
                raise EvalError(
                    f"{out}: resuming (--resume) with different settings ({', '.join(diff)}); "
                    "use the original ones or overwrite=True (--overwrite)"
                )
            return partial, False
    if out.exists() and any(out.iterdir()):
        if not cfg.overwrite:
            hint = (
                "resume=True (--resume) finishes it"
                if partial.is_dir()
                else "overwrite=True (--overwrite) replaces it"
            )
            raise EvalError(f"{out}: already holds a run ({hint})")
        shutil.rmtree(out)
    partial.mkdir(parents=True, exist_ok=True)
    write_text(partial / "identity.json", json.dumps(identity, indent=1, sort_keys=True) + "\n")
    return partial, False


def finalize(
    cfg: EvalConfig,
    plan: Plan,
    partial: Path,
    fresh: dict[int, tuple[pa.Table, pa.Table]] | None = None,
) -> tuple[pa.Table, pa.Table, dict[str, Any]]:
    """Concatenate the chunks into the final files and write run.json last.

    Returns the final episodes and steps tables and the run.json record.
    """
    out = cfg.out
    n = len(plan.chunks)
    fresh = fresh or {}
    # Chunks of this call are still in memory; only earlier ones (--resume) are read back.
    eps, steps = [], []
    for i in range(n):
        if i in fresh:
            e, s = fresh[i]
        else:
            ep_path, st_path = chunk_paths(partial, i)
            try:
                e, s = pq.read_table(ep_path), pq.read_table(st_path)
            except (OSError, pa.ArrowException, UnicodeDecodeError) as err:
                first = str(err).splitlines()[0] if str(err) else type(err).__name__
                raise _corrupt(out, f"chunk {i} is unreadable: {first}") from None
            damage = table_problem(e) or table_problem(s)
            if damage is not None:
                raise _corrupt(out, f"chunk {i}: {damage}")
        eps.append(e)
        steps.append(s)
    try:
        ep_t = pa.concat_tables(eps)
        st_t = pa.concat_tables(steps, promote_options="permissive")
    except (pa.ArrowInvalid, TypeError) as e:
        raise EvalError(f"{partial}: committed chunks do not fit together ({e})") from None
    ep_t = ep_t.combine_chunks()
    st_t = st_t.combine_chunks()
    # Row groups of a fixed size, independent of how the chunks were split.
    _write_final(ep_t, out / "episodes.parquet")
    _write_final(st_t, out / "steps.parquet", row_group_size=65536)
    run = run_json(cfg, plan, complete=True)
    write_text(out / "run.json", json.dumps(run, indent=2, sort_keys=False) + "\n")
    shutil.rmtree(partial, ignore_errors=True)
    return ep_t, st_t, run
