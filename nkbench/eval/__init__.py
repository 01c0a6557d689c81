"""``nkbench eval`` as a library: ``evaluate(EvalConfig(...)) -> run directory``."""

from nkbench.eval.caches import EvalCaches
from nkbench.eval.config import EvalConfig
from nkbench.eval.provenance import load_run
from nkbench.eval.run import evaluate

__all__ = ["EvalCaches", "EvalConfig", "evaluate", "load_run"]
