"""Reproducible experiments: the paper's trade-off (Experiments 1 and 2), scaling (Experiment 3) and figures.

The library computes and writes files; the CLI (``mdpdsl experiment ...``,
``mdpdsl render ...``) adds progress bars and summaries.  See
``docs/results.md`` for what each number means and how it was produced.
"""

from .common import policy_value, read_results, start_states
from .scaling import ScalingConfig, run_scaling
from .tradeoff import TradeoffConfig, parse_caps, run_tradeoff

__all__ = ["TradeoffConfig", "run_tradeoff", "ScalingConfig", "run_scaling", "parse_caps", "start_states",
           "policy_value", "read_results"]
