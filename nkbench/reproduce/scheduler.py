"""Run a job graph on a backend: skip finished jobs, start ready ones, keep going past failures.

A job is *ready* when every input job is done. Finished jobs (a valid ``done.json``) are
``cached`` and never resubmitted, so a second invocation does no work and a killed one resumes
with the jobs that had not finished. A failed job leaves its traceback in its ``error.log``;
the jobs that depend on it are ``skipped`` and every independent job still runs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nkbench.atomic import write_text as atomic_write
from nkbench.errors import NkbenchError
from nkbench.outputs import output_lock
from nkbench.reproduce.backends import make_backend
from nkbench.reproduce.jobs import Job, JobGraph
from nkbench.reproduce.plan_types import Plan
from nkbench.reproduce.store import link_report, read_done

STATES = ("queued", "running", "done", "cached", "failed", "skipped")


@dataclass
class RunSummary:
    """What a reproduce invocation did."""

    out: Path
    states: dict[str, str]
    seconds: dict[str, float]
    errors: dict[str, dict[str, Any]] = field(default_factory=dict)
    wall_seconds: float = 0.0
    report: Path | None = None

    def count(self, state: str) -> int:
        return sum(s == state for s in self.states.values())

    @property
    def ok(self) -> bool:
        return not self.errors and self.count("skipped") == 0


Reporter = Callable[[JobGraph, dict[str, str], dict[str, float]], None]


def write_plan_record(plan: Plan, graph: JobGraph, store: Path) -> None:
    """``OUT/plan.json``: the plan as read and its expanded jobs."""
    record = {
        "plan": {"name": plan.name, "file": plan.path.name, "raw": plan.raw},
        "jobs": [
            {"id": j.id, "kind": j.kind, "name": j.name, "deps": list(j.deps), "dir": j.dir}
            for j in graph.jobs
        ],
    }
    atomic_write(store / "plan.json", json.dumps(record, indent=2, default=str) + "\n")


def _payload(job: Job, by_id: dict[str, Job]) -> dict[str, Any]:
    return {**job.to_dict(), "dir": job.dir, "inputs": {d: by_id[d].output for d in job.deps}}


def run_graph(
    plan: Plan,
    graph: JobGraph,
    out: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    reporter: Reporter | None = None,
) -> RunSummary:
    """Execute ``graph`` into the store ``out`` and return what happened.

    Args:
        plan: The plan the graph came from (recorded in ``plan.json``).
        graph: Its jobs (:func:`nkbench.reproduce.expand_plan`).
        out: The store directory (created).
        backend: ``local`` or ``ray``.
        workers: Local processes / CPUs of a local Ray instance (default: the cores).
        address: Ray cluster address (``auto``: join the running one).
        reporter: Called as ``reporter(graph, states, started_at)`` whenever a state changes.
    """
    store = Path(out).resolve()
    if store.exists() and not store.is_dir():
        raise NkbenchError(f"{store}: exists and is not a directory")
    # One driver per store: a second one would run the same jobs and delete the first one's
    # in-flight temporary files below.
    with output_lock(store):
        return _run_locked(plan, graph, store, backend, workers, address, reporter)


def _run_locked(
    plan: Plan,
    graph: JobGraph,
    store: Path,
    backend: str,
    workers: int | None,
    address: str | None,
    reporter: Reporter | None,
) -> RunSummary:
    store.mkdir(parents=True, exist_ok=True)
    for tmp in store.glob(".*.tmp-*"):  # left by a driver killed mid-write
        tmp.unlink(missing_ok=True)
    write_plan_record(plan, graph, store)
    by_id = graph.by_id()
    states = {j.id: ("cached" if read_done(store, j) else "queued") for j in graph.jobs}
    started: dict[str, float] = {}
    seconds: dict[str, float] = {}
    errors: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()

    def tell() -> None:
        if reporter is not None:
            reporter(graph, states, started)

    tell()
    if all(s == "cached" for s in states.values()):
        report = link_report(store, graph.final())
        return RunSummary(store, states, seconds, errors, time.perf_counter() - t0, report)
    be = make_backend(backend, str(store), workers, address)
    inflight: dict[Any, str] = {}
    try:
        while True:
            finished = {"done", "cached"}
            for j in graph.jobs:
                if states[j.id] != "queued":
                    continue
                dep_states = [states[d] for d in j.deps]
                if any(s in ("failed", "skipped") for s in dep_states):
                    states[j.id] = "skipped"
                    errors[j.id] = {"error": "an input job failed", "log": None}
            ready = [
                j
                for j in graph.jobs
                if states[j.id] == "queued" and all(states[d] in finished for d in j.deps)
            ]
            for j in ready[: max(be.slots - len(inflight), 0)]:
                handle = be.submit(_payload(j, by_id), j.resources)
                inflight[handle] = j.id
                states[j.id] = "running"
                started[j.id] = time.time()
            tell()
            if not inflight:
                break
            for handle, res in be.wait(list(inflight), timeout=0.5):
                jid = inflight.pop(handle)
                started.pop(jid, None)
                seconds[jid] = float(res.get("seconds", 0.0))
                if res.get("ok"):
                    states[jid] = "cached" if res.get("cached") else "done"
                else:
                    states[jid] = "failed"
                    errors[jid] = {"error": res.get("error"), "log": res.get("log")}
            tell()
    except BaseException:
        be.abort()  # interrupted or failed: running jobs stop now, not when they finish
        raise
    else:
        be.close()
    report = None
    rj = graph.final()
    if states[rj.id] in ("done", "cached"):
        report = link_report(store, rj)
    return RunSummary(store, states, seconds, errors, time.perf_counter() - t0, report)
