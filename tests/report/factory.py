"""Seeded factory of a tiny dataset and eval run directories that follow the results spec.

The runs stand in for `nkbench eval` output: synthetic agents fly near each reference path
with a seeded, growing drift; their metric columns come from ``nkbench.metrics`` on those
flights, so the files are exactly what the eval engine writes for such flights. Schemas come
from ``nkbench.spec.schema_for`` (the results spec JSON).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nkbench.dataset import Dataset, DatasetWriter, EpisodeRecord
from nkbench.geometry import quat_from_yaw
from nkbench.metrics import EpisodeTrace, episode_metrics
from nkbench.spec import METRICS_VERSION, RESULTS_SPEC_VERSION, SPEC_VERSION, schema_for

K = 7
SPLITS = {"test_seen": 6, "test_unseen_object": 4, "test_unseen_map": 4}
STEP_M = 5.0  # expert decision spacing along the reference
SUBSTEPS = 5  # sim-rate points flown per decision


def _reference(rng: np.random.Generator, length: float) -> np.ndarray:
    """A 1 m-spaced polyline: climb 10 m, cruise, one turn (lengths exact on the grid)."""
    climb = np.stack([np.zeros(11), np.zeros(11), np.arange(11.0)], 1)
    heading = rng.uniform(-np.pi, np.pi)
    turn = heading + rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.0)
    n1 = int((length - 10) * rng.uniform(0.4, 0.7))
    n2 = int(length - 10) - n1
    seg1 = climb[-1] + np.arange(1, n1 + 1)[:, None] * [np.cos(heading), np.sin(heading), 0.0]
    seg2 = seg1[-1] + np.arange(1, n2 + 1)[:, None] * [np.cos(turn), np.sin(turn), 0.0]
    return np.vstack([climb, seg1, seg2])


def make_dataset(root: Path, seed: int = 0) -> Path:
    """A dataset with three test splits, easy and hard episodes, two scenes with height grids."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(root, lookahead_k=K, step_columns=("hint",)) as w:
        for scene_id in ("scene_a", "scene_b"):
            d = w.scene_dir(scene_id)
            h = np.zeros((60, 60), dtype=np.float32)
            for _ in range(12):
                i, j = rng.integers(0, 56, size=2)
                h[j : j + 4, i : i + 4] = rng.uniform(8, 40)
            np.save(d / "height.npy", h)
            (d / "scene.json").write_text(
                json.dumps(
                    {
                        "scene_id": scene_id,
                        "style": "city",
                        "origin": [-600.0, -600.0],
                        "resolution_m": 20.0,
                        "size": [60, 60],
                        "ground_z": 0.0,
                        "landmarks": [],
                        "seed": seed,
                    }
                )
            )
            objs = schema_for("scenes")
            pq.write_table(
                pa.table(
                    {
                        "object_id": pa.array([0], pa.int32()),
                        "category": ["car"],
                        "color": ["red"],
                        "size": ["small"],
                        "kind": ["vehicle"],
                        "position": pa.array([[0.0, 0.0, 0.0]], objs.field("position").type),
                        "radius_m": pa.array([2.0], pa.float32()),
                        "height_m": pa.array([1.5], pa.float32()),
                    },
                    schema=objs,
                ),
                d / "objects.parquet",
            )
        n = 0
        for split, count in SPLITS.items():
            for i in range(count):
                length = float([120, 200, 240, 300, 360, 390][i % 6] + rng.uniform(-5, 5))
                ref = _reference(rng, length)
                s = np.cumsum(np.r_[0, np.linalg.norm(np.diff(ref, axis=0), axis=1)])
                steps = np.interp(
                    np.arange(0, s[-1], STEP_M).tolist() + [s[-1]], s, np.arange(len(ref))
                )
                pos = np.stack(
                    [np.interp(steps, np.arange(len(ref)), ref[:, k]) for k in range(3)], 1
                )
                d = np.diff(pos, axis=0, append=pos[-1:] + (pos[-1:] - pos[-2:-1]))
                yaw = np.arctan2(d[:, 1], d[:, 0])
                target = ref[-1] + np.array([rng.uniform(-6, 6), rng.uniform(-6, 6), -8.0])
                rec = EpisodeRecord(
                    split=split,
                    episode_id=f"{split}-{i:03d}",
                    timestamps=np.arange(len(pos), dtype=np.float64),
                    positions=pos,
                    orientations=quat_from_yaw(yaw),
                    instruction=f"Fly to the red car number {n}.",
                    scene_id="scene_b" if split == "test_unseen_map" else "scene_a",
                    target_category="car",
                    target_description="a small red car",
                    target_position=target,
                    source="synth:test",
                    source_hash=f"sha256:{n:064x}",
                    reference_path=ref,
                    ref_path_length_m=float(s[-1]),
                    hints=["cruise"] * len(pos),
                )
                w.add_episode(rec)
                n += 1
    return root


