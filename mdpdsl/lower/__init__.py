"""Stage 3: IR -> :class:`~mdpdsl.model.CompiledModel` (vectorised, sparse).

States are enumerated as mixed-radix codes (clock outermost).  Work proceeds
in *blocks* (:mod:`~mdpdsl.lower.blocks`): contiguous ranges of the outermost
digit, i.e. whole clock layers.  Inside a block every guard, probability,
update and reward is one numpy expression over arrays that are singleton on
every axis the expression does not read (an obstacle map over ``x, y, t``
never touches the tracking axes), broadcast only when the block's transition
triples are materialised (:mod:`~mdpdsl.lower.evaluation`).  Transition rows
are assembled directly in CSR order (state-major: row ``s*A + a``), so no COO
sort is needed (:mod:`~mdpdsl.lower.assembly`).

The same block evaluator serves every build (:mod:`~mdpdsl.lower.builds`):
the full product (default), one clock layer at a time (:func:`iter_layers`,
for streaming solvers), reachable-only (frontier expansion from the initial
distribution, evaluating explicit 1-D batches of states) and checks only
(:func:`validate`).

All model checks happen there, where the values are
(:mod:`~mdpdsl.lower.checks`): updates leaving a domain, probabilities
outside [0, 1] or not summing to 1, non-terminal states without an available
action, a false ``clock`` claim, division by zero and out-of-range table
indices — each reported with an example state.
"""

from .assembly import DenseLayer, Layer
from .blocks import BadState, Block
from .builds import DEFAULT_MAX_STATES, compile_ir, iter_layers, validate
from .checks import PROB_TOLERANCE
from .evaluation import BlockResult
from .lowering import Lowering

__all__ = ["Lowering", "compile_ir", "iter_layers", "validate", "DEFAULT_MAX_STATES", "PROB_TOLERANCE", "Layer",
           "DenseLayer", "Block", "BlockResult", "BadState"]
