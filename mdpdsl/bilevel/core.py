"""The bi-level decomposition of a model: :class:`BiLevel`.

``BiLevel`` ties the pieces together: the structure derived from the tags
(:mod:`.structure`), one solved low level per target plus ``finish``
(:mod:`.lowlevel`), and the high level over decision points
(:mod:`.highlevel`) at the chosen fidelity:

- ``exact`` — options: the high-level transition of choosing target ``k`` is
  the end-state distribution of ``k``'s cached low-level policy (weighted by
  ``gamma^tau``), its reward the expected discounted low-level reward;
- ``optimistic`` — the shortest time to ``goal[k]`` in the low-level graph,
  deterministic arrival, reward the target's ``tgts`` reward on that path;
- ``declared`` — the model's ``heuristic`` legs (reproduces the reference's
  Manhattan heuristic with one γ per leg).

At ``exact`` fidelity the options see past their goal and stop before
every event, primitive steps decide the events, and the controller re-decides
at every step (:mod:`.exact`).  At the other fidelities the controller decides
with the high level at a decision point and runs the chosen low-level policy
until its option ends.  :meth:`BiLevel.value_at_init` and
:meth:`BiLevel.value` are the controller's exact expected return on the flat
model (never a sample, never the flat matrix).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError
from ..lower import Lowering
from ..lower.llvmpages import release_llvm_pages
from ..model import CompiledModel
from .highlevel import HighLevel, Transitions, concat_ranges, pack_transitions
from .lowlevel import LowLevel, solve_low_level
from .structure import FINISH, Decomposition, derive_structure

__all__ = ["BiLevel", "derive", "FIDELITIES", "LowLevelJob", "run_low_level_job", "STEP_PREFIX"]

FIDELITIES = ("exact", "optimistic", "declared")
#: Label prefix of the exact fidelity's primitive steps (``act:up``).
STEP_PREFIX = "act:"


def derive(model: Union[CompiledModel, ir.ModelIR], fidelity: str = "exact", **options) -> "BiLevel":
    """Derive the bi-level decomposition of a model (flat model or its IR).

    Parameters
    ----------
    model:
        A compiled model (its IR is used; the flat matrices are not needed) or a ``ModelIR``.
    fidelity:
        ``"exact"``, ``"optimistic"`` or ``"declared"``.
    **options:
        ``backend`` (low-level solver, default ``"backward"``), ``max_iter``,
        ``executor`` (a ``concurrent.futures.Executor`` for the low-level solves), ``exits``, and
        ``engine`` (``"auto"``, ``"numba"`` or ``"numpy"``: what runs the exact fidelity's kernels, see
        :mod:`mdpdsl.bilevel.engines`; both give the same results), ``alternatives`` (how many options
        besides its best one the exact fidelity's controller weighs at every step, default
        :data:`~mdpdsl.bilevel.exact.CONTROLLER_ALTERNATIVES`; more can only raise its value, and costs
        more states), ``weigh_ties`` (the controller also weighs every flat action as good as its best
        option's by one step and the high level's values: it can only raise its value; on grids, where
        many moves tie, it costs several times the controller's states; default: on for splits of up to
        :data:`~mdpdsl.bilevel.exact.TIES_MAX_KEYS` keys, see :func:`~mdpdsl.bilevel.exact.weigh_ties_by_default`), ``lookahead`` (the controller also
        weighs the flat action strictly best by one step on the high level's values, default
        :data:`~mdpdsl.bilevel.exact.CONTROLLER_LOOKAHEAD`: it can only raise its value), ``rollout`` (rounds of
        rollout over that controller, :mod:`mdpdsl.bilevel.rollout`: each weighs every flat action by one step
        on the exact values of the round below and can only raise the value; default
        :data:`~mdpdsl.bilevel.exact.CONTROLLER_ROLLOUT` on splits of up to
        :data:`~mdpdsl.bilevel.exact.ROLLOUT_MAX_KEYS` keys or
        :data:`~mdpdsl.bilevel.exact.ROLLOUT_MAX_LAYERS` clock layers, else 0, see
        :func:`~mdpdsl.bilevel.exact.rollout_rounds_by_default`).
    """
    mir = model.ir if isinstance(model, CompiledModel) else model
    if mir is None:
        raise MdpdslError(Diagnostic("E703", "this model was loaded from .npz and carries no IR; compile it from its .mdp file"))
    return BiLevel(mir, fidelity=fidelity, flat_model=model if isinstance(model, CompiledModel) else None, **options)


class BiLevel:
    """The decomposition of one model, solved once and queried many times.

    (Long: the public face of every fidelity -- solve, controller, values, plans, audit, save/load and the
    state-code helpers they share; each method is short and delegates to its module.)

    Attributes
    ----------
    structure:
        The :class:`~mdpdsl.bilevel.structure.Decomposition` derived from the tags.
    lows:
        Solved low levels (after :meth:`solve`): the targets in set order, then ``finish``.
    high:
        The high level (:class:`~mdpdsl.bilevel.highlevel.HighLevel`).
    stats:
        Counters and timings (``low_level_solves``, ``low_level_seconds``, ...).
    """

    def __init__(self, model_ir: ir.ModelIR, fidelity: str = "exact", flat_model: Optional[CompiledModel] = None,
                 backend: str = "backward", max_iter: Optional[int] = None, executor: Optional[Executor] = None,
                 exits="auto", engine: str = "auto", alternatives: Optional[int] = None,
                 weigh_ties: Optional[bool] = None, lookahead: Optional[bool] = None, rollout: Optional[int] = None):
        if fidelity not in FIDELITIES:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E703", f"unknown fidelity '{fidelity}'",
                                         hint=suggest(fidelity, FIDELITIES) or f"use one of: {', '.join(FIDELITIES)}"))
        self.ir = model_ir
        self.fidelity = fidelity
        self.flat_model = flat_model
        self.backend = backend
        self.max_iter = max_iter
        self.executor = executor
        self.structure: Decomposition = derive_structure(model_ir)
        self._check_fidelity()
        self.flat = Lowering(model_ir)
        self.codec = self.flat.codec
        self.lows: list[LowLevel] = []
        self.high: Optional[HighLevel] = None
        self.stats: dict = {"low_level_solves": 0}
        self.option_labels = [t.label for t in self.structure.targets] + [FINISH]
        from .exact import EXITS, pairs_affordable

        self.exits = (("continue", "next", "pairs") if pairs_affordable(self.structure) else ("continue", "next")) \
            if exits == "auto" else tuple(exits)
        if not self.exits or self.exits[0] != "continue" or any(e not in EXITS for e in self.exits) \
                or len(set(self.exits)) != len(self.exits):
            raise MdpdslError(Diagnostic("E703", f"exit values {self.exits!r}: give 'continue' first, then any of "
                                                 f"{', '.join(EXITS[1:])}"))
        self.exits = tuple(e for e in EXITS if e in self.exits)  # the options' order
        if len(self.structure.targets) < 2:
            self.exits = tuple(e for e in self.exits if e not in ("next", "pairs"))  # no next target to look ahead to
        if fidelity == "exact":
            # Primitive steps: one flat action, decided by the high level where an event can happen.  The other
            # exit values' options are added in solve(): which exist depends on the low levels.
            self.option_labels += [f"{STEP_PREFIX}{a.name}" for a in model_ir.actions]
        self.exact = None  # the exact fidelity's high level and controller (.exact.ExactHighLevel)
        self._roots: Optional[np.ndarray] = None
        self._setup_keys()
        self.engine = self._choose_engine(engine)
        if alternatives is None:
            from .exact import CONTROLLER_ALTERNATIVES

            alternatives = CONTROLLER_ALTERNATIVES
        if isinstance(alternatives, bool) or not isinstance(alternatives, (int, np.integer)) or alternatives < 0:
            raise MdpdslError(Diagnostic("E703", f"alternatives must be a whole number >= 0, not {alternatives!r}"))
        self.alternatives = int(alternatives)
        if weigh_ties is None:
            from .exact import weigh_ties_by_default

            weigh_ties = self.ir.clock is not None and weigh_ties_by_default(self.nZ * self.n_contexts)
        self.weigh_ties = bool(weigh_ties)  # see docs/bilevel.md, "The controller"
        if lookahead is None:
            from .exact import CONTROLLER_LOOKAHEAD

            lookahead = CONTROLLER_LOOKAHEAD
        self.lookahead = bool(lookahead)
        if rollout is None:
            from .exact import rollout_rounds_by_default

            rollout = rollout_rounds_by_default(self.nZ * self.n_contexts, self.ir.clock.size)
        if isinstance(rollout, bool) or not isinstance(rollout, (int, np.integer)) or rollout < 0:
            raise MdpdslError(Diagnostic("E703", f"rollout must be a whole number of rounds >= 0, not {rollout!r}"))
        self.rollout = int(rollout)  # rounds of rollout, see .rollout
        if fidelity == "exact" and self.engine == "numba":
            # numba, the engine's kernels and the model's flat-step kernel are set up and loaded here, before
            # solve(), as the flat solve sets up its kernels before its clock starts (see .exact.load_ahead).
            from .exact import load_ahead

            load_ahead(self)

    def _check_fidelity(self):
        m = self.ir
        if m.clock is None:
            raise MdpdslError(Diagnostic("E703", "the bi-level split needs a clock component (options are solved over clock layers)",
                                         m.spans.get("model"), m.path, hint="mark the time component 'clock'"), {m.path: m.text})
        if self.fidelity == "declared":
            h = m.heuristic
            missing = [t.label for t in self.structure.targets if h is None or t.value not in h.legs]
            if missing:
                raise MdpdslError(Diagnostic(
                    "E703", "fidelity 'declared' needs the model's heuristic legs, but "
                            + ("the model declares none" if h is None or not h.legs else f"targets {', '.join(missing)} have none"),
                    m.spans.get("model"), m.path,
                    hint=f"declare 'heuristic leg[k in {self.structure.target_set}] : x' = ..., t' = ...' "
                         "(and optionally 'heuristic reward', 'heuristic finish', 'heuristic discount per_leg'), "
                         "or use --fidelity exact"), {m.path: m.text})

    def _choose_engine(self, engine: str) -> str:
        from .engines import ENGINES, choose_engine
        from .exact import dense_table

        if engine not in ENGINES:
            raise MdpdslError(Diagnostic("E703", f"unknown engine '{engine}'", hint=f"use one of: {', '.join(ENGINES)}"))
        if self.ir.clock is None:
            return "numba"
        n_keys = self.nZ * self.n_contexts
        return choose_engine(engine, n_keys, dense_table(n_keys))

    @property
    def kernels(self):
        """The module of the exact fidelity's kernels of this split's engine (:mod:`.engines`)."""
        from .engines import engine_module

        return engine_module(self.engine)

    # ---------------------------------------------------------------- states as (telemetry, context) keys
    def _setup_keys(self):
        """Numbering of the exact fidelity: key = context * nZ + telemetry index (see :mod:`.kernels`)."""
        from .exact import telemetry_strides

        dec, m = self.structure, self.ir
        if m.clock is None:
            return
        self._zs = telemetry_strides(dec)
        self.nZ = int(np.prod([m.components[c].size for c in self._zs], dtype=np.float64))
        sizes, muls = [], []
        for t in dec.targets:
            mul, acc = {}, 1
            for cid in sorted(t.tracking):
                mul[cid] = acc
                acc *= m.components[cid].size
            sizes.append(acc)
            muls.append(mul)
        self.ysize = np.array(sizes, dtype=np.int64)
        self._ymul = muls
        self.cstride = np.ones(len(sizes), dtype=np.int64)
        acc = 1
        for j, y in enumerate(sizes):
            self.cstride[j] = acc
            acc *= y
        self.n_contexts = acc
        if float(acc) * float(self.nZ) >= 2.0 ** 62:
            raise MdpdslError(Diagnostic("E600", f"the bi-level split numbers {acc:,} target contexts x {self.nZ:,} "
                                                 "telemetry states, more than 64-bit keys hold",
                                         m.spans.get("model"), m.path), {m.path: m.text})

    def keys_of_codes(self, codes) -> np.ndarray:
        """Keys (context * nZ + telemetry) of flat codes."""
        codes = np.atleast_1d(np.asarray(codes, dtype=np.int64))
        d = self.codec.digits(codes)
        z = np.zeros(codes.size, dtype=np.int64)
        for cid, st in self._zs.items():
            z += d[:, cid] * st
        c = np.zeros(codes.size, dtype=np.int64)
        for j in range(self.n_targets):
            c += self.cstride[j] * self.tracking_of_digits(d, j)
        return c * self.nZ + z

    def tracking_of_digits(self, digits: np.ndarray, j: int) -> np.ndarray:
        """Target ``j``'s own tracking digits, as one number, from flat digit rows."""
        out = np.zeros(digits.shape[0], dtype=np.int64)
        for cid, mul in self._ymul[j].items():
            out += digits[:, cid] * mul
        return out

    def telemetry_codes(self) -> np.ndarray:
        """The flat code contribution of every telemetry index."""
        got = self.__dict__.get("_tel_codes")
        if got is None:
            z = np.arange(self.nZ, dtype=np.int64)
            got = np.zeros(self.nZ, dtype=np.int64)
            comps = self.ir.components
            for cid, st in self._zs.items():
                got += ((z // st) % comps[cid].size) * int(self.codec.strides[cid])
            self._tel_codes = got
        return got

    def tracking_codes(self) -> list:
        """Per target, the flat code contribution of each of its tracking combinations."""
        got = self.__dict__.get("_track_codes")
        if got is None:
            comps = self.ir.components
            got = []
            for j in range(self.n_targets):
                y = np.arange(int(self.ysize[j]), dtype=np.int64)
                code = np.zeros(y.size, dtype=np.int64)
                for cid, mul in self._ymul[j].items():
                    code += ((y // mul) % comps[cid].size) * int(self.codec.strides[cid])
                got.append(code)
            self._track_codes = got
        return got

    @property
    def rest_code(self) -> int:
        """The flat code contribution of the components no level keeps (constant), from the initial states."""
        r = self.roots()
        return int(self.rest_of(r[:1])[0])

    def initial_tracking(self) -> list:
        """Each target's own tracking digits (as one number) in the first initial state."""
        d = self.codec.digits(self.roots()[:1])
        return [int(self.tracking_of_digits(d, j)[0]) for j in range(self.n_targets)]

    def rest_of(self, codes) -> np.ndarray:
        codes = np.atleast_1d(np.asarray(codes, dtype=np.int64))
        return codes - self.codes_of_keys(self.keys_of_codes(codes), 0)

    def codes_of_keys(self, keys, rest=None) -> np.ndarray:
        """Flat codes of keys; ``rest`` gives the components no level keeps (default: as in the initial states)."""
        keys = np.atleast_1d(np.asarray(keys, dtype=np.int64))
        z, c = keys % self.nZ, keys // self.nZ
        out = self.telemetry_codes()[z]
        track = self.tracking_codes()
        for j in range(self.n_targets):
            out = out + track[j][(c // self.cstride[j]) % self.ysize[j]]
        return out + (self.rest_code if rest is None else rest)

    # ---------------------------------------------------------------- sizes
    @property
    def targets(self) -> list[str]:
        return [t.label for t in self.structure.targets]

    @property
    def n_options(self) -> int:
        return len(self.option_labels)

    def describe(self) -> dict:
        """Sizes of the levels (the flat size is computed, never built)."""
        dec = self.structure
        m = self.ir
        ll = []
        for k in list(range(len(dec.targets))) + [None]:
            comps = dec.low_level_components(k)
            states = int(np.prod([m.components[c].size for c in comps]))
            ll.append({"target": FINISH if k is None else dec.targets[k].label, "states": states,
                       "actions": len(dec.low_level_actions(k)), "components": [m.components[c].name for c in comps]})
        out = {
            "targets": self.targets,
            "target_set": dec.target_set,
            "fidelity": self.fidelity,
            "flat_states": int(self.flat.n_codes),
            "low_level": ll,
            "telemetry": [m.components[c].name for c in dec.telemetry],
            "tracking": {t.label: [m.components[c].name for c in t.tracking] for t in dec.targets},
        }
        if self.high is not None:
            out["high_level"] = {"states": int(self.high.codes.size), "actions": self.n_options}
        else:
            out["high_level"] = {"states": None, "actions": self.n_options}
        biggest = max(x["states"] for x in ll)
        out["reduction"] = float(self.flat.n_codes) / float(max(biggest, 1))
        return out

    # ---------------------------------------------------------------- solving
    def solve(self, executor: Optional[Executor] = None) -> dict:
        """Solve every low level once (in parallel), then the high level from the initial states.

        Parameters
        ----------
        executor:
            Where the low-level solves run: any ``concurrent.futures.Executor``
            (default: a thread pool on this machine).  Executors other than a
            thread pool receive :class:`LowLevelJob` s — the model text and
            parameters, not matrices — and compile and solve on the worker.

        Returns
        -------
        dict
            ``low_level_seconds``, ``high_level_seconds``, ``solve_seconds``.
        """
        t0 = time.perf_counter()
        exact = self.fidelity == "exact"
        ks = list(range(len(self.structure.targets))) + [None]
        ex = executor or self.executor
        if ex is not None:
            from ..parallel.executors import as_executor

            ex = as_executor(ex)
        own = ex is None
        if own:
            ex = ThreadPoolExecutor(max_workers=max(1, min(len(ks), os.cpu_count() or 1)))
        try:
            if exact:
                from .exact import first_phase, release_after, solve_targets, solve_variants

                # The flat step, with every later phase's kernels loaded and LLVM's code that maps back in
                # dropped before the next phase allocates (see :func:`.exact.first_phase`).
                F, goals = first_phase(self)
                if isinstance(ex, ThreadPoolExecutor):
                    lows = solve_targets(self, F, goals, ks, ex)
                else:
                    lows = self._remote_lows(ks, ex, exact)
                pool = ex if isinstance(ex, ThreadPoolExecutor) else None
                lows = lows + solve_variants(self, F, lows, pool)
                release_after(self)
                for low in lows:
                    low.flat, low._bl = F, self  # its IR (low.spec) is derived when asked for
            elif isinstance(ex, ThreadPoolExecutor):
                lows = list(ex.map(self._solve_one, ks))
            else:
                lows = self._remote_lows(ks, ex, exact)
        finally:
            if own:
                ex.shutdown()
        if exact:
            acts = [f"{STEP_PREFIX}{a.name}" for a in self.ir.actions]
            self.option_labels = [low.label for low in lows] + acts
        self.lows = lows
        self.stats["low_level_solves"] += len(ks)
        t1 = time.perf_counter()
        if exact:
            from .exact import ExactView, build_high_level, release_after

            self.exact = build_high_level(self, F, lows)
            release_after(self)
            t_opt = time.perf_counter()
            self.high = ExactView(self)
            self.exact.ensure(self.keys_of_codes(self.roots()))
            release_after(self)
            self.stats["option_seconds"] = t_opt - t1
        else:
            self._build_fidelity_tables()
            self.high = HighLevel(self._expand, self._clock_of, self.n_options, self.option_labels)
            self.high.ensure(self.roots())
        t2 = time.perf_counter()
        self.stats.update(low_level_seconds=t1 - t0, high_level_seconds=t2 - t1, solve_seconds=t2 - t0)
        return {k: self.stats[k] for k in ("low_level_seconds", "high_level_seconds", "solve_seconds")}

    def _remote_lows(self, ks, ex, exact: bool) -> list:
        """Low-level solves as jobs (model text and parameters, not matrices) on another executor."""
        from ..parallel.executors import map_jobs, model_source

        src = model_source(self.ir)
        jobs = [LowLevelJob(src.text, src.path, src.params, src.base_dir, k, self.backend, self.max_iter,
                            src.files, exact, self.exits) for k in ks]
        labels = [f"the low-level solve of {self.option_labels[i]}" for i in range(len(ks))]
        return [self._adopt(low) for low in map_jobs(run_low_level_job, jobs, ex, labels=labels)]

    @property
    def base_dir(self) -> str:
        path = self.ir.path
        return str(Path(path).resolve().parent) if path not in ("", "<string>") else os.getcwd()

    def pair_label(self, k: int, j: int, y: int) -> str:
        """Label of the option "target k, then target j" (j's own tracking digits ``y`` unless as initially)."""
        from .exact import THEN

        label = f"{self.targets[k]}{THEN}{self.targets[j]}"
        if y != self.initial_tracking()[j]:
            comps = self.ir.components
            parts = [f"{comps[cid].name}={comps[cid].format_digit((y // mul) % comps[cid].size)}"
                     for cid, mul in self._ymul[j].items()]
            label += "(" + ",".join(parts) + ")"
        return label

    def _adopt(self, low):
        """Attach a low level solved elsewhere to this decomposition's IR."""
        from .structure import low_level_ir

        if self.fidelity == "exact":
            low.spec = None
            return low
        low.spec = low_level_ir(self.structure, low.spec.target)
        low.model.ir = low.spec.ir
        return low

    def low_level_spec(self, k: Optional[int]):
        """The exact fidelity's low level of target ``k`` (None: finish) as an IR
        (:func:`~mdpdsl.bilevel.structure.low_level_ir`, running to the end of the flat model), derived once."""
        specs = self.__dict__.setdefault("_specs", {})
        if k not in specs:
            from .structure import low_level_ir

            specs[k] = low_level_ir(self.structure, k, until_goal=False)
        return specs[k]

    def _solve_one(self, k):
        return solve_low_level(self.structure, k, backend=self.backend, max_iter=self.max_iter)

    def roots(self) -> np.ndarray:
        """Flat codes of the initial distribution's support."""
        if self._roots is None:
            self._roots = self.flat.initial_codes()
        return self._roots

    def _require_solved(self):
        if self.high is None:
            raise MdpdslError(Diagnostic("E802", "the bi-level model is not solved yet; call solve() first"))

    @property
    def finish(self) -> LowLevel:
        return self.lows[len(self.structure.targets)]

    @property
    def n_targets(self) -> int:
        return len(self.structure.targets)

    def option_stops(self, k: int) -> np.ndarray:
        """Where option ``k`` hands control back to the high level (per low-level state)."""
        low = self.lows[k]
        return low.option.stops if self.fidelity == "exact" else low.stops0

    def _clock_of(self, codes):
        clock = self.ir.clock
        return (np.asarray(codes, dtype=np.int64) // int(self.codec.strides[clock.cid])) % clock.size

    def _flat_terminal(self, digits):
        return self.finish.flat_terminal[self.finish.project(digits)]

    # ---------------------------------------------------------------- fidelity-specific option models
    def _build_fidelity_tables(self):
        if self.fidelity == "optimistic":
            from .optimistic import optimistic_option

            self._optimistic = [optimistic_option(low) for low in self.lows[:self.n_targets]]

    def _expand(self, codes: np.ndarray) -> Transitions:
        codes = np.asarray(codes, dtype=np.int64)
        n, O = codes.size, self.n_options
        digits = self.codec.digits(codes)
        terminal = self._flat_terminal(digits)
        offered = np.zeros((n, O), dtype=bool)
        reward = np.zeros((n, O))
        duration = np.zeros((n, O))
        rows, succ, weight = [], [], []
        if self.fidelity == "declared":
            return self._expand_declared(codes, digits, terminal)
        K = self.n_targets
        for k, low in enumerate(self.lows[:K]):
            p = low.project(digits)
            if self.fidelity == "exact":
                opt = low.option
                ok = ~opt.stops[p] & ~terminal
            else:
                opt = self._optimistic[k]
                ok = opt.reachable[p] & ~low.stops0[p] & ~terminal
            offered[:, k] = ok
            reward[ok, k] = opt.reward[p[ok]]
            duration[ok, k] = opt.duration[p[ok]]
            i = np.flatnonzero(ok)
            if i.size:
                if opt.end_state is not None:
                    e = opt.end_state[p[i]]
                    w = opt.end_weight[p[i]]
                    src = i
                else:
                    E = opt.end
                    lo, hi = E.indptr[p[i]], E.indptr[p[i] + 1]
                    idx = concat_ranges(lo, hi)
                    src = np.repeat(i, hi - lo)
                    e = E.indices[idx].astype(np.int64)
                    w = E.data[idx]
                self._add_successors(low, codes, digits, src, e, w, k, rows, succ, weight)
            if self.fidelity == "exact":
                # Completion options where this target's goal is one step away.
                pre = low.pre_goal[p] & ~terminal
                for la in range(low.model.n_actions):
                    j = np.flatnonzero(pre & low.completing[p, la])
                    o = K + 1 + int(low.flat_actions[la])
                    j = j[~offered[j, o]]
                    if j.size == 0:
                        continue
                    offered[j, o] = True
                    reward[j, o] = low.model.R[p[j], la]
                    duration[j, o] = 1.0
                    P = low.model.P
                    r = p[j] * low.model.n_actions + la
                    lo, hi = P.indptr[r], P.indptr[r + 1]
                    idx = concat_ranges(lo, hi)
                    src = np.repeat(j, hi - lo)
                    e = P.indices[idx].astype(np.int64)
                    w = P.data[idx] * self.ir.discount
                    self._add_successors(low, codes, digits, src, e, w, o, rows, succ, weight)
        f = self.finish
        pf = f.project(digits)
        ok = ~terminal
        offered[:, K] = ok
        if self.fidelity == "exact":
            reward[ok, K] = f.option.reward[pf[ok]]
        duration[ok, K] = f.option.duration[pf[ok]]
        return pack_transitions(n, O, offered, reward, duration, rows, succ, weight, terminal)

    def _add_successors(self, low, codes, digits, src, e, w, o, rows, succ, weight):
        live = ~low.flat_terminal[e]
        src, e, w = src[live], e[live], w[live]
        if src.size == 0:
            return
        nxt = low.lift(codes[src], digits[src], e)
        rows.append(src * self.n_options + o)
        succ.append(nxt)
        weight.append(w)

    def _expand_declared(self, codes, digits, terminal):
        from .declared import expand_declared

        return expand_declared(self, codes, digits, terminal)

    # ---------------------------------------------------------------- queries
    def hl_value_at_init(self) -> float:
        """The high level's own value under the initial distribution.

        At ``exact`` fidelity it is the exact return of the controller that
        re-decides only where its option stops; :meth:`value_at_init` (which
        re-decides at every step) is at least as large.
        """
        self._require_solved()
        roots = self.roots()
        if self.exact is not None:
            return float(np.mean(self.exact.values(self.keys_of_codes(roots))))
        return float(np.mean(self.high.value_of(roots)))

    def controller(self, flat_model: Optional[CompiledModel] = None):
        """A :class:`~mdpdsl.simulate.Controller` running this decomposition on the flat model."""
        self._require_solved()
        from .control import BiLevelController

        return BiLevelController(self, flat_model or self.flat_model)

    def value_at_init(self) -> float:
        """Exact expected discounted return of the bi-level controller on the flat model (not a sample)."""
        self._require_solved()
        if self.exact is not None:
            values = self.exact.controller_values(self.keys_of_codes(self.roots()))
            release_llvm_pages()  # the evaluation loaded the controller's kernels (see solve)
            return float(np.mean(values))
        from .control import evaluate_controller

        return evaluate_controller(self)

    def value(self, state) -> float:
        """Exact expected discounted return of the controller from one flat state (as :meth:`value_at_init`).

        Parameters
        ----------
        state:
            A valuation dict, ``"x=1,y=2"`` text, or a flat code.
        """
        return float(self.values([self.state_code(state)])[0])

    def values(self, codes) -> np.ndarray:
        """:meth:`value` of each flat code."""
        self._require_solved()
        codes = np.atleast_1d(np.asarray(codes, dtype=np.int64))
        if self.exact is not None:
            values = np.asarray(self.exact.controller_values(self.keys_of_codes(codes)))
            release_llvm_pages()  # the evaluation loaded the controller's kernels (see solve)
            return values
        from .control import evaluate_controller

        return np.array([evaluate_controller(self, np.array([c]), np.array([1.0])) for c in codes])

    def high_level_values(self, codes) -> np.ndarray:
        """The high level's value at flat codes (exact fidelity: the non-interrupting controller's exact return)."""
        self._require_solved()
        codes = np.atleast_1d(np.asarray(codes, dtype=np.int64))
        if self.exact is not None:
            return self.exact.values(self.keys_of_codes(codes))
        return self.high.value_of(codes)

    def audit(self, n: int = 200, seed: int = 0, **options):
        """Measure the controller against the flat optimum from random off-nominal states.

        See :func:`mdpdsl.bilevel.audit.audit` (options ``min_value``,
        ``max_memory``, ``flat``).
        """
        from .audit import audit

        return audit(self, n, seed, **options)

    def plan(self, state, **options):
        """A contingency plan from any flat state (see :mod:`mdpdsl.bilevel.plan`)."""
        self._require_solved()
        from .plan import make_plan

        return make_plan(self, state, **options)

    @property
    def graph(self):
        """The high-level decision graph (networkx ``MultiDiGraph``): states, option edges with weights."""
        self._require_solved()
        from .graph import decision_graph

        return decision_graph(self)

    # ---------------------------------------------------------------- persistence
    def save(self, path):
        """Write the solved decomposition to a mission ``.npz`` (see :mod:`mdpdsl.bilevel.io`)."""
        from .io import save_mission

        return save_mission(self, path)

    def load(self, path) -> "BiLevel":
        """Fill this (unsolved) decomposition from a mission file; no solving happens."""
        from .io import load_mission

        load_mission(self, path)
        return self

    def export(self, directory):
        """Write each level as a compiled model plus a JSON manifest."""
        from .io import export_levels

        return export_levels(self, directory)

    def high_level_model(self) -> CompiledModel:
        """The high level as a :class:`~mdpdsl.model.CompiledModel` (options as actions)."""
        from .io import high_level_model

        self._require_solved()
        return high_level_model(self)

    # ---------------------------------------------------------------- SubsetOf / UpdateHLState
    def state_code(self, state) -> int:
        """Flat code of a state given as a valuation dict, ``"x=1,..."`` text, or a code."""
        if isinstance(state, (int, np.integer)):
            return int(state)
        if isinstance(state, str):
            state = self.codec.parse(state)
        defaults = self.codec.constant_digits(self.roots())
        return int(self.codec.index(state, defaults))

    def subset_of(self, state, target: str) -> dict:
        """The paper's ``SubsetOf``: the low-level state of ``target`` (or ``finish``) for a flat state."""
        if self.exact is not None:
            comps = self._low_components(target)
            full = self.codec.state(self.state_code(state))
            return {self.ir.components[c].name: full[self.ir.components[c].name] for c in comps}
        low = self._low(target)
        code = self.state_code(state)
        p = int(low.project(self.codec.digits(np.array([code])))[0])
        return low.model.codec.state(p)

    def update_hl_state(self, state, target: str, low_state) -> dict:
        """The paper's ``UpdateHLState``: the flat state after ``target``'s low level reached ``low_state``."""
        if self.exact is not None:
            comps = self._low_components(target)
            if isinstance(low_state, (int, np.integer)):
                from ..lower import Lowering
                from .structure import low_level_ir

                k = None if str(target) == FINISH else self.targets.index(str(target))
                low_state = Lowering(low_level_ir(self.structure, k, until_goal=False).ir).codec.state(int(low_state))
            full = self.codec.state(self.state_code(state))
            names = {self.ir.components[c].name for c in comps}
            for name, v in dict(low_state).items():
                if name not in names:
                    raise MdpdslError(Diagnostic("E802", f"'{name}' is not a component of the low level of {target}",
                                                 hint=f"its components: {', '.join(sorted(names))}"))
                full[name] = v
            return self.codec.state(self.state_code(full))
        low = self._low(target)
        code = self.state_code(state)
        if isinstance(low_state, (int, np.integer)):
            p = int(low_state)
        else:
            p = low.model.codec.index(low_state)
        d = self.codec.digits(np.array([code]))
        new = int(low.lift(np.array([code]), d, np.array([p]))[0])
        return self.codec.state(new)

    def _low_components(self, target: str) -> list:
        """Flat component ids of the low level of ``target`` (or ``finish``)."""
        self._require_solved()
        label = str(target)
        labels = self.targets + [FINISH]
        if label not in labels:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E802", f"unknown target '{label}'", hint=suggest(label, labels)))
        k = labels.index(label)
        return self.structure.low_level_components(None if k == self.n_targets else k)

    def _low(self, target: str) -> LowLevel:
        self._require_solved()
        label = str(target)
        labels = self.option_labels[:self.n_targets + 1]
        if label not in labels:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E802", f"unknown target '{label}'", hint=suggest(label, labels)))
        return self.lows[labels.index(label)]


@dataclass
class LowLevelJob:
    """A low-level solve to run elsewhere: the model text and parameters, not matrices."""

    text: str
    path: str
    params: dict
    base_dir: str
    target: Optional[int]  # index into the targets; None = finish
    backend: str = "backward"
    max_iter: Optional[int] = None
    files: dict = None  # data files the model loads: path as written -> bytes (no shared file system needed)
    exact: bool = False  # the exact fidelity's low level (see .exact.solve_target)
    exits: tuple = ("continue",)  # the decomposition's exit values (the worker's BiLevel must agree)


def run_low_level_job(job: LowLevelJob):
    """Compile and solve one low level from its job (runs on a worker).

    The IR objects of the result are dropped before it travels back: the
    caller re-attaches its own (:meth:`BiLevel._adopt`).
    """
    from ..parallel.executors import ModelSource

    mir = ModelSource(job.text, job.path, job.params, job.base_dir, job.files or {}).check()
    dec = derive_structure(mir)
    if job.exact:
        from .exact import flat_step, solve_target

        bl = BiLevel(mir, backend=job.backend, max_iter=job.max_iter, exits=tuple(job.exits))
        F, goals = flat_step(bl)
        release_llvm_pages()  # as in BiLevel.solve
        return solve_target(bl, F, goals, job.target)
    low = solve_low_level(dec, job.target, backend=job.backend, max_iter=job.max_iter)
    low.spec = _Target(job.target)
    low.model.ir = None
    return low


@dataclass
class _Target:
    """What stays of a low level's spec in transit: the caller rebuilds the rest from its own IR."""

    target: Optional[int]