@dataclass
class RunSpec:
    """What one synthetic run evaluates and how well its agent flies."""

    label: str
    model: str
    split: str = "test_seen"
    level: str = "L1"
    drift: float = 0.1  # lateral drift growth (m per step)
    overshoot: float = 0.0  # metres flown past the reference end before stopping
    seed: int = 0
    mode: str = "closed-loop"
    settings: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    difficulty: str | None = None  # evaluate only this difficulty (missing cells elsewhere)
    shard: str | None = None
    flown: bool = True
    sim: str = "kinematic-v1"
    metrics_version: str = METRICS_VERSION
    fingerprint: str | None = None  # override (guard tests)
    complete: bool = True


def _fly(
    ref: np.ndarray, expert: np.ndarray, spec: RunSpec, rng: np.random.Generator, max_steps: int
):
    """Decision positions and the sim-rate flight of one synthetic agent."""
    side = rng.choice([-1.0, 1.0])
    t = len(expert) + int(spec.overshoot // STEP_M)
    t = min(t, max_steps)
    # The agent advances along the reference (extrapolated past its end) with a lateral drift.
    d_end = expert[-1] - expert[-2]
    d_end = d_end / max(np.linalg.norm(d_end), 1e-9)
    along = np.vstack([expert, expert[-1] + np.arange(1, t + 2)[:, None] * STEP_M * d_end])
    normal = np.array([-d_end[1], d_end[0], 0.0])
    k = np.arange(t + 1)[:, None]
    drift = side * spec.drift * k * (1 + 0.3 * rng.standard_normal((t + 1, 1))) * normal
    dec = along[: t + 1] + drift
    dec[0] = expert[0]
    flown = []
    for i in range(t):
        a, b = dec[i], dec[i + 1]
        flown.append([a + (b - a) * (j / SUBSTEPS) for j in range(1, SUBSTEPS + 1)])
    return dec[:t], np.asarray(flown), dec[t]


def write_run(run_dir: Path, dataset: Path, spec: RunSpec, max_steps: int = 200) -> Path:
    """Write run.json, episodes.parquet and steps.parquet of one synthetic run."""
    ds = Dataset(dataset)
    eps = ds.episodes(spec.split)
    if spec.difficulty:
        eps = eps[eps["difficulty"] == spec.difficulty]
    if spec.shard:
        i, n = (int(x) for x in spec.shard.split("/"))
        eps = eps[eps["episode_index"] % n == i]
    key = f"{spec.label}|{spec.split}|{spec.level}|{spec.mode}|{sorted(spec.settings.items())}"
    rng = np.random.default_rng([spec.seed, zlib.crc32(key.encode())])
    idx = eps["episode_index"].tolist()
    loaded = ds.load_episodes(idx)
    traces, refs, targets, lengths, experts = [], [], [], [], []
    step_rows: dict[str, list] = {
        c: []
        for c in (
            "episode_index",
            "step",
            "position",
            "est_position",
            "yaw",
            "ref_error",
            "waypoints",
            "waypoint_error",
            "stop_prob",
            "hint",
            "flown",
            "flown_yaw",
        )
    }
    ade, fde, n_steps, stop_reason = [], [], [], []
    for ep in loaded:
        ref = ep.reference_path
        expert = ep.positions
        if spec.mode == "closed-loop":
            dec, flown, final = _fly(ref, expert, spec, rng, max_steps)
            executed = np.vstack([dec[:1], flown.reshape(-1, 3)])
            t = len(dec)
            traces.append(
                EpisodeTrace(
                    executed=executed,
                    decisions=dec,
                    commanded=executed,
                    stop_position=final,
                    collided=False,
                )
            )
        else:
            dec = expert
            t = len(dec)
        refs.append(ref)
        targets.append(np.asarray(ep.meta["target_position"], dtype=float))
        lengths.append(float(ep.meta["ref_path_length_m"]))
        experts.append(expert)
        ref_err = np.linalg.norm(dec - expert[np.minimum(np.arange(t), len(expert) - 1)], axis=1)
        yaw = np.arctan2(*(np.diff(dec, axis=0, append=dec[-1:] + 1e-3)[:, [1, 0]].T))
        wp_err = (
            np.abs(rng.normal(spec.drift * 10, 0.5, size=t)) if spec.mode != "closed-loop" else None
        )
        for s in range(t):
            step_rows["episode_index"].append(ep.episode_index)
            step_rows["step"].append(s)
            step_rows["position"].append(dec[s].tolist())
            step_rows["est_position"].append((dec[s] + rng.normal(0, 1.0, 3)).tolist())
            step_rows["yaw"].append(float(yaw[s]))
            step_rows["ref_error"].append(float(ref_err[s]))
            step_rows["waypoints"].append(rng.normal(0, 1, K * 3).astype(np.float32).tolist())
            step_rows["waypoint_error"].append(None if wp_err is None else float(wp_err[s]))
            step_rows["stop_prob"].append(float(s == t - 1))
            step_rows["hint"].append("cruise")
            if spec.mode == "closed-loop" and spec.flown:
                step_rows["flown"].append(flown[s].tolist())
                step_rows["flown_yaw"].append([float(yaw[s])] * SUBSTEPS)
            else:
                step_rows["flown"].append(None)
                step_rows["flown_yaw"].append(None)
        if wp_err is not None:
            ade.append(float(wp_err.mean()))
            fde.append(float(wp_err.mean() * 1.8))
        n_steps.append(t)
        stop_reason.append("stop" if spec.mode == "closed-loop" else "end_of_data")
    m = len(loaded)
    if spec.mode == "closed-loop":
        met = episode_metrics(traces, refs, targets, lengths, experts)
        cols = {
            c: met[c].tolist()
            for c in (
                "ne",
                "sr",
                "osr",
                "spl",
                "spl_habitat",
                "ndtw",
                "sdtw",
                "path_length",
                "ate",
                "oracle_ne",
            )
        }
        cols["collided"] = met["collided"].tolist()
        cols["ade"] = [None] * m
        cols["fde"] = [None] * m
    else:
        cols = {
            c: [None] * m
            for c in (
                "ne",
                "sr",
                "osr",
                "spl",
                "spl_habitat",
                "ndtw",
                "sdtw",
                "path_length",
                "ate",
                "oracle_ne",
                "collided",
            )
        }
        cols["ade"], cols["fde"] = ade, fde
    ep_schema = schema_for(
        "run_episodes", optional=["oracle_ne", "ade", "fde"], version=RESULTS_SPEC_VERSION
    )
    table = pa.table(
        {
            "episode_index": idx,
            "episode_id": eps["episode_id"].tolist(),
            "split": [spec.split] * m,
            "difficulty": eps["difficulty"].tolist(),
            "level": [spec.level] * m,
            "mode": [spec.mode] * m,
            **{
                c: cols[c]
                for c in ("ne", "sr", "osr", "spl", "spl_habitat", "ndtw", "sdtw", "collided")
            },
            "steps": n_steps,
            "path_length": cols["path_length"],
            "ref_path_length": eps["ref_path_length_m"].tolist(),
            "ate": cols["ate"],
            "oracle_ne": cols["oracle_ne"],
            "stop_reason": stop_reason,
            "ade": cols["ade"],
            "fde": cols["fde"],
        },
        schema=ep_schema,
    )
    opt = ["waypoint_error", "flown", "flown_yaw"]
    st_schema = schema_for("run_steps", sizes={"K": K}, optional=opt, version=RESULTS_SPEC_VERSION)
    steps = pa.table({c: step_rows[c] for c in st_schema.names}, schema=st_schema)
    run_dir.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, run_dir / "episodes.parquet")
    pq.write_table(steps, run_dir / "steps.parquet")
    meta = {
        "results_spec_version": RESULTS_SPEC_VERSION,
        "nkbench_version": "0.1.0",
        "model": {
            "name": spec.model,
            "label": spec.label,
            "config": spec.config,
            "checkpoint": None,
            "checkpoint_hash": f"sha256:{len(spec.label):064x}",
            "train_fingerprint": None,
        },
        "dataset": {
            "path": str(dataset),
            "fingerprint": spec.fingerprint or ds.fingerprint,
            "spec_version": SPEC_VERSION,
        },
        "split": spec.split,
        "level": spec.level,
        "mode": spec.mode,
        "localization": "gps",
        "stop_policy": "model",
        "seed": spec.seed,
        "sim": {"name": spec.sim, "approximate": False, "config": {}},
        "metrics_version": spec.metrics_version,
        "settings": {
            "max_steps": max_steps,
            "k": K,
            "fly": 5,
            "success_radius_m": 20.0,
            "shard": spec.shard,
            **spec.settings,
        },
        "shard": spec.shard,
        "episodes": m if spec.complete else m + 1,
        "complete": spec.complete,
        "packages": {"numpy": np.__version__},
    }
    (run_dir / "run.json").write_text(json.dumps(meta, indent=2))
    return run_dir


