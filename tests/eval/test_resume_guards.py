"""--resume refuses other settings, a lock keeps a second writer out, corrupt state is one line."""

from __future__ import annotations

import json

import pytest

from nkbench.errors import NkbenchError
from nkbench.eval import EvalConfig, evaluate


def _cfg(ds, out, **kw):
    kw.setdefault("model", "expert")
    kw.setdefault("split", "test_seen")
    kw.setdefault("chunk_size", 1)
    return EvalConfig(data=ds, out=out, **kw)


def _one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg
    return msg


@pytest.fixture
def finished(scene_ds, tmp_path):
    out = tmp_path / "run"
    evaluate(_cfg(scene_ds, out))
    return out


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"level": "L2"}, "level"),
        ({"seed": 3}, "seed"),
        ({"mode": "teacher-forced"}, "mode"),
        ({"episodes": 1}, "episodes"),
        ({"model": "random"}, "model"),
    ],
)
def test_resume_of_a_finished_run_with_other_settings_is_refused(scene_ds, finished, change, name):
    before = (finished / "run.json").read_bytes()
    with pytest.raises(NkbenchError) as e:
        evaluate(_cfg(scene_ds, finished, resume=True, **change))
    msg = _one_line(e)
    assert "--resume" in msg and name in msg
    assert (finished / "run.json").read_bytes() == before  # the old run is untouched


def test_resume_of_a_finished_run_with_the_same_settings_is_a_no_op(scene_ds, finished):
    before = (finished / "run.json").read_bytes()
    evaluate(_cfg(scene_ds, finished, resume=True))
    assert (finished / "run.json").read_bytes() == before


@pytest.mark.parametrize("damage", ["identity", "run_json", "chunk"])
def test_corrupt_resume_state_is_one_line(scene_ds, tmp_path, damage, monkeypatch):
    import nkbench.eval.run as run_mod

    out = tmp_path / "run"
    calls = {"n": 0}
    real = run_mod.write_chunk

    def die_after_first_chunk(table, path):
        real(table, path)
        if path.name.startswith("episodes-"):
            calls["n"] += 1
            if calls["n"] == 1:
                raise KeyboardInterrupt  # a kill after the first committed chunk

    monkeypatch.setattr(run_mod, "write_chunk", die_after_first_chunk)
    with pytest.raises(KeyboardInterrupt):
        evaluate(_cfg(scene_ds, out))
    monkeypatch.setattr(run_mod, "write_chunk", real)
    partial = out / ".partial"
    assert (partial / "identity.json").is_file()
    if damage == "identity":
        (partial / "identity.json").write_text('{"model": "exp')
    elif damage == "run_json":
        (out / "run.json").write_text('{"complete": tr')
        (partial / "identity.json").unlink()
    else:
        chunk = sorted(partial.glob("steps-*.parquet"))[0]
        chunk.write_bytes(chunk.read_bytes()[:50])
    with pytest.raises(NkbenchError) as e:
        evaluate(_cfg(scene_ds, out, resume=True))
    msg = _one_line(e)
    assert str(out) in msg and "--overwrite" in msg


def test_a_second_writer_of_the_same_out_fails_cleanly(scene_ds, tmp_path):
    from nkbench.outputs import output_lock

    out = tmp_path / "run"
    with output_lock(out):
        for kw in ({}, {"resume": True}, {"overwrite": True}):
            with pytest.raises(NkbenchError) as e:
                evaluate(_cfg(scene_ds, out, **kw))
            assert "another nkbench process" in _one_line(e)
    assert not out.exists()
    evaluate(_cfg(scene_ds, out))  # the lock is released with its holder
    assert json.loads((out / "run.json").read_text())["complete"]
    assert not any(p.name.endswith(".lock") for p in tmp_path.iterdir())
