"""Mutation fuzzing of every ``nkbench convert`` reader over the sample logs in examples/logs.

    python benchmarks/fuzz.py --mutants 20000            # the long run (niced, ~1 h on 2 cores)
    python benchmarks/fuzz.py --mutants 200 --format ulog --seed 3

Each mutant is one sample log (or TravelUAV episode folder) changed by a seeded mutator:
byte flips, interesting integers and floats (1e9, 1e300, NaN, 2^40 ...) written over bytes,
cuts, duplicated or dropped spans; for text formats numbers replaced or lines dropped and
repeated; for JSON values replaced, keys deleted, types changed. Each mutant is converted in a
forked child under a memory limit (``RLIMIT_AS``) and a wall-clock timeout, with random
options (``--resample``, ``--salvage``, ``--keep-going``, a valid file beside the bad one).
Outcomes:

- ``converted``: exit 0 and the dataset validates;
- ``clean_error``: one nkbench error line, nothing left behind;
- ``crash``: any other exception (a traceback);
- ``hang``: over the timeout; ``memory``: MemoryError or killed at the memory limit;
- ``partial``: an invalid dataset written, output left behind after an error, or (with
  ``--keep-going``) the valid file beside the bad one lost;
- ``noisy``: anything printed to stdout/stderr or warned besides nkbench's own result.

Counts and the first examples of each bad outcome are printed and, with ``--results``,
written as a markdown section (benchmarks/FUZZ.md).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import random
import resource
import select
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
EXAMPLES = ROOT / "examples" / "logs"
# The synthetic benchmark's sample logs, kept apart from logs/ (another view layout); sorted
# where they used to lie (logs/synth), so the corpus and its order are as before.
SYNTH_LOGS = ROOT / "examples" / "synth_logs"
BAD = ("crash", "hang", "memory", "partial", "noisy")
# "ok": a surface other than convert exited 0; "unchecked": eval exited 0 on a dataset that
# validate refuses (counted, not a harness failure: the dataset checks of eval are their own).
OUTCOMES = ("converted", "ok", "clean_error", "unchecked", *BAD)

INTERESTING_INTS = [0, 1, -1, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 2**31 - 1, 2**32 - 1, 2**40]
INTERESTING_FLOATS = [
    0.0,
    -0.0,
    1e9,
    -1e9,
    1e12,
    1e300,
    -1e300,
    float("nan"),
    float("inf"),
    float("-inf"),
    5e-324,
    1.7e308,
]
INTERESTING_TEXT = [
    "1e9",
    "-1e9",
    "1e12",
    "1e300",
    "nan",
    "inf",
    "-inf",
    "0",
    "-0",
    "99999999999999999999",
    "1e-300",
    "x",
    "",
]


# -- the corpus ---------------------------------------------------------------------------


@dataclass
class Seed:
    """One sample input: a file or a TravelUAV episode folder, and its format."""

    path: Path
    format: str
    extra: list[Path] = field(default_factory=list)  # companion files copied beside it

    @property
    def name(self) -> str:
        for root, prefix in ((EXAMPLES, ""), (SYNTH_LOGS, "synth/")):
            if self.path.is_relative_to(root):
                return prefix + self.path.relative_to(root).as_posix()
        return self.path.name


def corpus(formats: set[str] | None = None) -> list[Seed]:
    """The sample logs of every format in examples/logs and examples/synth_logs (each format's
    files, sorted)."""
    from nkbench.convert.source_files import detect_format
    from nkbench.convert.sources.traveluav_folder import is_episode_dir

    seeds: list[Seed] = []

    def where(p: Path) -> str:
        return str(p).replace(str(SYNTH_LOGS), str(EXAMPLES / "synth"), 1)

    for p in sorted([*EXAMPLES.rglob("*"), *SYNTH_LOGS.rglob("*")], key=where):
        if p.is_dir():
            if is_episode_dir(p):
                seeds.append(Seed(p, "traveluav"))
            continue
        if p.name.endswith("_times.txt"):
            continue
        if any(is_episode_dir(a) for a in p.parents):
            continue
        fmt = detect_format(p)
        if fmt is None:
            continue
        extra = [p.with_name(f"{p.stem}_times.txt")] if fmt == "kitti" else []
        seeds.append(Seed(p, fmt, [e for e in extra if e.is_file()]))
    if formats:
        seeds = [s for s in seeds if s.format in formats]
    return seeds


# -- the mutator --------------------------------------------------------------------------


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    """One to four random byte-level mutations."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        if not b:
            b = bytearray(rng.randbytes(rng.randint(1, 64)))
            continue
        op = rng.random()
        i = rng.randrange(len(b))
        if op < 0.25:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.35:
            b[i] = rng.randrange(256)
        elif op < 0.55:
            v = rng.choice(INTERESTING_INTS)
            fmt = rng.choice(["<B", "<H", "<I", "<Q", "<i", "<q"])
            try:
                raw = struct.pack(fmt, v)
            except struct.error:
                raw = struct.pack("<Q", v & (2**64 - 1))
            b[i : i + len(raw)] = raw
        elif op < 0.75:
            v = rng.choice(INTERESTING_FLOATS)
            raw = (
                struct.pack(rng.choice(["<d", "<f"]), v)
                if abs(v) < 3e38 or v != v
                else (struct.pack("<d", v))
            )
            j = i - i % len(raw)
            b[j : j + len(raw)] = raw
        elif op < 0.85:
            del b[i:]  # cut
        elif op < 0.92:
            n = rng.randint(1, min(256, len(b) - i))
            del b[i : i + n]
        else:
            n = rng.randint(1, min(256, len(b) - i))
            b[i:i] = b[i : i + n]
    return bytes(b)


