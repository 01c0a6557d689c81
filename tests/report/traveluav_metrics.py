"""An independent re-implementation of TravelUAV's result analysis, for tests only.

It follows the conventions of TravelUAV's metric script: the trajectory folders of one
analysis directory; SR = share of ``success_*`` folders; OSR = share of ``success_*`` or
``oracle_*`` folders (a success counts as an oracle success); NE = distance from the last
logged position to the last point of the reference ``trajectory_raw_detailed``; SPL on
successes with L = reference length - 20 m, L / max(L, flown length) clipped at 0; Easy /
Hard by reference length <= 250 m / > 250 m. It reads only the exported folders (no nkbench
imports), so it checks the exporter and nkbench's metric conventions at once.
"""

from __future__ import annotations

import json
import math
import os
import re

SUCCESS_RADIUS_M = 20.0
EASY_MAX_M = 250.0


def _load(path: str):
    with open(path) as f:
        return json.load(f)


def _frame_number(name: str) -> int:
    return int(re.search(r"\d+", name).group())


def _dist(a, b) -> float:
    return math.sqrt(sum((float(x) - float(y)) ** 2 for x, y in zip(a, b, strict=True)))


def _length(points) -> float:
    return sum(_dist(points[i], points[i + 1]) for i in range(len(points) - 1))


def _reference(traj_path: str) -> list:
    ori = _load(os.path.join(traj_path, "ori_info.json"))
    merged = _load(os.path.join(ori["ori_traj_dir"], "merged_data.json"))
    return [p["position"] for p in merged["trajectory_raw_detailed"]]


def _positions(traj_path: str) -> list:
    log_dir = os.path.join(traj_path, "log")
    names = sorted((n for n in os.listdir(log_dir) if n.endswith(".json")), key=_frame_number)
    return [_load(os.path.join(log_dir, n))["sensors"]["state"]["position"] for n in names]


def trajectory_dirs(path: str, path_type: str) -> list[str]:
    dirs = sorted(d for d in os.listdir(path) if os.path.isdir(os.path.join(path, d)))
    dirs = [d for d in dirs if "record" not in d and "dino" not in d]
    if path_type == "full":
        return dirs
    out = []
    for d in dirs:
        length = _length(_reference(os.path.join(path, d)))
        if (path_type == "easy" and length <= EASY_MAX_M) or (
            path_type == "hard" and length > EASY_MAX_M
        ):
            out.append(d)
    return out


def analyze(root_dir: str, analysis_item: str, path_type: str) -> dict[str, float]:
    """NE (m), SR, OSR, SPL (%) and the episode count of one path type (full / easy / hard)."""
    path = os.path.join(root_dir, analysis_item)
    dirs = trajectory_dirs(path, path_type)
    if not dirs:
        return {"n": 0}
    ne, spl = [], []
    success = [d.startswith("success_") for d in dirs]
    oracle = [d.startswith("success_") or d.startswith("oracle_") for d in dirs]
    for d, ok in zip(dirs, success, strict=True):
        traj = os.path.join(path, d)
        pos, ref = _positions(traj), _reference(traj)
        ne.append(_dist(ref[-1], pos[-1]))
        if not ok:
            spl.append(0.0)
            continue
        ell = _length(ref) - SUCCESS_RADIUS_M
        pred = _length(pos)
        spl.append(max(ell / max(ell, pred), 0.0) if max(ell, pred) > 0 else 0.0)
    n = len(dirs)
    return {
        "n": n,
        "NE": sum(ne) / n,
        "SR": 100.0 * sum(success) / n,
        "OSR": 100.0 * sum(oracle) / n,
        "SPL": 100.0 * sum(spl) / n,
    }
