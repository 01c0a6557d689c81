"""Disk full and I/O errors in every writer: exit 1, one clear line, nothing left behind.

The failure is injected for real: each command runs in a child process whose files may not
grow past N bytes (``RLIMIT_FSIZE``: a write beyond it fails with EFBIG, like a full disk
fails with ENOSPC), so parquet, JSON, safetensors and figure writes all hit it wherever
they are. Where the test may mount a tmpfs (root), a 2 MiB filesystem gives a true ENOSPC.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE_TUM = ROOT / "examples" / "logs" / "tum" / "trajectory.txt"

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE / tmpfs (Linux)")


def run_cli(args: list[str], limit: int | None = None, cwd: Path | None = None):
    """``nkbench ARGS`` in a child whose files cannot grow past ``limit`` bytes."""

    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a kill
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run(
        [sys.executable, "-m", "nkbench", *args],
        preexec_fn=pre,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=cwd,
    )


def listing(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


def assert_clean_failure(proc, folder: Path, before: set[str], out: Path) -> str:
    assert proc.returncode == 1, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    # Progress bars (drawn on stderr when it is not a terminal) are not messages.
    err = [s for s in proc.stderr.splitlines() if s.strip() and "━" not in s]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert len(err) == 1 and err[0].startswith("error: "), proc.stderr
    assert "File too large" in err[0] or "no space left" in err[0], err[0]
    assert str(out.name) in err[0] or str(out) in err[0], err[0]
    assert listing(folder) == before, sorted(listing(folder) - before)
    return err[0]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A tiny dataset, a checkpoint and a run to feed the writers under test."""
    base = tmp_path_factory.mktemp("made")
    ds = base / "ds"
    p = run_cli(["synth", "--preset", "tiny", "--out", str(ds)])
    assert p.returncode == 0, p.stderr
    ck = base / "ck"
    p = run_cli(["train", "--model", "cma", "--data", str(ds), "--out", str(ck), "--steps", "2"])
    assert p.returncode == 0, p.stderr
    run = base / "run"
    p = run_cli(
        ["eval", "--model", "expert", "--data", str(ds), "--split", "test_seen", "--out", str(run)]
    )
    assert p.returncode == 0, p.stderr
    return {"ds": ds, "ck": ck, "run": run}


def _commands(made, out: Path) -> dict[str, list[str]]:
    return {
        "convert": ["convert", str(EXAMPLE_TUM), "--out", str(out)],
        "synth": ["synth", "--preset", "tiny", "--out", str(out)],
        "train": [
            "train", "--model", "cma", "--data", str(made["ds"]), "--out", str(out), "--steps", "2"
        ],
        "eval": [
            "eval", "--model", "expert", "--data", str(made["ds"]), "--split", "test_seen",
            "--out", str(out),
        ],
        "report": ["report", str(made["run"]), "--out", str(out)],
        "export": ["export", str(made["run"]), "--format", "traveluav", "--out", str(out)],
    }  # fmt: skip


# Limits chosen to fail in different places: the first small write, and a later, larger one.
LIMITS = {
    "convert": [200, 20_000],
    "synth": [300, 60_000],
    "train": [30_000],
    "eval": [30_000],
    "report": [20_000],
    "export": [5_000],
}


@pytest.mark.parametrize("command", sorted(LIMITS))
def test_a_full_disk_is_one_line_and_leaves_nothing(made, tmp_path, command):
    folder = tmp_path / "work"
    folder.mkdir()
    out = folder / "out"
    for limit in LIMITS[command]:
        before = listing(folder)
        proc = run_cli(_commands(made, out)[command], limit=limit)
        assert_clean_failure(proc, folder, before, out)


def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    return r.returncode == 0


def test_enospc_on_a_small_tmpfs(made, tmp_path):
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "2m"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        for command in ("synth", "report"):
            out = mnt / f"out-{command}"
            before = listing(mnt)
            proc = run_cli(_commands(made, out)[command])
            if proc.returncode == 0:  # it fitted: nothing to test for this command
                continue
            assert_clean_failure(proc, mnt, before, out)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
