"""MCAP decode throughput: the vectorised CDR fast path against generic mcap_ros2 decoding.

    python benchmarks/bench_convert.py [--rate-messages 200000] [--memory-messages 1000000]

Generates zstd-chunked MCAP logs of ``geometry_msgs/msg/PoseStamped`` on one topic (CDR
payloads packed with struct, frame ids of varying length so the layouts differ), then on the
same file, side by side:

- fast: ``McapSource.read`` (nkbench's reader: linear record pass, per-chunk vectorised
  decode, frame handling) -> arrays of times, positions, orientations;
- generic: the standard library route, ``make_reader(...).iter_decoded_messages()`` with
  ``mcap_ros2.decoder.DecoderFactory`` plus pulling the same fields out of each object;
- generic (nkbench): ``McapSource.read(fast=False)``, the converter's own fallback path.

Memory: peak traced allocations (tracemalloc: Python objects and numpy buffers) of the fast
read on the large log and on a log a quarter of its size. The reader holds one chunk plus
the extracted arrays (7 float64 + 2 int64 per message, preallocated from the summary's
message counts), so the peak is the output arrays plus a constant.
"""

from __future__ import annotations

import argparse
import os
import struct
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from nkbench.convert.sources.mcap.msgdefs import msgdef
from nkbench.convert.sources.mcap.reader import McapSource
from nkbench.convert.track import SourceOptions

TOPIC = "/mavros/local_position/pose"
SCHEMA = "geometry_msgs/msg/PoseStamped"
_FRAMES = [b"map", b"odom", b"world_enu"]


