"""The world of an exported run's episodes as Foxglove messages: each scene's height grid,
its buildings (boxes from :mod:`nkbench.report.mcap_world`) and landmarks, and the views
rendered again at the run's decision poses (scenes loaded once, boxes once per scene)."""

from __future__ import annotations

from typing import Any

import numpy as np

from nkbench.report.foxglove_messages import COLORS, MessageBuilder
from nkbench.report.runs import Run


class WorldMessages:
    """The map and views of a run's episodes: scenes loaded once, boxes once per scene."""

    def __init__(
        self, b: MessageBuilder, r: Run, ds: Any, meta: Any, episodes: Any, notes: list[str]
    ) -> None:
        from nkbench.world import SceneSet, render_config_of

        self.b, self.meta = b, meta
        ids = sorted({str(meta.at[int(i), "scene_id"]) for i in episodes})
        self.scenes = SceneSet.from_dataset(ds, ids)
        self.render_config = render_config_of(ds.info)  # what eval renders with
        self.view_names = ds.view_names
        self._boxes: dict[str, Any] = {}
        self._building_entities: dict[str, list[Any]] = {}
        obs = (r.meta.get("sim") or {}).get("observations", "render")
        self.views = r.mode != "closed-loop" or obs == "render"
        if not self.views:
            notes.append(f"observations {obs!r}: the run saw recorded frames, no views drawn")
        elif "render_seed" not in meta.columns or meta["render_seed"].isna().any():
            self.views = False
            notes.append("the dataset's episodes lack render_seed: no views drawn")

    def boxes(self, scene_id: str) -> Any:
        from nkbench.report.mcap_world import structure_boxes

        if scene_id not in self._boxes:
            sc = self.scenes[scene_id]
            self._boxes[scene_id] = structure_boxes(sc.height, sc.origin, sc.resolution_m)
        return self._boxes[scene_id]

    def _buildings(self, scene_id: str) -> list[Any]:
        """One entity (without its stamp) per building of the scene."""
        if scene_id not in self._building_entities:
            bx, m = self.boxes(scene_id), self.b.m
            order = np.argsort(bx.building, kind="stable")
            cuts = np.searchsorted(bx.building[order], np.arange(bx.n_buildings + 1))
            ents = []
            for k in range(bx.n_buildings):
                rows = order[cuts[k] : cuts[k + 1]]
                top = float(bx.top[rows].max())
                g = 0.45 + 0.4 * min(top / 60.0, 1.0)  # taller is lighter
                color = m["Color"](r=g, g=g, b=g * 1.05, a=0.92)
                cubes = [
                    m["Cube"](
                        pose=self.b.pose(
                            np.array(
                                [
                                    (bx.x0[q] + bx.x1[q]) / 2,
                                    (bx.y0[q] + bx.y1[q]) / 2,
                                    bx.top[q] / 2,
                                ]
                            ),
                            0.0,
                        ),
                        size=m["Vector3"](
                            x=float(bx.x1[q] - bx.x0[q]),
                            y=float(bx.y1[q] - bx.y0[q]),
                            z=float(bx.top[q]),
                        ),
                        color=color,
                    )
                    for q in rows
                ]
                ent = m["SceneEntity"](
                    frame_id="world",
                    id=f"building/{k}",
                    cubes=cubes,
                    metadata=[m["KeyValuePair"](key="top_m", value=f"{top:.1f}")],
                )
                ents.append(ent)
            self._building_entities[scene_id] = ents
        return self._building_entities[scene_id]

    def map_messages(
        self, t_ns: int, i: int, points: np.ndarray, margin_m: float
    ) -> list[tuple[int, str, Any]]:
        """The terrain grid, buildings and landmarks of episode ``i``'s window at ``t_ns``."""
        from nkbench.report.mcap_world import crop_window
        from nkbench.world.embedding import COLORS as NAMED

        b, m = self.b, self.b.m
        sid = str(self.meta.at[i, "scene_id"])
        sc = self.scenes[sid]
        res = sc.resolution_m
        j0, j1, i0, i1 = crop_window(sc.shape, sc.origin, res, points, margin_m)
        sub = np.ascontiguousarray(sc.height[j0:j1, i0:i1], dtype="<f4")
        grid = m["Grid"](
            frame_id="world",
            pose=b.pose(np.array([sc.origin[0] + i0 * res, sc.origin[1] + j0 * res, 0.0]), 0.0),
            column_count=int(sub.shape[1]),
            cell_size=m["Vector2"](x=res, y=res),
            row_stride=int(sub.shape[1]) * 4,
            cell_stride=4,
            fields=[m["PackedElementField"](name="height", offset=0, type=7)],  # FLOAT32
            data=sub.tobytes(),
        )
        b.stamp(grid, t_ns)
        # Buildings touching the window, whole.
        bx = self.boxes(sid)
        x_lo, y_lo = sc.origin[0] + i0 * res, sc.origin[1] + j0 * res
        x_hi, y_hi = sc.origin[0] + i1 * res, sc.origin[1] + j1 * res
        inside = (bx.x1 > x_lo) & (bx.x0 < x_hi) & (bx.y1 > y_lo) & (bx.y0 < y_hi)
        ents = []
        for k in np.unique(bx.building[inside]):
            e = m["SceneEntity"]()
            e.CopyFrom(self._buildings(sid)[int(k)])
            e.timestamp.FromNanoseconds(t_ns)
            ents.append(e)
        delete_all = m["SceneEntityDeletion"](type=1)  # ALL: the previous episode's map
        delete_all.timestamp.FromNanoseconds(t_ns)
        buildings = m["SceneUpdate"](deletions=[delete_all], entities=ents)
        # Landmarks (all of the scene's: they are seen from far) and the target object.
        marks = []
        for q, lm in enumerate(sc.landmarks):
            p = np.asarray(lm["position"], dtype=np.float64)
            h, r = float(lm["height_m"]), float(lm["radius_m"])
            cr, cg, cb = NAMED.get(str(lm.get("color", "")).lower(), NAMED["gray"])
            e = m["SceneEntity"](
                frame_id="world",
                id=f"landmark/{q}",
                cylinders=[
                    m["Cylinder"](
                        pose=b.pose(p + np.array([0.0, 0.0, h / 2]), 0.0),
                        size=m["Vector3"](x=2 * r, y=2 * r, z=h),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=m["Color"](r=cr, g=cg, b=cb, a=0.95),
                    )
                ],
                texts=[b.text(p + np.array([0.0, 0.0, h]), str(lm.get("name", "landmark")))],
                metadata=[m["KeyValuePair"](key="name", value=str(lm.get("name", "")))],
            )
            e.timestamp.FromNanoseconds(t_ns)
            marks.append(e)
        tgt = self._target_object(sc, i)
        if tgt is not None:
            p, r, h, text = tgt
            r_, g_, b_, a_ = COLORS["target_object"]
            e = m["SceneEntity"](
                frame_id="world",
                id="target_object",
                cylinders=[
                    m["Cylinder"](
                        pose=b.pose(p, 0.0),
                        size=m["Vector3"](x=2 * r, y=2 * r, z=h),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=m["Color"](r=r_, g=g_, b=b_, a=a_),
                    )
                ],
                metadata=[m["KeyValuePair"](key="description", value=text)],
            )
            e.timestamp.FromNanoseconds(t_ns)
            marks.append(e)
        delete_marks = m["SceneEntityDeletion"](type=1)
        delete_marks.timestamp.FromNanoseconds(t_ns)
        landmarks = m["SceneUpdate"](deletions=[delete_marks], entities=marks)
        return [
            (t_ns, "/map/terrain", grid),
            (t_ns, "/map/buildings", buildings),
            (t_ns, "/map/landmarks", landmarks),
        ]

    def _target_object(self, sc: Any, i: int) -> tuple[np.ndarray, float, float, str] | None:
        """(centre, radius, height, description) of the scene object at the episode's target."""
        if "target_position" not in self.meta.columns or sc.n_objects == 0:
            return None
        tp = self.meta.at[i, "target_position"]
        if tp is None or (isinstance(tp, float) and np.isnan(tp)):
            return None
        tp = np.asarray(tp, dtype=np.float64).reshape(3)
        d = np.linalg.norm(sc.obj_position[:, :2] - tp[:2], axis=1)
        q = int(np.argmin(d))
        if d[q] > max(float(sc.obj_radius[q]), 1.0):
            return None
        return (
            sc.obj_position[q],
            float(sc.obj_radius[q]),
            float(sc.obj_height[q]),
            (sc.object_description(q)),
        )

    def view_messages(
        self, i: int, st: Any, ns: np.ndarray, every: int
    ) -> list[tuple[int, str, Any]]:
        """The view images of every ``every``-th decision of episode ``i`` (one render call)."""
        from nkbench.report.mcap_world import view_images
        from nkbench.world import render_views
        from nkbench.world.counter_rng import frame_noise_keys

        if not self.views or every <= 0:
            return []
        rows = np.arange(0, len(st), every)
        steps = st["step"].to_numpy(np.int64)[rows]
        pos = np.stack(st["position"].to_numpy()[rows]).astype(np.float64)
        yaw = st["yaw"].to_numpy(np.float64)[rows]
        sid = str(self.meta.at[i, "scene_id"])
        seed = int(self.meta.at[i, "render_seed"])
        # The noise key of (render_seed, decision step), as closed-loop eval renders; the
        # features do not depend on the target (it only feeds the visibility outputs).
        keys = frame_noise_keys(np.full(len(rows), seed), steps)
        sids = np.full(len(rows), sid)
        out = render_views(self.scenes, sids, pos, yaw, keys, None, self.render_config)
        images = view_images(out.features, self.view_names)
        msgs = []
        for kind, arr in images.items():
            topic = f"/views/{kind}"
            _, hgt, wid, _ = arr.shape
            for k, row in enumerate(rows):
                t = int(ns[row])
                msg = self.b.m["RawImage"](
                    frame_id="drone",
                    width=wid,
                    height=hgt,
                    encoding="rgb8",
                    step=wid * 3,
                    data=arr[k].tobytes(),
                )
                msgs.append((t, topic, self.b.stamp(msg, t)))
        return msgs
