"""``nkbench eval`` as a library: ``evaluate(EvalConfig(...)) -> run directory``."""

from nkbench.eval.caches import EvalCaches
from nkbench.eval.config import EvalConfig, sim_config
from nkbench.eval.provenance import load_run
from nkbench.eval.run import evaluate

__all__ = ["EvalCaches", "EvalConfig", "evaluate", "load_run", "sim_config"]
