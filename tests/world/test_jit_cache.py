from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from nkbench.world.jit_cache import cache_dir


def test_cache_dir_choice(tmp_path):
    pkg = tmp_path / "pkg"
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    # Writable package folder, or the user's own NUMBA_CACHE_DIR: numba's choice.
    assert cache_dir(env, pkg, lambda p: True) is None
    assert cache_dir({**env, "NUMBA_CACHE_DIR": "x"}, pkg, lambda p: False) is None
    # Read-only package: the user cache folder; without one, a per-user temporary folder.
    assert cache_dir(env, pkg, lambda p: not str(p).startswith(str(pkg))) == (
        tmp_path / "xdg" / "nkbench" / "numba"
    )
    tmp = cache_dir(env, pkg, lambda p: "nkbench-numba-" in str(p))
    assert tmp is not None and tmp.name.startswith("nkbench-numba-")
    assert cache_dir(env, pkg, lambda p: False) is None


_CHILD = """
import json, sys
from pathlib import Path
import nkbench.world.jit_cache as jc
pkg = str(jc.PACKAGE_DIR)
real = jc.writable
jc.writable = lambda p: not str(p).startswith(pkg) and real(p)  # a read-only install
import numpy as np
from nkbench.world.kernels.noise import frame_uniforms
keys = np.arange(3, dtype=np.uint64)
ctr = np.arange(6, dtype=np.uint64).reshape(2, 3)
u1 = np.empty((3, 2, 3), np.float32)
frame_uniforms(keys, ctr, u1, np.empty_like(u1))
print(json.dumps({"hits": sum(frame_uniforms.stats.cache_hits.values())}))
"""


def test_read_only_install_compiles_once(tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path), "PYTHONPATH": str(Path(__file__).parents[2])}
    env["PATH"] = "/usr/bin:/bin"

    def run() -> int:
        out = subprocess.run(
            [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True
        )
        return json.loads(out.stdout.strip().splitlines()[-1])["hits"]

    assert run() == 0  # compiled, and written to the user cache folder
    assert list((tmp_path / "nkbench" / "numba").rglob("*.nbi"))
    assert run() == 1  # the next process loads it
