"""Exact backends: ``vi``, ``gs``, ``numba``, ``backward`` and ``pi``.

Stopping rules (stated in each policy's ``guarantee``):

- ``vi`` / ``numba`` — synchronous value iteration; stop when the a-priori
  bound ``gamma / (1 - gamma) * max|V_k - V_{k-1}|`` on ``max|V_k - V*|`` is at
  most ``tol`` (default ``1e-8``), or at a fixed point.
- ``gs`` — Gauss–Seidel sweeps in state-index order, in place, with the
  reference implementation's rule: stop when a sweep changes no value by
  ``tol`` or more (default ``1e-3``, DiscreteValueIteration.jl's ``belres``)
  or after ``max_iter`` sweeps (default 100).  The greedy action is recorded
  during the last sweep, as the reference does, so capped runs reproduce the
  reference's capped policies.
- ``backward`` — exact backward induction over clock layers, one pass.
- ``pi`` — policy iteration with sparse LU solves; stops when the policy is stable.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import Diagnostic, MdpdslError
from ..ir import ModelIR
from ..model import CompiledModel
from .base import Backend, SolveOptions, make_policy


def error_bound(gamma: float, residual: float) -> Optional[float]:
    """The a-priori bound on ``|V - V*|`` after a sweep with max change ``residual`` (``None`` when ``gamma = 1``)."""
    if residual == 0.0:
        return 0.0
    if gamma < 1.0:
        return gamma / (1.0 - gamma) * residual
    return None


def vi_guarantee(gamma: float, residual: float, converged: bool, tol) -> tuple[str, Optional[float]]:
    """The text a value-iteration policy states as its guarantee, and its error bound."""
    b = error_bound(gamma, residual)
    if residual == 0.0:
        return "exact (fixed point reached)", 0.0
    if b is None:
        txt = f"residual {residual:.3g} (discount 1: no a-priori error bound)"
    else:
        txt = f"|V - V*| <= {b:.3g}"
    if not converged:
        txt = "iteration cap reached; " + txt
    return txt, b


def _iterate(sweep, gamma: float, tol: float, max_iter: int, progress, done=None):
    """Run ``sweep() -> residual`` until ``done(residual)``; by default until the error bound
    (or, for discount 1, the residual) is within ``tol``."""
    if done is None:
        def done(residual):
            b = error_bound(gamma, residual)
            return residual == 0.0 or (b is not None and b <= tol) or (b is None and residual <= tol)
    residual, it, converged = np.inf, 0, False
    for it in range(1, max_iter + 1):
        residual = sweep()
        if progress is not None:
            progress(it, max_iter)
        if done(residual):
            converged = True
            break
    return it, residual, converged


class ValueIteration(Backend):
    name = "vi"
    summary = "synchronous value iteration on scipy sparse matrices (Jacobi); stops on an error bound"

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        t0 = time.perf_counter()
        tol = 1e-8 if opts.tol is None else opts.tol
        max_iter = 100_000 if opts.max_iter is None else opts.max_iter
        S, A, gamma = model.n_states, model.n_actions, model.discount
        P, R, mask = model.P, model.R, model.mask
        no_action = ~mask.any(axis=1)
        Rm = np.where(mask, R, -np.inf)
        state = {"V": np.zeros(S), "pol": np.full(S, -1, dtype=np.int64)}
        rows = np.arange(S)

        def sweep():
            Q = Rm + gamma * (P @ state["V"]).reshape(S, A)
            pol = np.argmax(Q, axis=1)
            Vn = Q[rows, pol]
            Vn[no_action] = 0.0
            res = float(np.max(np.abs(Vn - state["V"]))) if S else 0.0
            state.update(V=Vn, pol=pol)
            return res

        it, residual, converged = _iterate(sweep, gamma, tol, max_iter, opts.progress)
        V, pol = state["V"], state["pol"]
        pol = np.where(no_action, -1, pol)
        guarantee, bound = vi_guarantee(gamma, residual, converged, tol)
        return make_policy(model, V, pol, backend=self.name, iterations=it, residual=residual, converged=converged,
                           guarantee=guarantee, error_bound=bound, seconds=time.perf_counter() - t0)


class GaussSeidel(Backend):
    name = "gs"
    summary = "in-place Gauss-Seidel sweeps in state-index order with the reference's stopping rule (belres 1e-3, cap 100)"

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        from . import kernels

        t0 = time.perf_counter()
        tol = 1e-3 if opts.tol is None else opts.tol
        max_iter = 100 if opts.max_iter is None else opts.max_iter
        S = model.n_states
        V = np.zeros(S)
        pol = np.full(S, -1, dtype=np.int64)
        P = model.P

        def sweep():
            return kernels.gauss_seidel_sweep(P.indptr, P.indices, P.data, model.R, model.mask, model.discount, V, pol)

        # The reference's rule: stop once a sweep changes no value by tol or more.
        it, residual, converged = _iterate(sweep, model.discount, tol, max_iter, opts.progress,
                                           done=lambda residual: residual < tol)
        if residual == 0.0:
            guarantee, bound = "exact (fixed point reached)", 0.0
        else:
            b = error_bound(model.discount, residual)
            guarantee = (f"residual {residual:.3g} < {tol:g}" if converged else f"iteration cap {max_iter} reached; residual {residual:.3g}")
            if b is not None:
                guarantee += f" (|V - V*| <= {b:.3g})"
            bound = b
        return make_policy(model, V, pol, backend=self.name, iterations=it, residual=residual, converged=converged,
                           guarantee=guarantee, error_bound=bound, seconds=time.perf_counter() - t0)


class NumbaVI(Backend):
    name = "numba"
    summary = "value iteration in one fused, parallel numba kernel over the raw CSR arrays (all actions per state)"

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        from . import kernels

        t0 = time.perf_counter()
        tol = 1e-8 if opts.tol is None else opts.tol
        max_iter = 100_000 if opts.max_iter is None else opts.max_iter
        S, gamma = model.n_states, model.discount
        P = model.P
        buf = [np.zeros(S), np.zeros(S)]
        pol = np.full(S, -1, dtype=np.int64)

        def sweep():
            res = kernels.bellman_sweep(P.indptr, P.indices, P.data, model.R, model.mask, gamma, buf[0], buf[1], pol, 0, S)
            buf.reverse()
            return res

        it, residual, converged = _iterate(sweep, gamma, tol, max_iter, opts.progress)
        V = buf[0]
        guarantee, bound = vi_guarantee(gamma, residual, converged, tol)
        return make_policy(model, V, pol, backend=self.name, iterations=it, residual=residual, converged=converged,
                           guarantee=guarantee, error_bound=bound, seconds=time.perf_counter() - t0)


class BackwardInduction(Backend):
    name = "backward"
    summary = "exact finite-horizon backward induction over clock layers, one pass (streams layers when given the model text)"
    streaming = True

    def unsupported(self, model: CompiledModel):
        if model.layers is None:
            return "it needs a clock component (backward induction runs over clock layers)"
        return None

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        from . import layerops

        t0 = time.perf_counter()
        S, A, gamma = model.n_states, model.n_actions, model.discount
        P = model.P
        small = layerops.use_numpy(P.nnz)
        if not small:
            from . import kernels
        V = np.zeros(S)
        pol = np.full(S, -1, dtype=np.int64)
        L = model.layers
        n_layers = L.size - 1
        for k, i in enumerate(range(n_layers - 1, -1, -1)):
            lo, hi = int(L[i]), int(L[i + 1])
            if hi > lo:
                if small:
                    V[lo:hi], pol[lo:hi] = layerops.backup_csr(P[lo * A: hi * A], model.R[lo:hi], model.mask[lo:hi], gamma, V)
                else:
                    kernels.backup_block(P.indptr[lo * A: hi * A + 1], P.indices, P.data, model.R[lo:hi],
                                         model.mask[lo:hi], gamma, V, V[lo:hi], pol[lo:hi])
            if opts.progress is not None:
                opts.progress(k + 1, n_layers)
        return make_policy(model, V, pol, backend=self.name, iterations=n_layers, residual=0.0, converged=True,
                           guarantee="exact (backward induction over clock layers)", error_bound=0.0,
                           seconds=time.perf_counter() - t0)

    def solve_ir(self, model_ir: ModelIR, opts: SolveOptions):
        """Build and solve one clock layer at a time, last layer first (never the whole matrix)."""
        from ..lower import Lowering

        if model_ir.clock is None:
            raise MdpdslError(Diagnostic("E801", "backend 'backward' cannot solve this model: it needs a clock component",
                                         model_ir.spans.get("model"), model_ir.path,
                                         hint="try --backend vi, or mark a strictly increasing component 'clock'"),
                              {model_ir.path: model_ir.text})
        from .streaming import solve_streamed

        low = Lowering(model_ir)
        return solve_streamed(low, model_ir, keep=opts.extra.get("keep_values", "auto"),
                              keep_layers=opts.extra.get("keep_layers", ()), actions_dir=opts.extra.get("actions_dir"),
                              progress=opts.progress, backend_name=self.name)


class PolicyIteration(Backend):
    name = "pi"
    summary = "policy iteration with sparse LU solves of (I - gamma P_pi) V = R_pi; exact when the policy is stable"

    def unsupported(self, model: CompiledModel):
        if model.discount >= 1.0 and model.layers is None:
            return None  # proper policies are checked by the compiler for discount 1
        return None

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        t0 = time.perf_counter()
        max_iter = 1000 if opts.max_iter is None else opts.max_iter
        S, A, gamma = model.n_states, model.n_actions, model.discount
        P, R, mask = model.P, model.R, model.mask
        no_action = ~mask.any(axis=1)
        Rm = np.where(mask, R, -np.inf)
        idx = np.arange(S)
        pol = np.argmax(Rm, axis=1)
        V = np.zeros(S)
        converged = False
        it = 0
        eye = sp.identity(S, format="csr")
        for it in range(1, max_iter + 1):
            rows = idx * A + pol
            P_pi = sp.csr_array(P[rows])
            P_pi = P_pi.multiply((~no_action)[:, None].astype(float)).tocsr()
            r_pi = np.where(no_action, 0.0, R[idx, pol])
            try:
                V = spla.spsolve(sp.csc_matrix(eye - gamma * P_pi), r_pi)
            except RuntimeError as exc:  # singular: an improper policy under discount 1
                raise MdpdslError(Diagnostic("E801", f"backend 'pi' cannot evaluate a policy: {exc}",
                                             hint="a policy never reaches a terminal state under discount 1; use --backend vi")) from None
            V = np.asarray(V, dtype=np.float64).reshape(-1)
            Q = Rm + gamma * (P @ V).reshape(S, A)
            best = np.where(no_action, 0.0, Q.max(axis=1))
            # Keep the current action unless another is strictly better (beyond round-off).
            cur = np.where(no_action, 0.0, Q[idx, pol])
            scale = np.maximum(1.0, np.abs(best))
            improve = (best - cur) > 1e-12 * scale
            improve &= ~no_action
            if opts.progress is not None:
                opts.progress(it, max_iter)
            if not improve.any():
                converged = True
                break
            pol = np.where(improve, np.argmax(Q, axis=1), pol)
        V[no_action] = 0.0
        Q = Rm + gamma * (P @ V).reshape(S, A)
        final = np.where(no_action, -1, np.argmax(Q, axis=1))
        residual = float(np.max(np.abs(np.where(no_action, 0.0, Q.max(axis=1)) - V))) if S else 0.0
        guarantee = ("exact (stable policy; linear-solve residual %.2g)" % residual) if converged else f"iteration cap {max_iter} reached"
        return make_policy(model, V, final, backend=self.name, iterations=it, residual=residual, converged=converged,
                           guarantee=guarantee, error_bound=residual / (1 - gamma) if gamma < 1 else None,
                           seconds=time.perf_counter() - t0)


BACKENDS = (ValueIteration, GaussSeidel, NumbaVI, BackwardInduction, PolicyIteration)