def mutate_mcap(data: bytes, rng: random.Random) -> bytes:
    """Record-aware MCAP mutations: lying fields in one record, or a cut inside a chunk."""
    import io

    from nkbench.convert.sources.mcap.records import McapDamage, ReadReport, iter_records

    records = []
    try:
        for op, body, off in iter_records(
            io.BytesIO(data), len(data), ReadReport(), check_crc=False
        ):
            records.append((op, off, len(body)))
    except McapDamage:
        pass
    if not records or rng.random() < 0.4:
        return mutate_bytes(data, rng)
    b = bytearray(data)
    op, off, n = rng.choice(records)
    if rng.random() < 0.25 and n > 16:  # a cut inside this record (a chunk, often)
        return bytes(b[: off + 9 + rng.randrange(n)])
    for _ in range(rng.randint(1, 3)):
        if n < 8:
            break
        at = off + 9 + 8 * rng.randrange(max(n // 8, 1))
        v = rng.choice(INTERESTING_INTS + [2**63 - 1, 10**8, 2**40])
        b[at : at + 8] = struct.pack("<Q", v & (2**64 - 1))[: max(0, min(8, len(b) - at))]
    return bytes(b)


def mutate_text(data: bytes, rng: random.Random) -> bytes:
    """Line- and token-level mutations of a text trajectory (falls back to bytes)."""
    try:
        lines = data.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        return mutate_bytes(data, rng)
    if not lines or rng.random() < 0.15:
        return mutate_bytes(data, rng)
    for _ in range(rng.randint(1, 3)):
        op = rng.random()
        i = rng.randrange(len(lines))
        if op < 0.55:
            sep = "," if "," in lines[i] else " "
            toks = lines[i].split(sep)
            if toks:
                toks[rng.randrange(len(toks))] = rng.choice(INTERESTING_TEXT)
            lines[i] = sep.join(toks)
        elif op < 0.7:
            del lines[i]
            if not lines:
                break
        elif op < 0.8:
            lines.insert(i, lines[i])
        elif op < 0.9:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        else:
            lines[i] = lines[i][: rng.randrange(len(lines[i]) + 1)]
    return ("\n".join(lines) + "\n").encode()


def _json_paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _json_paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:16]):
            yield from _json_paths(v, (*prefix, i))


JSON_VALUES = [
    None,
    True,
    0,
    -1,
    1e9,
    1e300,
    -1e300,
    2**70,
    "x",
    "../../x",
    "\udcff",
    [],
    {},
    [1, 2],
    [1e300, 0, 0],
    {"names": 3},
]


def mutate_json(data: bytes, rng: random.Random) -> bytes:
    """Replace, delete or retype a value of a JSON document (or mutate its bytes)."""
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return mutate_bytes(data, rng)
    if rng.random() < 0.2:
        return mutate_bytes(data, rng)
    for _ in range(rng.randint(1, 2)):
        paths = list(_json_paths(obj))
        path = rng.choice(paths)
        if not path:
            obj = copy.deepcopy(rng.choice(JSON_VALUES))
            continue
        parent = obj
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        if isinstance(parent, dict) and rng.random() < 0.25:
            del parent[key]
        else:
            v = copy.deepcopy(rng.choice(JSON_VALUES))  # never one object in two places
            if (
                isinstance(v, float)
                and isinstance(parent[key], (int, float))
                and rng.random() < 0.5
            ):
                v = parent[key] * v if parent[key] else v
            parent[key] = v
    text = json.dumps(obj, allow_nan=True, ensure_ascii=False)
    return text.encode("utf-8", "surrogateescape")


def make_mutant(seed: Seed, rng: random.Random, dest: Path) -> Path:
    """Write one mutant of ``seed`` under ``dest`` and return the path to convert."""
    if seed.format == "traveluav":
        target = dest / seed.path.parent.name / seed.path.name
        shutil.copytree(seed.path, target)
        files = sorted(p for p in target.rglob("*.json"))
        for p in rng.sample(files, k=min(len(files), rng.choice([1, 1, 1, 2, 3]))):
            p.write_bytes(mutate_json(p.read_bytes(), rng))
        if rng.random() < 0.05 and files:
            rng.choice(files).unlink()
        return target
    target = dest / seed.path.name
    data = seed.path.read_bytes()
    if seed.format in ("tum", "euroc", "kitti"):
        new = mutate_text(data, rng)
    elif seed.format == "mcap":
        new = mutate_mcap(data, rng)
    else:
        new = mutate_bytes(data, rng)
    target.write_bytes(new)
    for e in seed.extra:
        extra = dest / e.name
        raw = e.read_bytes()
        extra.write_bytes(mutate_text(raw, rng) if rng.random() < 0.3 else raw)
    return target


