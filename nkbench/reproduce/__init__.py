"""``nkbench reproduce``: the paper's whole protocol as one declarative plan.

    plan = load_plan("examples/plans/tiny.toml")
    graph = expand_plan(plan)                 # synth -> train -> eval -> report jobs
    summary = reproduce(plan, "out/tiny")     # cached, resumable; local processes or Ray

Plan format, job store layout and findings: data_specs/reproduce.md.
"""

from __future__ import annotations

from pathlib import Path

from nkbench.reproduce.cost import Estimate, estimate
from nkbench.reproduce.jobs import Job, JobGraph, expand_plan, job_id
from nkbench.reproduce.plan import load_plan, parse_plan
from nkbench.reproduce.plan_types import Plan, PlanError
from nkbench.reproduce.scheduler import Reporter, RunSummary, run_graph
from nkbench.reproduce.store import VOLATILE_KEYS, execute_job, read_done


def reproduce(
    plan: Plan | str | Path,
    out: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    reporter: Reporter | None = None,
) -> RunSummary:
    """Run a plan into the job store ``out`` (finished jobs are skipped).

    Args:
        plan: A :class:`Plan` or the path of a plan file.
        out: Store directory (shared by all nodes for a Ray cluster).
        backend: ``local`` (a process pool) or ``ray``.
        workers: Local processes / CPUs of a local Ray instance (default: the cores).
        address: Ray cluster to join (``auto``); without it a local instance starts.
        reporter: Progress callback, see :func:`run_graph`.
    """
    p = plan if isinstance(plan, Plan) else load_plan(plan)
    return run_graph(p, expand_plan(p), out, backend, workers, address, reporter)


__all__ = [
    "VOLATILE_KEYS",
    "Estimate",
    "Job",
    "JobGraph",
    "Plan",
    "PlanError",
    "Reporter",
    "RunSummary",
    "estimate",
    "execute_job",
    "expand_plan",
    "job_id",
    "load_plan",
    "parse_plan",
    "read_done",
    "reproduce",
    "run_graph",
]
