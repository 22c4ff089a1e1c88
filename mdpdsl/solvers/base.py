"""The backend interface and registry.

A backend turns a :class:`~mdpdsl.model.CompiledModel` (or, for streaming
backends, a resolved :class:`~mdpdsl.ir.ModelIR` it builds layer by layer)
into a :class:`~mdpdsl.policy.Policy`.  Backends never parse; the compiler
never solves.  Third-party backends register through the ``mdpdsl.backends``
entry-point group: the entry point names a :class:`Backend` subclass or
instance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib import metadata
from typing import Callable, Optional, Union

import numpy as np

from ..errors import Diagnostic, MdpdslError, suggest
from ..ir import ModelIR
from ..model import CompiledModel
from ..policy import Policy

__all__ = ["Backend", "SolveOptions", "register", "get_backend", "backends", "solve", "make_policy"]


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


_REGISTRY: dict[str, Backend] = {}
_ENTRY_POINTS_LOADED = False


def register(backend: Union[Backend, type]) -> Backend:
    """Add a backend (instance or class) to the registry; returns the instance."""
    inst = backend() if isinstance(backend, type) else backend
    if not inst.name:
        raise ValueError("a backend needs a name")
    _REGISTRY[inst.name] = inst
    return inst


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    try:
        eps = metadata.entry_points(group="mdpdsl.backends")
    except Exception:  # pragma: no cover - broken metadata
        return
    for ep in eps:
        try:
            register(ep.load())
        except Exception as exc:  # a broken plugin must not break mdpdsl
            _BROKEN[ep.name] = f"{type(exc).__name__}: {exc}"


_BROKEN: dict[str, str] = {}


def backends() -> dict[str, Backend]:
    """All registered backends by name (built-in and entry-point plugins)."""
    from . import builtin  # noqa: F401  (registers the built-in backends)

    _load_entry_points()
    return dict(_REGISTRY)


def get_backend(name: str) -> Backend:
    """The backend called ``name``; ``MdpdslError`` (E800) with suggestions if unknown."""
    reg = backends()
    if name in reg:
        return reg[name]
    notes = [f"available backends: {', '.join(sorted(reg))}"]
    if name in _BROKEN:
        notes.insert(0, f"the plugin '{name}' failed to load: {_BROKEN[name]}")
    raise MdpdslError(Diagnostic("E800", f"unknown backend '{name}'", hint=suggest(name, reg), notes=tuple(notes)))


def choose_backend(model: Union[CompiledModel, ModelIR]) -> str:
    """The default backend: exact backward induction when the model has a clock, else ``vi``."""
    has_clock = model.clock is not None
    return "backward" if has_clock else "vi"


def solve(model: Union[CompiledModel, ModelIR], backend: str = "auto", *, tol: Optional[float] = None,
          max_iter: Optional[int] = None, seed: int = 0, progress=None, **extra) -> Policy:
    """Solve a model with a named backend.

    Parameters
    ----------
    model:
        A compiled model, or (for streaming backends such as ``backward``) a
        resolved model IR that is then built one clock layer at a time.
    backend:
        Backend name, or ``"auto"``: ``backward`` when the model has a clock, ``vi`` otherwise.
    tol, max_iter, seed, progress:
        See :class:`SolveOptions`.
    **extra:
        Backend-specific options.

    Raises
    ------
    MdpdslError
        ``E800`` unknown backend, ``E801`` the backend cannot handle the model.
    """
    if backend == "auto":
        backend = choose_backend(model)
    b = get_backend(backend)
    opts = SolveOptions(tol=tol, max_iter=max_iter, seed=seed, progress=progress, extra=extra)
    if isinstance(model, ModelIR):
        if b.streaming:
            return b.solve_ir(model, opts)
        from ..lower import compile_ir

        model = compile_ir(model)
    reason = b.unsupported(model)
    if reason:
        raise MdpdslError(Diagnostic("E801", f"backend '{b.name}' cannot solve this model: {reason}",
                                     hint=_alternative(b.name, model)))
    return b.solve_model(model, opts)


def _alternative(name: str, model: CompiledModel) -> str:
    if model.clock is not None:
        return "try --backend backward (exact, one pass over the clock layers)"
    return "try --backend vi or --backend pi"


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


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        return False