def golden_specs() -> list[RunSpec]:
    """The fixed run set of the golden files: several models, all levels, unseen splits,
    every ablation kind, teacher-forced runs and a method with missing Hard cells."""
    nk = "neurokalman"
    specs = [
        RunSpec("Random Action", "random", drift=3.0, overshoot=40),
        RunSpec("CMA", "cma", drift=1.0, difficulty="easy"),
        RunSpec("TravelUAV", "traveluav", drift=0.8),
        RunSpec("NeuroKalman", nk, drift=0.2),
        RunSpec("TravelUAV + Post-KF", "postkf", drift=0.6, config={"inner": "traveluav"}),
    ]
    for level, d in (("L2", 1.2), ("L3", 2.0)):
        specs += [
            RunSpec("TravelUAV", "traveluav", level=level, drift=d),
            RunSpec("NeuroKalman", nk, level=level, drift=d / 2),
        ]
    for split in ("test_unseen_object", "test_unseen_map"):
        specs += [
            RunSpec("TravelUAV", "traveluav", split=split, drift=1.0),
            RunSpec("NeuroKalman", nk, split=split, drift=0.4),
        ]
    specs += [
        RunSpec("NeuroKalman", nk, drift=d, settings={"gain": g})
        for g, d in ((0.1, 2.5), (0.5, 0.5))
    ]
    specs += [
        RunSpec("NeuroKalman", nk, drift=0.45, settings={"memory": 5}),
        RunSpec("NeuroKalman", nk, drift=0.35, settings={"threshold": 0.3}),
    ]
    specs += [
        RunSpec(
            "NeuroKalman",
            nk,
            drift=0.5 + 0.1 * s,
            seed=s,
            settings={"fraction": 0.1, "subset_seed": s},
        )
        for s in range(3)
    ]
    specs += [
        RunSpec("TravelUAV", "traveluav", drift=1.1, settings={"fraction": 0.1, "subset_seed": 0})
    ]
    specs += [
        RunSpec("TravelUAV", "traveluav", mode="teacher-forced", drift=0.8),
        RunSpec("NeuroKalman", nk, mode="teacher-forced", drift=0.2),
    ]
    return specs


def write_golden_runs(root: Path) -> tuple[Path, list[Path]]:
    """The golden dataset and runs under ``root`` (deterministic)."""
    ds = make_dataset(root / "dataset", seed=0)
    runs = []
    for i, spec in enumerate(golden_specs()):
        runs.append(write_run(root / "runs" / f"{i:02d}", ds, spec))
    return ds, runs
