"""``export_mcap``: one eval run as an MCAP file that Foxglove opens with no setup.

Every message uses a published Foxglove schema (the ``foxglove-schemas-protobuf`` package),
protobuf-encoded, so Foxglove's 3D, Image, Log and Plot panels understand it as it is.

Time. Log times (and every header stamp) count from a fixed epoch, ``EPOCH_NS``
(2024-01-01T00:00:00Z), not from the wall clock of the export: episode k starts at the epoch
plus the durations of the episodes before it plus a 1 s gap after each; inside an episode
the clock is the sim's, a closed-loop decision coming after the previous decision's flown
points at the sim's ``dt`` (teacher-forced runs: the dataset's step timestamps). So decision
j of the first episode is at ``EPOCH_NS`` + (sim points flown before it) x ``dt``.

The MCAP header's profile is ``PROFILE`` ("foxglove"): the file is not ROS, and Foxglove's
panels switch to ROS conventions only for the registered profiles "ros1" and "ros2".

Topics (frame ``world`` is ENU, metres; frame ``drone`` is the heading frame of the drone):

====================  =========================  ==============================================
topic                 schema                     one message per
====================  =========================  ==============================================
/tf                   foxglove.FrameTransform    sim point (closed-loop) or decision: world->drone
/drone/pose           foxglove.PoseInFrame       decision: true pose (steps.parquet position, yaw)
/drone/estimate       foxglove.PoseInFrame       decision: position the model was given
/drone/waypoints      foxglove.PosesInFrame      decision: the K predicted waypoints, frame drone
/paths/flown          foxglove.PosesInFrame      episode (at its start): the executed path
/paths/estimated      foxglove.PosesInFrame      episode (at its start): the estimated positions
/scene                foxglove.SceneUpdate       episode start: reference, flown and estimated
                                                 lines, target and start markers (the previous
                                                 episode's entities deleted); stop: a marker
/map/terrain          foxglove.Grid              episode start: the scene's height grid (field
                                                 ``height``, metres, float32) around the episode
/map/buildings        foxglove.SceneUpdate       episode start: the structures standing in that
                                                 window, one entity of cubes per building
/map/landmarks        foxglove.SceneUpdate       episode start: every landmark of the scene (a
                                                 cylinder and its name) and the target object
/views/rgb            foxglove.RawImage          shown decision: the views' colour channel
/views/depth          foxglove.RawImage          shown decision: the views' ray depths, turbo
/views/semantic       foxglove.RawImage          shown decision: the semantic channels, coolwarm
/hints                foxglove.Log               decision with a hint: the hint word
/events               foxglove.Log               episode start (instruction), stop (reason, NE)
====================  =========================  ==============================================

The map and the views need the dataset's scenes (synth datasets have them); the views are
rendered again by the renderer closed-loop eval uses, at the run's decision poses with the
dataset's noise keys, so they are what the model saw (see :mod:`nkbench.report.mcap_world`
for how features become images and how buildings are recovered from the height grid). Each
map message replaces the previous one (a SceneUpdate deleting all, a Grid), and every
episode carries its own, so seeking anywhere shows that episode's map.

The file also carries MCAP metadata ``nkbench.run`` (run.json's identity fields) and one
``nkbench.episode.<i>`` record per episode (id, time range, metrics). With ``layout``, a
Foxglove layout (``<file stem>.layout.json``, :mod:`nkbench.report.foxglove_layout`) is
written next to the file. The messages are built by :mod:`nkbench.report.foxglove_messages`,
the map and views by :mod:`nkbench.report.mcap_world_messages`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nkbench._version import __version__
from nkbench.atomic import atomic_path
from nkbench.errors import ReportError, already_exists
from nkbench.outputs import output_guard
from nkbench.report.foxglove_messages import MessageBuilder
from nkbench.report.mcap_world_messages import WorldMessages
from nkbench.report.runs import Run, load_run, resolve_dataset

NS = 1_000_000_000
# The timeline's origin: 2024-01-01T00:00:00Z (a fixed date, so two exports of a run agree).
EPOCH_NS = 1_704_067_200 * NS
EPISODE_GAP_S = 1.0
PROFILE = "foxglove"
# The map around an episode: its paths' bounding box plus this margin (the renderer sees
# objects to 100 m).
MAP_MARGIN_M = 150.0
TOPICS = (
    "/tf",
    "/drone/pose",
    "/drone/estimate",
    "/drone/waypoints",
    "/paths/flown",
    "/paths/estimated",
    "/scene",
    "/map/terrain",
    "/map/buildings",
    "/map/landmarks",
    "/views/rgb",
    "/views/depth",
    "/views/semantic",
    "/hints",
    "/events",
)
MAP_TOPICS = ("/map/terrain", "/map/buildings", "/map/landmarks")
VIEW_TOPICS = ("/views/rgb", "/views/depth", "/views/semantic")


@dataclass
class McapExportResult:
    """What :func:`export_mcap` wrote."""

    out: Path
    episodes: int
    messages: dict[str, int]
    duration_s: float
    notes: list[str] = field(default_factory=list)
    layout: Path | None = None
    size_bytes: int = 0


def _decision_times(steps: Any, mode: str, dt: float, ds_times: np.ndarray | None) -> np.ndarray:
    """Seconds from the episode start of each decision."""
    n = len(steps)
    if mode == "closed-loop" and "flown" in steps.columns:
        counts = np.array([0 if f is None else len(f) for f in steps["flown"]], dtype=np.float64)
        return np.concatenate([[0.0], np.cumsum(counts[:-1])]) * dt
    if ds_times is not None and len(ds_times) >= n:
        t = np.asarray(ds_times[:n], dtype=np.float64)
        return t - t[0]
    return np.arange(n, dtype=np.float64)


def export_mcap(
    run: Path | str,
    out: Path | str,
    *,
    dataset: Path | str | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
    episodes: Sequence[int] | None = None,
    view_every: int = 1,
    map_margin_m: float = MAP_MARGIN_M,
    layout: bool = False,
) -> McapExportResult:
    """Write ``run`` as one MCAP file with Foxglove schemas (see the module docstring).

    Args:
        run: Run directory written by ``nkbench eval``.
        out: The ``.mcap`` file to write (written to a temporary name, then renamed).
        dataset: The run's dataset, when run.json's dataset.path does not resolve; its
            reference paths, targets, instructions and scenes go into the file.
        overwrite: Replace an existing ``out`` (and layout).
        progress: Called with (episodes done, total).
        episodes: The run's episode indices to export (default: all, in run order).
        view_every: Draw the views of every n-th decision of each episode (1: all, the
            default; 0: none).
        map_margin_m: The map around an episode reaches this far beyond its paths.
        layout: Also write a Foxglove layout, ``<out stem>.layout.json``, next to ``out``.

    Raises:
        ReportError: unreadable run, missing dataset, unknown episodes, ``out`` exists.
    """
    if view_every < 0:
        raise ReportError(f"view_every must be 0 (no views) or more, not {view_every}")
    if not map_margin_m >= 0:
        raise ReportError(f"map_margin_m must be 0 or more, not {map_margin_m}")
    # The guard names the file on a full disk (an fh.write's OSError carries no file name)
    # and holds the output's lock; the file itself is written through atomic_path.
    with output_guard(out):
        res = _write_mcap(
            run,
            out,
            dataset=dataset,
            overwrite=overwrite,
            progress=progress,
            episodes=episodes,
            view_every=view_every,
            map_margin_m=map_margin_m,
            layout=layout,
        )
    if layout:
        from nkbench.report.foxglove_layout import write_layout

        res.layout = write_layout(layout_path(out), overwrite=overwrite)
    return res


def layout_path(out: Path | str) -> Path:
    """Where ``layout=True`` writes the layout of the file ``out``."""
    out = Path(out)
    return out.with_name(out.stem + ".layout.json")


def _write_mcap(
    run: Path | str,
    out: Path | str,
    *,
    dataset: Path | str | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
    episodes: Sequence[int] | None = None,
    view_every: int = 1,
    map_margin_m: float = MAP_MARGIN_M,
    layout: bool = False,
) -> McapExportResult:
    """export_mcap without its guard."""
    from mcap_protobuf.writer import Writer

    r: Run = load_run(Path(run))
    out = Path(out)
    targets = [out] + ([layout_path(out)] if layout else [])
    for p in targets:
        if p.exists() and not overwrite:
            raise ReportError(already_exists(p))
        if p.exists() and p.is_dir():
            raise ReportError(f"{p}: is a directory; --out names the .mcap file to write")
    ds = resolve_dataset(r, dataset, strict=True)
    b = MessageBuilder()
    steps = r.steps()
    by_ep = dict(tuple(steps.groupby("episode_index", sort=True)))
    meta = ds.episodes().set_index("episode_index")
    dt = float(r.meta["sim"].get("config", {}).get("dt", 0.1))
    notes: list[str] = []
    eps = r.episodes
    if episodes is not None:
        wanted = [int(e) for e in episodes]
        known = set(int(e) for e in eps["episode_index"])
        missing = [e for e in wanted if e not in known]
        if missing:
            raise ReportError(
                f"{r.path}: the run has no episode {missing[0]} (its episode indices: "
                f"{', '.join(str(e) for e in sorted(known)[:12])}{' ...' if len(known) > 12 else ''})"
            )
        eps = eps[eps["episode_index"].isin(wanted)]
    world = None
    if ds.has_scenes and len(eps):
        world = WorldMessages(b, r, ds, meta, eps["episode_index"], notes)
    else:
        notes.append("the dataset has no scenes: no map and no views")
    counts = {t: 0 for t in TOPICS}
    t0 = 0.0
    n_eps = len(eps)
    with atomic_path(out) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, profile=PROFILE)
        w.add_metadata(
            "nkbench.run",
            {
                "nkbench_version": __version__,
                # The run folder's name, not its absolute path: the file is shared, the local
                # folder layout is nobody else's business (and differs on every machine).
                "run": r.path.resolve().name,
                "method": r.method,
                "model": str(r.meta["model"].get("name")),
                "split": r.split,
                "level": r.level,
                "mode": r.mode,
                "localization": str(r.meta.get("localization")),
                "stop_policy": str(r.meta.get("stop_policy")),
                "seed": str(r.meta.get("seed")),
                "sim": str(r.meta["sim"].get("name")),
                "dataset_fingerprint": r.fingerprint,
                "frames": "world: ENU metres; drone: heading frame (yaw only)",
                "time_epoch": "2024-01-01T00:00:00Z",  # EPOCH_NS
                "view_every": str(view_every),
            },
        )
        prev_ids: list[str] = []
        for done, ep in enumerate(eps.itertuples(index=False)):
            i = int(ep.episode_index)
            if i not in by_ep:
                raise ReportError(f"{r.path}: steps.parquet has no rows for episode {i}")
            st = by_ep[i].sort_values("step")
            msgs, end, prev_ids = _episode_messages(
                b, r, ds, meta, i, ep, st, t0, dt, prev_ids, world, view_every, map_margin_m
            )
            msgs.sort(key=lambda m: m[0])
            for t_ns, topic, msg in msgs:
                w.write_message(topic, msg, log_time=t_ns, publish_time=t_ns)
                counts[topic] += 1
            w.add_metadata(
                f"nkbench.episode.{i}",
                {
                    "episode_id": str(ep.episode_id),
                    "start_ns": str(EPOCH_NS + int(round(t0 * NS))),
                    "end_ns": str(EPOCH_NS + int(round(end * NS))),
                    "steps": str(len(st)),
                    **{
                        k: f"{float(getattr(ep, k)):.6g}"
                        for k in ("ne", "sr", "osr", "spl", "ndtw", "ade", "fde")
                        if hasattr(ep, k) and getattr(ep, k) is not None
                    },
                },
            )
            t0 = end + EPISODE_GAP_S
            if progress is not None:
                progress(done + 1, n_eps)
        w.finish()
    if r.mode != "closed-loop":
        notes.append("teacher-forced run: /tf moves at decision rate (no sim points)")
    return McapExportResult(
        out, n_eps, counts, max(t0 - EPISODE_GAP_S, 0.0), notes, size_bytes=out.stat().st_size
    )


def _episode_messages(
    b: MessageBuilder,
    r: Run,
    ds: Any,
    meta: Any,
    i: int,
    ep: Any,
    st: Any,
    t0: float,
    dt: float,
    prev_ids: list[str],
    world: WorldMessages | None = None,
    view_every: int = 1,
    map_margin_m: float = MAP_MARGIN_M,
) -> tuple[list[tuple[int, str, Any]], float, list[str]]:
    """All messages of one episode as (log time ns, topic, message); its end time in s from
    the epoch."""
    pos = np.stack(st["position"].to_numpy()).astype(np.float64)
    est = np.stack(st["est_position"].to_numpy()).astype(np.float64)
    yaw = st["yaw"].to_numpy(np.float64)
    k = len(st["waypoints"].iloc[0]) // 3
    ds_times = None
    if r.mode != "closed-loop":
        ds_times = ds.load_episodes([i])[0].timestamps
    rel = _decision_times(st, r.mode, dt, ds_times)
    times = t0 + rel
    ns = EPOCH_NS + np.round(times * NS).astype(np.int64)
    msgs: list[tuple[int, str, Any]] = []
    # The executed path: the first decision's position, then every sim point flown.
    flown_pts, flown_yaw, flown_ns = [pos[0]], [yaw[0]], [int(ns[0])]
    has_flown = r.mode == "closed-loop" and "flown" in st.columns
    if has_flown:
        for j, (fl, fy) in enumerate(zip(st["flown"], st["flown_yaw"], strict=True)):
            if fl is None or len(fl) == 0:
                continue
            pts = np.stack(fl).astype(np.float64)
            flown_pts += list(pts)
            flown_yaw += list(np.asarray(fy, dtype=np.float64))
            flown_ns += [int(ns[j] + round((m + 1) * dt * NS)) for m in range(len(pts))]
    flown_pts_a = np.array(flown_pts)
    flown_yaw_a = np.array(flown_yaw)
    end_ns = flown_ns[-1] if has_flown else int(ns[-1])
    # /tf: world -> drone at every executed point (decision rate without a sim trace).
    if has_flown:
        for t, p, y in zip(flown_ns, flown_pts_a, flown_yaw_a, strict=True):
            msgs.append((t, "/tf", b.transform(t, p, y)))
    else:
        for t, p, y in zip(ns, pos, yaw, strict=True):
            msgs.append((int(t), "/tf", b.transform(int(t), p, y)))
    # Per decision: poses, waypoints, the paths so far, the hint.
    # The run stores the estimated position only; the estimate is drawn with the true yaw.
    est_yaw = yaw
    for j in range(len(st)):
        t = int(ns[j])
        msgs.append((t, "/drone/pose", b.pose_in_frame(t, "world", pos[j], yaw[j])))
        msgs.append((t, "/drone/estimate", b.pose_in_frame(t, "world", est[j], est_yaw[j])))
        wp = np.asarray(st["waypoints"].iloc[j], dtype=np.float64).reshape(k, 3)
        # Waypoints are positions; their orientation is the heading frame's own (identity).
        msgs.append((t, "/drone/waypoints", b.poses(t, "drone", wp, np.zeros(k))))
        h = st["hint"].iloc[j]
        if h is not None and not (isinstance(h, float) and math.isnan(h)):
            msgs.append((t, "/hints", b.log(t, "hint", str(h))))
    # The whole paths, once per episode at its start (Foxglove keeps the last message shown).
    t_start = int(ns[0])
    msgs.append((t_start, "/paths/flown", b.poses(t_start, "world", flown_pts_a, flown_yaw_a)))
    msgs.append((t_start, "/paths/estimated", b.poses(t_start, "world", est, est_yaw)))
    # Events: start (instruction) and stop (reason and metrics).
    instruction = str(meta.at[i, "instruction"] or "") if "instruction" in meta.columns else ""
    msgs.append(
        (int(ns[0]), "/events", b.log(int(ns[0]), "start", f"{ep.episode_id}: {instruction}"))
    )
    reason = getattr(ep, "stop_reason", None) or "end"
    ne = getattr(ep, "ne", None)
    sr = getattr(ep, "sr", None)
    stop_text = f"{ep.episode_id}: stop ({reason})"
    if ne is not None and np.isfinite(ne):
        stop_text += f", NE {float(ne):.1f} m, SR {float(sr):.0f}"
    msgs.append((end_ns, "/events", b.log(end_ns, "stop", stop_text)))
    # /scene: the episode's lines and markers, one update at the start and one at the stop.
    ref = ds.reference_path(i)
    target = meta.at[i, "target_position"] if "target_position" in meta.columns else None
    life_ns = end_ns - int(ns[0]) + int(EPISODE_GAP_S * NS)
    m = b.m
    ep_id = str(ep.episode_id)

    def entity(name: str, t: int, **prims: Any) -> Any:
        e = m["SceneEntity"](frame_id="world", id=f"{ep_id}/{name}", frame_locked=False, **prims)
        e.timestamp.FromNanoseconds(t)
        e.lifetime.FromNanoseconds(life_ns)
        return e

    start_entities = [
        entity("reference", int(ns[0]), lines=[b.line(ref, "reference", 3.0)]),
        entity("flown", int(ns[0]), lines=[b.line(flown_pts_a, "flown", 2.0)]),
        entity("estimated", int(ns[0]), lines=[b.line(est, "estimated", 1.5)]),
        entity(
            "start",
            int(ns[0]),
            spheres=[b.sphere(pos[0], "start", 2.0)],
            texts=[b.text(pos[0], instruction[:80])],
        ),
    ]
    if target is not None and not (isinstance(target, float) and np.isnan(target)):
        tp = np.asarray(target, dtype=np.float64).reshape(3)
        start_entities.append(
            entity(
                "target",
                int(ns[0]),
                spheres=[b.sphere(tp, "target", 4.0)],
                texts=[b.text(tp, str(meta.at[i, "target_category"] or "target"))],
            )
        )
    deletions = []
    for old in prev_ids:
        d = m["SceneEntityDeletion"](type=0, id=old)  # MATCHING_ID
        d.timestamp.FromNanoseconds(int(ns[0]))
        deletions.append(d)
    up = m["SceneUpdate"](deletions=deletions, entities=start_entities)
    msgs.append((int(ns[0]), "/scene", up))
    stop_entities = [
        entity("stop", end_ns, spheres=[b.sphere(flown_pts_a[-1], "stop", 2.5)]),
    ]
    msgs.append((end_ns, "/scene", m["SceneUpdate"](entities=stop_entities)))
    ids = [e.id for e in start_entities + stop_entities]
    if world is not None:
        parts = [ref, flown_pts_a, est, pos[:1]]
        if target is not None and not (isinstance(target, float) and np.isnan(target)):
            parts.append(np.asarray(target, dtype=np.float64).reshape(1, 3))
        msgs += world.map_messages(t_start, i, np.concatenate(parts), map_margin_m)
        msgs += world.view_messages(i, st, ns, view_every)
    return msgs, (end_ns - EPOCH_NS) / NS, ids


def read_mcap_summary(path: Path | str) -> dict[str, Any]:
    """Topics, schema names and message counts of an MCAP file (for the CLI's --json)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        raise ReportError(f"{path}: MCAP has no summary section")
    stats = summary.statistics
    return {
        "topics": {
            ch.topic: {
                "schema": summary.schemas[ch.schema_id].name,
                "encoding": ch.message_encoding,
                "messages": (stats.channel_message_counts.get(cid, 0) if stats else None),
            }
            for cid, ch in summary.channels.items()
        },
        "messages": stats.message_count if stats else None,
    }
