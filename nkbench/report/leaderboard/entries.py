"""Leaderboard entries: runs merged into experiments (shards joined, duplicates set aside)."""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import pandas as pd

from nkbench.report.runs import (
    ABLATION_DEFAULTS,
    Run,
)


@dataclass
class Entry:
    """One experiment: one run, or the shards of one run merged."""

    runs: list[Run]
    episodes: pd.DataFrame

    @property
    def first(self) -> Run:
        return self.runs[0]

    @property
    def method(self) -> str:
        return self.first.method

    @property
    def split(self) -> str:
        return self.first.split

    @property
    def level(self) -> str:
        return self.first.level

    @property
    def mode(self) -> str:
        return self.first.mode

    @property
    def protocol(self) -> str:
        return self.first.protocol

    @property
    def key(self) -> str:
        return f"{self.method}|{self.setting_label()}|{self.split}|{self.level}|{self.protocol}"

    def ablation(self) -> dict[str, Any]:
        """Non-default ablation settings (gain / memory / threshold) of this entry."""
        out: dict[str, Any] = {}
        for name, default in ABLATION_DEFAULTS.items():
            v = self.first.setting(name)
            if v is None:
                continue
            if name == "gain":
                if str(v).lower() != "learnable":
                    out[name] = float(v)
            elif not math.isclose(float(v), float(default)):
                out[name] = v
        return out

    def fraction(self) -> float | None:
        f = self.first.setting("fraction")
        return None if f is None else float(f)

    def low_data(self) -> bool:
        """Trained on a data fraction without a full-data initialisation (paper Table 3)."""
        f = self.fraction()
        return f is not None and f < 1.0 and not self.first.setting("init")

    def setting_label(self) -> str:
        parts = [ablation_label(k, v) for k, v in self.ablation().items()]
        if self.low_data():
            parts.append(fraction_label(self.fraction(), pretrained=False))
        return "; ".join(parts)


def ablation_label(name: str, value: Any) -> str:
    """Paper-style label of one ablation value ('K=0.1', 'Learnable', 'M=5', 'sigma=0.3')."""
    if name == "gain":
        return (
            "Learnable"
            if value is None or str(value).lower() == "learnable"
            else f"K={float(value):g}"
        )
    if name == "memory":
        return f"M={int(value)}"
    if name == "threshold":
        return f"sigma={float(value):g}"
    return f"{name}={value}"


def fraction_label(fraction: float | None, pretrained: bool) -> str:
    if fraction is None or fraction >= 1.0:
        return "100% data"
    pct = f"{fraction * 100:g}%"
    return f"{pct} fine-tune" if pretrained else f"{pct} w/o full pretrain"


def merge_runs(runs: list[Run]) -> tuple[list[Entry], list[dict[str, Any]], list[str]]:
    """Group runs of the same experiment; merge disjoint shards, set duplicates aside.

    Returns:
        (entries in input order, duplicate records, warnings)
    """
    groups: OrderedDict[str, list[Run]] = OrderedDict()
    for r in runs:
        groups.setdefault(r.identity(), []).append(r)
    entries: list[Entry] = []
    duplicates: list[dict[str, Any]] = []
    warnings: list[str] = []
    for group in groups.values():
        kept: list[Run] = []
        seen: set[int] = set()
        for r in group:
            idx = set(int(i) for i in r.episodes["episode_index"])
            if kept and idx & seen:
                duplicates.append(
                    {
                        "kept": str(kept[0].path),
                        "dropped": str(r.path),
                        "reason": "same experiment with overlapping episodes (a repeated run)",
                    }
                )
                continue
            kept.append(r)
            seen |= idx
        shards = [r.meta.get("shard") for r in kept]
        if any(shards):
            total = {str(s).split("/")[1] for s in shards if s}
            have = {str(s).split("/")[0] for s in shards if s}
            if len(total) == 1:
                n = int(next(iter(total)))
                missing = sorted(set(str(i) for i in range(n)) - have, key=int)
                # Shards may be numbered 0..n-1 or 1..n; only warn when neither is complete.
                missing1 = sorted(set(str(i) for i in range(1, n + 1)) - have, key=int)
                if missing and missing1:
                    warnings.append(
                        f"{kept[0].method} {kept[0].split} {kept[0].level}: shards "
                        f"{', '.join(missing if len(missing) <= len(missing1) else missing1)} of {n} "
                        "are missing; the row covers only the shards given"
                    )
        df = pd.concat([r.episodes for r in kept], ignore_index=True)
        df = df.sort_values("episode_index").reset_index(drop=True)
        entries.append(Entry(runs=kept, episodes=df))
    return entries, duplicates, warnings
