"""A real SIGKILL in the middle of `nkbench eval`, then --resume: same files as a clean run."""

import os
import signal
import subprocess
import sys
import time

import pytest


def _cmd(ds, out, *extra):
    return [
        sys.executable,
        "-m",
        "nkbench",
        "eval",
        "--model",
        "expert",
        "--data",
        str(ds),
        "--split",
        "test_seen",
        "--out",
        str(out),
        "--chunk-size",
        "1",
        *extra,
    ]


@pytest.mark.skipif(os.name != "posix", reason="needs SIGKILL")
def test_sigkill_then_resume_equals_clean_run(scene_ds, tmp_path):
    clean = tmp_path / "clean"
    subprocess.run(_cmd(scene_ds, clean), check=True, capture_output=True)
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        _cmd(scene_ds, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    first = out / ".partial" / "episodes-00000.parquet"
    deadline = time.time() + 60
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be killed")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "run.json").exists()
    subprocess.run(_cmd(scene_ds, out, "--resume"), check=True, capture_output=True)
    for name in ("run.json", "episodes.parquet", "steps.parquet"):
        assert (out / name).read_bytes() == (clean / name).read_bytes(), name
    assert not (out / ".partial").exists()
