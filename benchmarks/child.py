"""Run a command as a measured child: wall time and its own peak RSS, free of the parent's.

Linux carries a process's peak RSS across ``exec`` from the memory image it replaced, and a
child forked from a large process starts as a copy of that image: a benchmark process holding
hundreds of MiB would inflate every child's ``ru_maxrss``. So a small launcher (a fresh Python
with no imports beyond ``os``) starts the command and reports ``wait4``'s ``ru_maxrss`` of it;
the command then inherits only the launcher's few MiB.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

_LAUNCHER = r"""
import json, os, sys, time
t0 = time.perf_counter()
with open(sys.argv[1], "wb") as log:
    pid = os.posix_spawn(sys.argv[3], sys.argv[3:], os.environ,
                         file_actions=[(os.POSIX_SPAWN_DUP2, log.fileno(), 1),
                                       (os.POSIX_SPAWN_DUP2, log.fileno(), 2)])
    _, status, usage = os.wait4(pid, 0)
with open(sys.argv[2], "w") as f:
    json.dump({"wall_s": time.perf_counter() - t0, "rc": os.waitstatus_to_exitcode(status),
               "peak_rss_mib": usage.ru_maxrss / 1024}, f)
"""


def run_measured(cmd: list[str], log: Path) -> dict:
    """Run ``cmd`` (argv, first item an absolute path) with stdout+stderr to ``log``.

    Returns ``{"wall_s", "rc", "peak_rss_mib", "outer_wall_s"}``. The floor of the peak is a
    bare Python's (about 13 MiB), whatever the calling process holds.
    """
    stats = log.with_suffix(log.suffix + ".json")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _LAUNCHER, str(log), str(stats), *cmd], check=True)
    res = json.loads(stats.read_text())
    res["outer_wall_s"] = time.perf_counter() - t0
    return res