# -- one run, in a forked child -----------------------------------------------------------


def _options(rng: random.Random) -> dict:
    return {
        "resample": rng.choice(["none", "none", "time:0.5", "distance:2", "distance:0.1"]),
        "salvage": rng.random() < 0.35,
        "keep_going": rng.random() < 0.2,
    }


def _left_behind(work: Path, out_name: str) -> list[str]:
    return sorted(p.name for p in work.iterdir() if p.name.startswith((out_name, f".{out_name}")))


def _where(exc: BaseException) -> str:
    """Where a crash was raised, and the last nkbench frame on the way when that is elsewhere
    (a library's frame alone, ``pyarrow.lib.frombytes``, does not say which reader to fix)."""
    frames = traceback.extract_tb(exc.__traceback__)
    last = frames[-1]
    at = f"{Path(last.filename).name}:{last.lineno} {last.name}"
    ours = [f for f in frames if f"{os.sep}nkbench{os.sep}" in f.filename]
    if ours and ours[-1] is not last:
        f = ours[-1]
        at += f" (from {Path(f.filename).parent.name}/{Path(f.filename).name}:{f.lineno} {f.name})"
    return at


def run_one(src: Path, work: Path, opts: dict, good: Path | None) -> dict:
    """Convert ``src`` (and ``good`` with --keep-going) into ``work/ds``; classify the result."""
    import contextlib
    import io
    import warnings

    from nkbench.convert import convert_logs
    from nkbench.dataset.validate import validate
    from nkbench.errors import NkbenchError

    out = work / "ds"
    sources = [src] + ([good] if good is not None else [])
    buf_out, buf_err = io.StringIO(), io.StringIO()
    res: dict = {}
    with (
        warnings.catch_warnings(record=True) as caught,
        contextlib.redirect_stdout(buf_out),
        contextlib.redirect_stderr(buf_err),
    ):
        # The interpreter's default filters: what a user of the CLI would see.
        try:
            result = convert_logs(sources, out, **opts)
            res = {"outcome": "converted"}
        except NkbenchError as e:
            res = {"outcome": "clean_error", "message": str(e)}
        except MemoryError:
            res = {"outcome": "memory", "message": "MemoryError"}
        except Exception as e:  # the thing a fuzzer is for
            res = {
                "outcome": "crash",
                "message": f"{type(e).__name__}: {str(e)[:200]}",
                "where": _where(e),
            }
    noise = buf_out.getvalue() + buf_err.getvalue()
    noise += "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)
    if res["outcome"] == "converted":
        rep = validate(out)
        if not rep.ok:
            res = {"outcome": "partial", "message": f"invalid dataset: {rep.problems[0]}"}
        elif good is not None and opts.get("keep_going"):
            good_rows = [f for f in result.files if f.source == good.name]
            if not good_rows or good_rows[0].status != "ok":
                res = {"outcome": "partial", "message": "the valid file beside it was lost"}
    elif res["outcome"] in ("clean_error", "crash", "memory"):
        left = _left_behind(work, "ds")
        if left and res["outcome"] == "clean_error":
            res = {"outcome": "partial", "message": f"left behind after an error: {left}"}
        elif res["outcome"] == "clean_error" and "\n" in res["message"].strip():
            res = {"outcome": "noisy", "message": "error message spans several lines"}
    if res["outcome"] in ("converted", "clean_error") and noise.strip():
        res = {"outcome": "noisy", "message": noise.strip().splitlines()[0][:200]}
    return res


def _child(src, work, opts, good, mem_bytes, fd) -> None:
    try:
        if mem_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        res = run_one(src, work, opts, good)
    except MemoryError:
        res = {"outcome": "memory", "message": "MemoryError"}
    except BaseException as e:  # noqa: BLE001 - report whatever escaped
        res = {"outcome": "crash", "message": f"{type(e).__name__}: {str(e)[:200]}"}
    try:
        os.write(fd, json.dumps(res).encode()[:60000])
    finally:
        os._exit(0)


def _vm_size() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    return 0


