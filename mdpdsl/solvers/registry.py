"""The registry of solver backends: built-in ones, ``mdpdsl.backends`` entry-point plugins, and
:func:`solve`, which dispatches a model to a backend by name."""

from __future__ import annotations

import math
import numbers
import threading
from importlib import metadata
from typing import Optional, Union

from ..errors import Diagnostic, MdpdslError, suggest
from ..ir import ModelIR
from ..model import CompiledModel
from ..policy import Policy
from .base import Backend, SolveOptions

__all__ = ["register", "get_backend", "backends", "choose_backend", "solve", "check_options"]


_REGISTRY: dict[str, Backend] = {}
_ENTRY_POINTS_LOADED = False
_BUILTINS_LOADED = False
_LOADING = threading.RLock()


def register(backend: Union[Backend, type]) -> Backend:
    """Add a backend (instance or class) to the registry; returns the instance."""
    inst = backend() if isinstance(backend, type) else backend
    if not inst.name:
        raise ValueError("a backend needs a name")
    _REGISTRY[inst.name] = inst
    return inst


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    with _LOADING:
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
    _load_builtins()
    _load_entry_points()
    return dict(_REGISTRY)


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    with _LOADING:  # low levels are solved from a thread pool: the first callers race here
        if _BUILTINS_LOADED:
            return
        from .builtin import builtin_backends

        for backend in builtin_backends():
            _REGISTRY.setdefault(backend.name, backend())
        _BUILTINS_LOADED = True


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
        ``E800`` unknown backend, ``E801`` the backend cannot handle the model,
        ``E804`` a ``tol`` that is not a finite number > 0, a ``max_iter`` below 1
        or a ``seed`` below 0.
    """
    check_options(tol, max_iter, seed)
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


def check_options(tol, max_iter, seed) -> None:
    """``E804`` unless ``tol`` is ``None`` or finite and > 0, ``max_iter`` ``None`` or >= 1, ``seed`` >= 0."""
    if tol is not None:
        try:
            ok = not isinstance(tol, bool) and math.isfinite(float(tol)) and float(tol) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise MdpdslError(Diagnostic("E804", f"tol must be a finite number > 0, not {tol!r}"))
    for name, value, least in (("max_iter", max_iter, 1), ("seed", seed, 0)):
        if value is None and name == "max_iter":
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
            raise MdpdslError(Diagnostic("E804", f"{name} must be a whole number >= {least}, not {value!r}"))


def _alternative(name: str, model: CompiledModel) -> str:
    if model.clock is not None:
        return "try --backend backward (exact, one pass over the clock layers)"
    return "try --backend vi or --backend pi"
