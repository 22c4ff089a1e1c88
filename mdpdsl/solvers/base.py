"""The backend interface: what every solver backend implements and returns.

A backend turns a :class:`~mdpdsl.model.CompiledModel` (or, for streaming
backends, a resolved :class:`~mdpdsl.ir.ModelIR` it builds layer by layer)
into a :class:`~mdpdsl.policy.Policy`.  Backends never parse; the compiler
never solves.  Third-party backends register through the ``mdpdsl.backends``
entry-point group: the entry point names a :class:`Backend` subclass or
instance; :mod:`mdpdsl.solvers.registry` keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ..ir import ModelIR
from ..model import CompiledModel
from ..policy import Policy

__all__ = ["Backend", "SolveOptions", "make_policy"]


@dataclass
class SolveOptions:
    """Options common to backends; ``None`` means "the backend's default".

    Attributes
    ----------
    tol:
        Exact iterative backends: the stopping tolerance (its meaning is stated
        in the policy's ``guarantee``).
    max_iter:
        Iteration cap (sweeps; episodes for model-free learners).
    seed:
        Random seed (model-free learners).
    progress:
        ``progress(done, total)`` callback.
    extra:
        Backend-specific options (e.g. ``alpha``, ``epsilon`` for TD learners).
    """

    tol: Optional[float] = None
    max_iter: Optional[int] = None
    seed: int = 0
    progress: Optional[Callable[[float, float], None]] = None
    extra: dict = field(default_factory=dict)


class Backend:
    """Base class of solver backends.

    Subclasses set :attr:`name` and :attr:`summary` and implement
    :meth:`solve_model`; streaming backends also implement :meth:`solve_ir`.
    """

    name: str = ""
    summary: str = ""
    exact: bool = True
    streaming: bool = False

    def unsupported(self, model: CompiledModel) -> Optional[str]:
        """Why this backend cannot solve ``model`` (``None`` if it can)."""
        return None

    def solve_model(self, model: CompiledModel, opts: SolveOptions) -> Policy:  # pragma: no cover - abstract
        raise NotImplementedError

    def solve_ir(self, model_ir: ModelIR, opts: SolveOptions) -> Policy:  # pragma: no cover - abstract
        raise NotImplementedError


def make_policy(model: CompiledModel, values, actions, *, backend: str, iterations: int, residual: float,
                converged: bool, guarantee: str, error_bound, seconds: float, info=None) -> Policy:
    """Wrap solver output in a :class:`Policy` carrying the model's codec and initial distribution."""
    acts = np.asarray(actions)
    dtype = np.int8 if model.n_actions < 127 else (np.int16 if model.n_actions < 32767 else np.int32)
    return Policy(
        values=np.asarray(values, dtype=np.float64), actions=acts.astype(dtype, copy=False), backend=backend,
        iterations=int(iterations), residual=float(residual), converged=bool(converged), guarantee=guarantee,
        error_bound=None if error_bound is None else float(error_bound), seconds=float(seconds),
        codec=model.codec, action_names=list(model.action_names), discount=model.discount, model_name=model.name,
        init_index=np.asarray(model.init_index), init_prob=np.asarray(model.init_prob),
        init_defaults=model.init_defaults(), info=dict(info or {}),
    )
