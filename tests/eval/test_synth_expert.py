"""The privileged expert on the synth benchmark: a check of the sim, stop rules and metrics.

The expert follows the reference path from the position it is given; with GPS it must solve
the synthetic task closed-loop at every assistant level with either stop policy. When it
does not, the sim, a stop rule or a metric is wrong.
"""

import pyarrow.parquet as pq
import pytest

from nkbench import synth
from nkbench.eval import EvalConfig, evaluate


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    return synth.generate_benchmark(
        tmp_path_factory.mktemp("synth") / "tiny", preset="tiny", seed=0
    )


@pytest.mark.parametrize("level", ["L1", "L2", "L3"])
@pytest.mark.parametrize("stop", ["model", "detector"])
def test_expert_solves_synth_closed_loop(tiny_synth, tmp_path, level, stop):
    run = evaluate(
        EvalConfig(
            model="expert",
            data=tiny_synth,
            split="test_seen",
            out=tmp_path / "run",
            level=level,
            stop=stop,
        )
    )
    df = pq.read_table(run / "episodes.parquet").to_pandas()
    assert len(df) >= 4
    assert df["sr"].mean() >= 0.99, df[["episode_index", "sr", "oracle_ne", "stop_reason"]]
    assert not df["collided"].any()
    assert (df["spl_habitat"] > 0.8).all()
    assert (df["ndtw"] > 0.7).all()


def test_expert_teacher_forced_reproduces_labels(tiny_synth, tmp_path):
    run = evaluate(
        EvalConfig(
            model="expert",
            data=tiny_synth,
            split="test_seen",
            out=tmp_path / "tf",
            mode="teacher-forced",
        )
    )
    df = pq.read_table(run / "episodes.parquet").to_pandas()
    assert df["ade"].max() < 1.0  # progress is found on the 1 m reference, labels per step


def test_run_time_l1_hints_equal_the_stored_ones_at_expert_poses(tiny_synth):
    from nkbench.dataset import Dataset
    from nkbench.eval.plan import render_config as _render_config
    from nkbench.eval.run import _targets
    from nkbench.sim import RunTimeAssistant
    from nkbench.world import SceneSet

    ds = Dataset(tiny_synth)
    batch = ds.load_batch(ds.episodes("test_seen")["episode_index"].tolist())
    tg = _targets(batch)
    hints = RunTimeAssistant("L1", batch.reference_paths, ds.view_names, tg).replay_hints(
        batch, SceneSet.from_dataset(ds), _render_config(ds), tg
    )
    assert (hints[batch.mask] == batch.hints[batch.mask]).all()
