"""``nkbench eval`` as a library: ``evaluate(EvalConfig(...)) -> run directory``."""

from nkbench.eval.config import EvalConfig
from nkbench.eval.run import evaluate, load_run

__all__ = ["EvalConfig", "evaluate", "load_run"]