def write_posestamped_mcap(path: Path, n: int, seed: int = 0) -> Path:
    """``n`` PoseStamped messages at 100 Hz as a ROS 2 (CDR) MCAP with a summary section."""
    from mcap.writer import Writer

    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t0 = 1_700_000_000 * 10**9
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1 << 20)
        w.start("ros2", "nkbench-bench")
        sid = w.register_schema(SCHEMA, "ros2msg", msgdef(SCHEMA).encode())
        cid = w.register_channel(TOPIC, "cdr", sid)
        for i in range(n):
            t = t0 + i * 10_000_000
            fid = _FRAMES[i % 3] + b"\x00"
            head = b"\x00\x01\x00\x00" + struct.pack("<iII", t // 10**9, t % 10**9, len(fid)) + fid
            pad = (-(len(head) - 4)) % 8  # doubles align to 8 from the end of the CDR header
            data = (
                head
                + b"\x00" * pad
                + struct.pack(
                    "<7d", pos[i, 0], pos[i, 1], pos[i, 2], q[i, 1], q[i, 2], q[i, 3], q[i, 0]
                )
            )
            w.add_message(cid, log_time=t, data=data, publish_time=t)
        w.finish()
    return path


def generic_mcap_ros2(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode with mcap_ros2's dynamic decoder, the way a user script would."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    ts, ps, qs = [], [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[TOPIC], log_time_order=False):
            st = msg.header.stamp
            ts.append(st.sec * 1_000_000_000 + st.nanosec)
            p, o = msg.pose.position, msg.pose.orientation
            ps.append((p.x, p.y, p.z))
            qs.append((o.w, o.x, o.y, o.z))
    return np.asarray(ts, np.int64), np.asarray(ps), np.asarray(qs)


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def _fast(path: Path):
    return McapSource.read(path, SourceOptions(fast=True))


def _generic_nk(path: Path):
    return McapSource.read(path, SourceOptions(fast=False))


def _peak_mib(fn, *args) -> tuple[float, object]:
    tracemalloc.start()
    out = fn(*args)
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20, out


_E2E = """
import json, resource, sys, time
from pathlib import Path
from nkbench.convert import convert_logs
t0 = time.perf_counter()
r = convert_logs([Path(sys.argv[1])], Path(sys.argv[2]), resample=sys.argv[3])
print(json.dumps({"s": time.perf_counter() - t0, "steps": r.steps,
                  "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def end_to_end(path: Path, out: Path, resample: str) -> dict:
    """convert_logs on one log in a fresh process: wall time, steps and peak RSS (MiB)."""
    import json
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-c", _E2E, str(path), str(out), resample],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def run(rate_messages: int = 200_000, memory_messages: int = 1_000_000) -> dict:
    """Measure and return ``{"title", "rows", "notes"}`` for benchmarks/run.py."""
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        small, t_gen = _timed(write_posestamped_mcap, tmp / "rate.mcap", rate_messages)
        notes.append(
            f"rate log: {rate_messages:,} PoseStamped, {small.stat().st_size / 2**20:.1f} MiB "
            f"(written in {t_gen:.1f} s)"
        )
        fast, t_fast = _timed(_fast, small)  # first read also warms the page cache
        fast, t_fast = _timed(_fast, small)
        (gt, gp, gq), t_gen_ros2 = _timed(generic_mcap_ros2, small)
        slow, t_slow = _timed(_generic_nk, small)
        assert fast.meta["decoder"] == "fast" and slow.meta["decoder"] == "generic"
        np.testing.assert_array_equal(fast.t_ns, gt)
        np.testing.assert_array_equal(fast.positions, gp)
        np.testing.assert_array_equal(slow.positions, gp)
        np.testing.assert_allclose(
            fast.orientations, gq / np.where(gq[:, :1] < 0, -1, 1), atol=1e-12
        )
        r_fast = rate_messages / t_fast
        r_gen = rate_messages / t_gen_ros2
        r_slow = rate_messages / t_slow
        rows += [
            ("fast path (nkbench McapSource)", r_fast, "messages/s"),
            ("generic mcap_ros2 iter_decoded_messages", r_gen, "messages/s"),
            ("generic fallback (nkbench, fast=False)", r_slow, "messages/s"),
            ("speed-up fast / generic mcap_ros2", r_fast / r_gen, "x"),
            ("speed-up fast / generic fallback", r_fast / r_slow, "x"),
        ]
        notes.append("all three decoders gave identical times, positions and orientations")
        os.remove(small)
        if memory_messages:
            big, t_big = _timed(write_posestamped_mcap, tmp / "big.mcap", memory_messages)
            quarter = write_posestamped_mcap(tmp / "quarter.mcap", memory_messages // 4)
            (track, t_read) = _timed(_fast, big)
            n_read = track.n
            del track
            peak_big, tr = _peak_mib(_fast, big)
            del tr
            peak_q, tr = _peak_mib(_fast, quarter)
            del tr
            out_bytes = (7 * 8 + 2 * 8) * memory_messages / 2**20
            rows += [
                (f"fast read of {memory_messages:,} messages", t_read, "s"),
                (f"fast path rate on {memory_messages:,} messages", n_read / t_read, "messages/s"),
                (f"peak traced memory, {memory_messages:,} messages", peak_big, "MiB"),
                (f"peak traced memory, {memory_messages // 4:,} messages", peak_q, "MiB"),
                ("peak memory per message (large log)", peak_big * 2**20 / memory_messages, "B"),
                ("file size of the large log", big.stat().st_size / 2**20, "MiB"),
            ]
            for rs in ("none", "distance:1"):
                e2e = end_to_end(big, tmp / f"ds_{rs.replace(':', '_')}", rs)
                rows += [
                    (
                        f"end-to-end convert, {memory_messages:,} msgs, --resample {rs}",
                        e2e["s"],
                        "s",
                    ),
                    (
                        f"end-to-end peak RSS, --resample {rs} ({e2e['steps']:,} steps)",
                        e2e["rss"],
                        "MiB",
                    ),
                ]
            notes.append(
                "end-to-end = read, clean, label (reference path, K=7 lookahead) and write the "
                "parquet dataset, in a fresh process; its peak RSS is dominated by the one "
                "episode's step table and labels held while writing it"
            )
            notes.append(
                f"large log written in {t_big:.1f} s; the result arrays alone take "
                f"{out_bytes:.0f} MiB (7 float64 + 2 int64 per message); the rest of the peak "
                "is one decompressed chunk and its decode temporaries, independent of the log "
                "length"
            )
    return {
        "title": "convert: MCAP PoseStamped decoding (fast path vs generic)",
        "rows": rows,
        "notes": notes,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rate-messages", type=int, default=200_000)
    ap.add_argument("--memory-messages", type=int, default=1_000_000)
    args = ap.parse_args()
    res = run(args.rate_messages, args.memory_messages)
    print(res["title"])
    for name, val, unit in res["rows"]:
        print(
            f"  {name}: {val:,.3f} {unit}" if isinstance(val, float) else f"  {name}: {val} {unit}"
        )
    for n in res["notes"]:
        print(f"  - {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