def run_forked(
    src, work, opts, good, timeout_s: float, mem_extra: int, surface: str = "convert", bases=None
) -> dict:
    """``run_one`` (or ``run_surface``) in a forked child with an address-space limit and a
    wall-clock timeout."""
    mem = _vm_size() + mem_extra if mem_extra else 0
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        if surface == "convert":
            _child(src, work, opts, good, mem, w)
        _surface_child(surface, src, work, opts, bases, mem, w)
    os.close(w)
    deadline = time.monotonic() + timeout_s
    chunks = []
    timed_out = False
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            timed_out = True
            break
        ready, _, _ = select.select([r], [], [], left)
        if not ready:
            continue
        data = os.read(r, 65536)
        if not data:
            break
        chunks.append(data)
    if timed_out:
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    os.close(r)
    if timed_out:
        return {"outcome": "hang", "message": f"over {timeout_s:g} s"}
    if not chunks:
        sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
        # A child killed at its memory limit (SIGKILL/SIGSEGV/SIGABRT from a failed malloc).
        return {"outcome": "memory", "message": f"child died (signal {sig})"}
    return json.loads(b"".join(chunks))


# -- the other surfaces: inspect, validate, info, eval, report, reproduce plans ---------------
#
# Each runs its real CLI command in-process (typer's runner) in a forked child, so what is
# judged is what a user sees: exit 0, or one `error:` line on stderr and nothing left behind.

SURFACES = ("convert", "inspect", "validate", "info", "eval", "report", "plan")
# How many of each surface one cycle of a campaign over several surfaces runs: the cheap
# surfaces (a parse, a check) more often than eval and report (a model, a sim, figures off).
SURFACE_WEIGHTS = {
    "convert": 3,
    "inspect": 3,
    "validate": 3,
    "info": 2,
    "eval": 2,
    "report": 2,
    "plan": 3,
}
EVAL_SPLIT = "test_seen"


@dataclass
class Bases:
    """The valid inputs the surfaces mutate: a dataset with a scene, two runs, plan files."""

    dataset: Path
    runs: list[Path]
    plans: list[Path]
    eval_modes: tuple[str, ...] = ("closed-loop", "teacher-forced")


def make_bases(root: Path, closed_loop: bool = True) -> Bases:
    """Build the base dataset and runs under ``root`` (once per campaign, in the parent).

    Evaluating once here also compiles the sim's and renderer's numba loops before forking,
    so each child starts warm. Without ``closed_loop`` every eval is teacher-forced (no sim to
    compile: the in-suite budget).
    """
    sys.path.insert(0, str(ROOT))
    from nkbench.eval import EvalConfig
    from nkbench.eval.run import evaluate
    from tests.fixtures.scene_datasets import make_scene_dataset

    ds = make_scene_dataset(root / "dataset", n_episodes=4)
    runs = []
    modes = ("closed-loop", "teacher-forced") if closed_loop else ("teacher-forced",)
    for model, mode in (("fixed", modes[0]), ("random", modes[-1])):
        out = root / f"run-{model}-{mode}"
        evaluate(EvalConfig(model=model, data=ds, split=EVAL_SPLIT, out=out, mode=mode))
        runs.append(out)
    plans = sorted((ROOT / "examples" / "plans").glob("*.toml"))
    bases = Bases(ds, runs, plans, modes)
    # Each surface once on its valid input: the modules the commands import on first use are
    # then loaded before forking, not once per child.
    for surface, src, opts in (
        ("validate", ds, {}),
        ("info", ds, {}),
        ("eval", ds, {"model": "fixed", "mode": modes[0]}),
        ("report", runs[0], {"runs": runs}),
        ("plan", plans[0], {}),
    ):
        work = root / f"warm-{surface}"
        work.mkdir()
        res = run_surface(surface, src, work, opts, bases)
        if res["outcome"] != "ok":
            raise SystemExit(f"the valid input of {surface} fails: {res}")
    return bases


