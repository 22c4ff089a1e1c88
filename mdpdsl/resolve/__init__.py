"""Stage 2: AST -> checked :class:`mdpdsl.ir.ModelIR`.

Resolves names (with "did you mean" suggestions), applies parameter
overrides, evaluates sets, constant tables and data files, expands families,
``for`` updates and aggregates, inlines formulas, folds constants and checks
types.  Every problem found is collected, so a file's semantic errors are
reported together.

The package's modules follow the resolver's jobs: :mod:`.context` (what the
jobs share), :mod:`.names` (the namespace), :mod:`.declarations`,
:mod:`.tables` and :mod:`.datafiles` (constants), :mod:`.state`,
:mod:`.actions`, :mod:`.rewards`, the expression rules (:mod:`.expressions`,
:mod:`.references`, :mod:`.operators`, :mod:`.sets`), :mod:`.folding`, and
:mod:`.resolver`, which runs the passes in order.
"""

from .declarations import parse_param_value
from .resolver import resolve

__all__ = ["resolve", "parse_param_value"]