def _interesting_like(value, rng: random.Random):
    """A hostile value of the same kind as ``value`` where one exists (else any)."""
    if isinstance(value, bool) or value is None:
        return rng.choice([None, not value, 0, 1, "x"])
    if isinstance(value, int):
        return rng.choice([*INTERESTING_INTS, -(2**31), 10**9, 2**62, -5, value + 1, value * 1000])
    if isinstance(value, float):
        return rng.choice([*INTERESTING_FLOATS, -value, value * 1e6])
    if isinstance(value, str):
        return rng.choice(
            ["", "x", "../../etc/passwd", "/etc/passwd", value * 3, "é" * 40, "a|b\nc", "=1+1"]
        )
    if isinstance(value, list):
        if value and rng.random() < 0.6:
            out = list(value)
            i = rng.randrange(len(out))
            out[i] = _interesting_like(out[i], rng)
            return out
        return rng.choice([[], value[: len(value) // 2], value + value])
    return rng.choice([None, 0, "x"])


def mutate_table(path: Path, rng: random.Random) -> None:
    """Rewrite one parquet file with a schema or value edit (a column, a cell, rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    if t.num_columns == 0:
        path.write_bytes(mutate_bytes(path.read_bytes(), rng))
        return
    for _ in range(rng.randint(1, 2)):
        op = rng.random()
        name = rng.choice(t.column_names)
        i = t.column_names.index(name)
        n = t.num_rows
        if op < 0.12:
            t = t.drop_columns([name])
        elif op < 0.18:
            t = t.rename_columns([f"{c}_x" if c == name else c for c in t.column_names])
        elif op < 0.28 and n:
            idx = sorted(rng.sample(range(n), k=rng.randint(1, n)))
            t = t.take(pa.array(idx))  # rows dropped
        elif op < 0.34 and n:
            j = rng.randrange(n)
            t = pa.concat_tables([t, t.slice(j, 1)])  # a row duplicated
        elif op < 0.40 and n:
            t = t.take(pa.array(list(range(n))[::-1]))  # rows reversed
        elif op < 0.48:
            typ = t.schema.field(i).type
            new = {
                "float64": pa.float32(),
                "float32": pa.float64(),
                "int64": pa.int32(),
                "int32": pa.int64(),
            }.get(str(typ), pa.string())
            try:
                t = t.set_column(i, name, t.column(i).cast(new, safe=False))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                t = t.set_column(i, name, pa.array([str(v) for v in t.column(i).to_pylist()]))
        elif n:  # one or a few cells
            values = t.column(i).to_pylist()
            for _ in range(rng.randint(1, 3)):
                j = rng.randrange(n)
                values[j] = _interesting_like(values[j], rng)
            try:
                col = pa.array(values, type=t.schema.field(i).type)
            except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, TypeError, ValueError):
                try:
                    col = pa.array(values)
                except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, TypeError):
                    continue
            t = t.set_column(i, name, col)
    pq.write_table(t, path, row_group_size=rng.choice([None, None, 1, 3]))


def _mutate_file(p: Path, rng: random.Random) -> None:
    if p.suffix == ".parquet":
        if rng.random() < 0.2:
            p.write_bytes(mutate_bytes(p.read_bytes(), rng))
        else:
            mutate_table(p, rng)
    elif p.suffix == ".json":
        p.write_bytes(mutate_json(p.read_bytes(), rng))
    else:
        p.write_bytes(mutate_bytes(p.read_bytes(), rng))


def make_dataset_mutant(base: Path, rng: random.Random, dest: Path) -> Path:
    """A copy of ``base`` with one or two files mutated, its fingerprint often recomputed
    (a hostile dataset passes the fingerprint check and reaches the deeper ones)."""
    from nkbench.dataset.fingerprint import dataset_fingerprint

    target = dest / "dataset"
    shutil.copytree(base, target)
    files = sorted(p for p in target.rglob("*") if p.is_file() and p.name != "README.md")
    weights = [
        6
        if p.name == "episodes.parquet"
        else 4
        if p.name == "info.json"
        else 3
        if "steps" in p.parts
        else 1
        for p in files
    ]
    for p in set(rng.choices(files, weights=weights, k=rng.choice([1, 1, 2]))):
        _mutate_file(p, rng)
    if rng.random() < 0.05:
        rng.choice(files).unlink()
    info_p = target / "meta" / "info.json"
    if rng.random() < 0.6:
        try:
            info = json.loads(info_p.read_text())
            if isinstance(info, dict):
                info["fingerprint"] = dataset_fingerprint(target, info)
                info_p.write_text(json.dumps(info, indent=2))
        except (OSError, ValueError, TypeError):
            pass
    return target


def make_run_mutant(run: Path, rng: random.Random, dest: Path) -> Path:
    """A copy of a run with run.json, episodes.parquet or steps.parquet mutated."""
    target = dest / "run"
    shutil.copytree(run, target)
    files = sorted(p for p in target.iterdir() if p.is_file())
    for p in set(rng.choices(files, k=rng.choice([1, 1, 2]))):
        _mutate_file(p, rng)
    return target


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v > 0 else "-inf") if v in (INF, -INF) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return (
            "{"
            + ", ".join(
                f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items() if x is not None
            )
            + "}"
        )
    return '""'


INF = float("inf")


def dump_toml(obj: dict) -> str:
    """TOML of a dict: each top-level key one line, nested values inline."""
    return "".join(
        f"{json.dumps(str(k))} = {_toml_value(v)}\n" for k, v in obj.items() if v is not None
    )


def make_plan_mutant(plan: Path, rng: random.Random, dest: Path) -> Path:
    """A plan file with values replaced, keys deleted, lists grown, or its text mutated."""
    import tomllib

    target = dest / plan.name
    raw = plan.read_bytes()
    op = rng.random()
    if op < 0.2:
        target.write_bytes(mutate_text(raw, rng))
        return target
    obj = tomllib.loads(raw.decode())
    if op < 0.27:  # deep nesting or a huge list
        depth = rng.choice([100, 1000, 5000, 50000])
        key = rng.choice(["seeds", "x", "dataset"])
        if rng.random() < 0.5:
            obj[key] = "@@"
            text = dump_toml(obj).replace('"@@"', "[" * depth + "1" + "]" * depth)
        else:
            obj[key] = "@@"
            text = dump_toml(obj).replace('"@@"', "{a = " * depth + "1" + "}" * depth)
        target.write_text(text)
        return target
    if op < 0.33:
        obj["seeds"] = list(range(rng.choice([100, 10_000, 200_000])))
    else:
        for _ in range(rng.randint(1, 3)):
            path = rng.choice(list(_json_paths(obj)))
            if not path:
                continue
            parent = obj
            for k in path[:-1]:
                parent = parent[k]
            key = path[-1]
            if isinstance(parent, dict) and rng.random() < 0.2:
                del parent[key]
            else:
                parent[key] = _interesting_like(parent[key], rng)
    target.write_text(dump_toml(obj))
    return target


def _cli(args: list[str]) -> tuple[int, str, str, BaseException | None]:
    """Run the nkbench CLI in-process: (exit code, stdout, stderr, uncaught exception)."""
    from typer.testing import CliRunner

    from nkbench.cli.app import app

    r = CliRunner().invoke(app, args, catch_exceptions=True)
    exc = r.exception if not isinstance(r.exception, SystemExit) else None
    try:
        err = r.stderr
    except ValueError:
        err = ""
    return r.exit_code, r.stdout, err, exc


def _only_resumable(run: Path) -> bool:
    """A run folder holding nothing but eval's ``.partial`` chunk store (no final files)."""
    return {p.name for p in run.iterdir()} <= {".partial"}


def run_surface(surface: str, src: Path, work: Path, opts: dict, bases: Bases) -> dict:
    """One mutant through one CLI surface; classified like :func:`run_one`."""
    import warnings

    out = work / "out"
    if surface == "inspect":
        args = ["inspect", str(src)] + (["--json"] if opts.get("json") else [])
    elif surface in ("validate", "info"):
        args = [surface, str(src)]
    elif surface == "eval":
        args = [
            "eval",
            "--model",
            opts["model"],
            "--data",
            str(src),
            "--split",
            EVAL_SPLIT,
            "--out",
            str(out),
            "--mode",
            opts["mode"],
            "--episodes",
            "2",
        ]
    elif surface == "report":
        args = [
            "report",
            *map(str, opts["runs"]),
            "--out",
            str(out),
            "--no-figures",
            "--format",
            "md,csv,tex,html",
        ]
    elif surface == "plan":
        args = ["reproduce", str(src), "--out", str(out), "--dry-run"]
    else:
        raise ValueError(surface)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        code, stdout, stderr, exc = _cli(args)
    noise = "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)
    if exc is not None:
        if isinstance(exc, MemoryError):
            return {"outcome": "memory", "message": "MemoryError"}
        return {
            "outcome": "crash",
            "message": f"{type(exc).__name__}: {str(exc)[:200]}",
            "where": _where(exc),
        }
    if code == 0:
        res = {"outcome": "ok"}
        if surface == "eval":
            from nkbench.dataset.validate import validate

            rep = validate(src)
            if not rep.ok:
                res = {"outcome": "unchecked", "message": f"eval ran: {rep.problems[0]}"[:300]}
    elif surface == "validate" and code == 1 and not stderr.strip():
        res = {"outcome": "clean_error", "message": "refused (a table of problems)"}
    else:
        # Progress bars share stderr with the error line (a terminal shows them above it).
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip() and "━" not in ln]
        if len(lines) != 1 or not lines[0].startswith("error:"):
            return {"outcome": "noisy", "message": f"exit {code}: {stderr.strip()[:200]!r}"}
        res = {"outcome": "clean_error", "message": lines[0][:300]}
        left = _left_behind(work, "out")
        if surface == "eval" and left == ["out"] and _only_resumable(work / "out"):
            left = []  # eval keeps the chunks it committed for --resume, as documented
        if left:
            return {"outcome": "partial", "message": f"left behind after an error: {left}"}
    if noise.strip():
        return {"outcome": "noisy", "message": noise.strip().splitlines()[0][:200]}
    return res


def make_surface_mutant(
    surface: str, i: int, rng: random.Random, dest: Path, bases: Bases, seeds: list[Seed]
) -> tuple[Path, dict, str]:
    """(the input, the options, its name) of mutant ``i`` of ``surface``."""
    if surface == "inspect":
        s = rng.choice(seeds)
        return make_mutant(s, rng, dest), {"json": rng.random() < 0.5}, f"{s.format}:{s.name}"
    if surface in ("validate", "info", "eval"):
        ds = make_dataset_mutant(bases.dataset, rng, dest)
        opts = {
            "model": rng.choice(["fixed", "random", "expert"]),
            "mode": rng.choice(list(bases.eval_modes)),
        }
        return ds, opts, "dataset"
    if surface == "report":
        k = rng.randrange(len(bases.runs))
        run = make_run_mutant(bases.runs[k], rng, dest)
        others = [r for j, r in enumerate(bases.runs) if j != k]
        return run, {"runs": [run, *others[: rng.randint(0, len(others))]]}, bases.runs[k].name
    if surface == "plan":
        plan = bases.plans[i % len(bases.plans)]
        return make_plan_mutant(plan, rng, dest), {}, plan.name
    raise ValueError(surface)


def _surface_child(surface, src, work, opts, bases, mem_bytes, fd) -> None:
    try:
        if mem_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        res = run_surface(surface, src, work, opts, bases)
    except MemoryError:
        res = {"outcome": "memory", "message": "MemoryError"}
    except BaseException as e:  # noqa: BLE001 - report whatever escaped
        res = {"outcome": "crash", "message": f"{type(e).__name__}: {str(e)[:200]}"}
    try:
        os.write(fd, json.dumps(res).encode()[:60000])
    finally:
        os._exit(0)


# -- the campaign -------------------------------------------------------------------------


@dataclass
class Tally:
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    per_format: dict[str, dict[str, int]] = field(default_factory=dict)
    examples: dict[str, list[dict]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)  # wall time per surface

    def add(self, fmt: str, idx: int, seed: str, res: dict) -> None:
        o = res["outcome"]
        self.counts[o] += 1
        self.per_format.setdefault(fmt, dict.fromkeys(OUTCOMES, 0))[o] += 1
        if (o in BAD or o == "unchecked") and len(self.examples.setdefault(o, [])) < 12:
            self.examples[o].append({"mutant": idx, "seed": seed, **res})

    @property
    def mutants(self) -> int:
        return sum(self.counts.values())


def campaign(
    n: int,
    seed: int = 0,
    formats: set[str] | None = None,
    timeout_s: float = 20.0,
    mem_extra: int = 2 * 2**30,
    progress: bool = False,
    start: int = 0,
    checkpoint: Callable[[Tally], None] | None = None,
    surfaces: tuple[str, ...] = ("convert",),
    closed_loop: bool = True,
) -> Tally:
    """Run mutants ``start .. start + n - 1`` over ``surfaces``, cycling through the corpus.

    With several surfaces, mutant ``i`` goes to the surface at ``i`` in a cycle of
    ``SURFACE_WEIGHTS``. Mutant ``i`` depends only on (seed, i), so disjoint ranges run in
    parallel processes add up to one campaign (``--start``; ``--merge`` adds their JSON
    counts).
    """
    import nkbench.cli.app  # noqa: F401 - import once, before forking
    import nkbench.convert  # noqa: F401
    from nkbench.convert.sources import load_all

    load_all()
    import pyulog  # noqa: F401

    unknown = set(surfaces) - set(SURFACES)
    if unknown:
        raise SystemExit(f"unknown surfaces {sorted(unknown)}; use {', '.join(SURFACES)}")
    seeds = corpus(formats)
    if not seeds:
        raise SystemExit("no sample logs found for the chosen formats")
    good_seed = next((s for s in corpus({"tum"})), None)
    schedule = [s for s in surfaces for _ in range(SURFACE_WEIGHTS[s] if len(surfaces) > 1 else 1)]
    tally = Tally()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="nkbench-fuzz-") as tmp:
        needs_bases = any(s not in ("convert", "inspect") for s in surfaces)
        bases = make_bases(Path(tmp) / "bases", closed_loop) if needs_bases else None
        for i in range(start, start + n):
            rng = random.Random(seed * 1_000_003 + i)
            surface = schedule[i % len(schedule)]
            k = i if len(schedule) == 1 else i // len(schedule)  # this surface's own count
            work = Path(tmp) / f"m{i}"
            (work / "in").mkdir(parents=True)
            t_mut = time.monotonic()
            if surface == "convert":
                s = seeds[k % len(seeds)] if len(schedule) == 1 else rng.choice(seeds)
                src = make_mutant(s, rng, work / "in")
                opts = _options(rng)
                good = None
                if opts["keep_going"] and good_seed is not None and rng.random() < 0.5:
                    good = work / "good" / f"good-{good_seed.path.name}"
                    good.parent.mkdir()
                    shutil.copyfile(good_seed.path, good)
                res = run_forked(src, work, opts, good, timeout_s, mem_extra)
                key, name = f"convert:{s.format}", s.name
            else:
                src, opts, name = make_surface_mutant(surface, k, rng, work / "in", bases, seeds)
                res = run_forked(src, work, opts, None, timeout_s, mem_extra, surface, bases)
                key = f"inspect:{name.split(':')[0]}" if surface == "inspect" else surface
                opts = {o: v for o, v in opts.items() if o != "runs"}
            tally.add(key, i, name, {**res, "options": opts})
            tally.seconds[surface] = tally.seconds.get(surface, 0.0) + time.monotonic() - t_mut
            shutil.rmtree(work, ignore_errors=True)
            done = i + 1 - start
            if checkpoint is not None and done % 100 == 0:
                checkpoint(tally)  # a long run interrupted still leaves its counts
            if progress and done % 100 == 0:
                rate = done / (time.monotonic() - t0)
                bad = sum(tally.counts[b] for b in BAD)
                print(f"{done}/{n} mutants, {rate:.1f}/s, bad outcomes {bad}", file=sys.stderr)
    return tally


def markdown(t: Tally, args: argparse.Namespace, wall_s: float) -> str:
    lines = [
        "## Mutation fuzzing (benchmarks/fuzz.py)",
        "",
        f"Measured by `python benchmarks/fuzz.py --mutants {args.mutants} --seed {args.seed}` "
        f"on {time.strftime('%Y-%m-%d')}: {t.mutants} mutants, each run in a forked child "
        f"(timeout {args.timeout:g} s, address space limited to the parent's plus "
        f"{args.mem_gib:g} GiB), in {wall_s / 60:.1f} min.",
        "",
        "| outcome | mutants |",
        "|---|---:|",
    ]
    lines += [f"| {o} | {t.counts[o]} |" for o in OUTCOMES]
    lines += [
        "",
        "| surface | " + " | ".join(OUTCOMES) + " |",
        "|---|" + "---:|" * len(OUTCOMES),
    ]
    for key in sorted(t.per_format):
        c = t.per_format[key]
        lines.append(f"| {key} | " + " | ".join(str(c.get(o, 0)) for o in OUTCOMES) + " |")
    lines += [
        "",
        "converted: exit 0 and the dataset validates; ok: another command exited 0; "
        "clean_error: one nkbench error line (validate: its table of problems) and nothing "
        "left behind; unchecked: eval exited 0 on a dataset that validate refuses; crash: a "
        "traceback; hang: over the timeout; memory: MemoryError or killed at the limit; "
        "partial: an invalid dataset, output left behind, or the valid file given beside a bad "
        "one lost under --keep-going; noisy: a third-party print or warning reached the user, "
        "or an error that is not one line.",
    ]
    for o in (*BAD, "unchecked"):
        for ex in t.examples.get(o, [])[:5]:
            lines.append(f"- {o}: mutant {ex['mutant']} of {ex['seed']}: {ex.get('message', '')}")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mutants", type=int, default=2000, help="how many mutants (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="mutator seed (default 0)")
    ap.add_argument("--format", action="append", help="only these formats (repeatable)")
    ap.add_argument(
        "--surface",
        action="append",
        choices=SURFACES,
        help="surfaces to fuzz (repeatable; default convert; --all-surfaces for every one)",
    )
    ap.add_argument("--all-surfaces", action="store_true", help="fuzz every surface")
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per mutant (default 20)")
    ap.add_argument("--mem-gib", type=float, default=2.0, help="memory per mutant, GiB over base")
    ap.add_argument("--results", help="write the markdown section to this file")
    ap.add_argument("--json", help="write counts and examples as JSON to this file")
    ap.add_argument("--start", type=int, default=0, help="first mutant index (default 0)")
    ap.add_argument(
        "--merge", nargs="+", metavar="JSON", help="add up the --json files of parallel ranges"
    )
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    t0 = time.monotonic()
    if args.merge:
        tally, wall = Tally(), 0.0
        for path in args.merge:
            d = json.loads(Path(path).read_text())
            for o in OUTCOMES:
                tally.counts[o] += d["counts"].get(o, 0)
            for fmt, c in d["per_format"].items():
                row = tally.per_format.setdefault(fmt, dict.fromkeys(OUTCOMES, 0))
                for o in OUTCOMES:
                    row[o] += c.get(o, 0)
            for o, exs in d["examples"].items():
                tally.examples.setdefault(o, []).extend(exs)
            wall = max(wall, float(d.get("wall_s", 0.0)))
            for k, v in d.get("seconds", {}).items():
                tally.seconds[k] = tally.seconds.get(k, 0.0) + v
        args.mutants = tally.mutants
    else:

        def dump(t: Tally) -> None:
            if args.json:
                Path(args.json).write_text(
                    json.dumps(
                        {
                            "counts": t.counts,
                            "per_format": t.per_format,
                            "examples": t.examples,
                            "seconds": t.seconds,
                            "wall_s": time.monotonic() - t0,
                            "start": args.start,
                            "seed": args.seed,
                            "partial": True,
                        },
                        indent=2,
                    )
                )

        tally = campaign(
            args.mutants,
            args.seed,
            set(args.format) if args.format else None,
            args.timeout,
            int(args.mem_gib * 2**30),
            progress=True,
            start=args.start,
            checkpoint=dump,
            surfaces=SURFACES if args.all_surfaces else tuple(args.surface or ("convert",)),
        )
        wall = time.monotonic() - t0
    md = markdown(tally, args, wall)
    print(md)
    if args.results:
        Path(args.results).write_text("# nkbench fuzzing results\n\n" + md)
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "counts": tally.counts,
                    "per_format": tally.per_format,
                    "examples": tally.examples,
                    "seconds": tally.seconds,
                    "wall_s": wall,  # --merge reports the longest range's
                    "start": args.start,
                    "seed": args.seed,
                },
                indent=2,
            )
        )
    return 1 if any(tally.counts[b] for b in BAD) else 0


if __name__ == "__main__":
    sys.exit(main())
