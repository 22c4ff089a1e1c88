"""The ``exact`` fidelity: options that see past their goal, primitive steps at events, and a
controller that re-decides at every step.

The flat step.  Every target's tracking update and rewards read telemetry and
that target's own tracking only (the split checks it), so one evaluation of
the flat model's expressions per telemetry state and *representative digit*
``v`` — every target's own tracking set to its combination number ``v`` —
gives every target's dynamics at once (:func:`flat_step`,
:class:`~mdpdsl.bilevel.kernels.FlatStep`).  The low levels, their options
and the controller's flat steps are all read from it: no low level is
compiled on its own and nothing is projected from the flat matrices.

Low levels.  Target ``k``'s low level (telemetry and ``k``'s tracking, the
``obst`` terms and ``k``'s ``tgts`` terms) does not end at ``goal[k]``: it
runs until the flat model ends, so once nothing of ``k`` can be collected any
more its value is the finish value there (getting home before a deadline,
out of a shadow) — an exit value that keeps a leg from stranding the mission.
Options with other exit values reuse the same arrays (:data:`EXITS`): the leg
of ``k`` ends once nothing of ``k`` is left, worth the ``continue`` value of
another target ``j`` there ("k, then j", one option per open ``j`` and
``j``-digit, offered only where ``j`` has that digit), so a leg keeps the
time and resources the next leg needs.

Options.  An option follows its low-level policy and hands control back
(*stops*) where the flat model ends, where nothing of its target is left, and
one step before any *event*: a step that changes any target's tracking, pays
a ``tgts`` reward of another target, or takes a target's own action.  Between
stops the flat step is the low level's step exactly (other targets' tracking
stays as it is, no other target is paid), so the option models — the end
distribution weighted by ``P * gamma^tau`` and the expected discounted
reward, computed once per option — are exact on the flat model.  Events are
decided by the high level itself with *primitive steps*: at a telemetry state
where an event can happen every flat action is offered with the flat
model's own outcomes.

The high level is the semi-MDP over options and primitive steps on states
``(telemetry, context)``, discovered and solved on demand (:mod:`.kernels`);
because every option model is exact, its value is the exact expected return
of the controller that decides, runs the option to its stop and decides
again.  The controller re-decides at every step instead (option interruption,
Sutton, Precup & Singh 1999): its value is at least the high level's, and it
is computed exactly on the flat model (:meth:`ExactHighLevel.controller_values`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from .layout import unique_ints
from .rollout import rounds_of
from .structure import FINISH

__all__ = ["EXITS", "ExactLow", "CONTROLLER_ALTERNATIVES", "CONTROLLER_LOOKAHEAD", "CONTROLLER_ROLLOUT",
           "ROLLOUT_MAX_KEYS", "ROLLOUT_MAX_LAYERS", "rollout_rounds_by_default", "TIES_MAX_KEYS",
           "weigh_ties_by_default", "flat_step", "first_phase", "load_ahead", "load_kernels", "release_after", "solve_target", "solve_variants", "ExactHighLevel", "build_high_level",
           "DENSE_BYTES_PER_KEY", "dense_limit", "THEN", "ExactView", "telemetry_strides"]

#: What a target's leg counts once nothing more of the target can be collected: the finish value
#: (``continue``: the low level just runs on), or one option per other open target ``j`` worth ``j``'s
#: ``continue`` value there (``pairs``: "k, then j").
EXITS = ("continue", "next", "pairs")
#: The options the high level itself decides with (the others only the controller, see :mod:`.kernels`).
HIGH_LEVEL_EXITS = ("continue", "next")
#: Separator in the label of a "k, then j" option: ``a>b``.
THEN = ">"
#: Label suffix of a "k, then the best next leg" option: ``a>*``.
NEXT = ">*"
#: How many options besides its best one the controller weighs at every step by their exact one-step value
#: (see :func:`.kernels.ctrl_values`), by default: the next best by the high level's value whose next action
#: differs.  One is what a mission whose optimum keeps two targets open for a while takes (heading between
#: two sites until a slip or the battery decides); a mission that keeps three open may need two (the audit
#: shows it; ``--alternatives``), at up to ~4x the controller's states (the 8-target helicopter).
CONTROLLER_ALTERNATIVES = 1
#: Whether the controller also weighs, by default, the flat action whose one-step value on the high level's
#: values is strictly the best, where it is not its best option's (a step of policy improvement on the high
#: level, whose value is that of a policy from every state: weighing it can only raise the controller's
#: value).  It catches what the options' policies cannot see (a move tied for the leg but not for the
#: mission; a detour the next legs pay for) at about twice the controller's evaluation time.
CONTROLLER_LOOKAHEAD = True
#: How many rounds of rollout the controller runs by default on splits of up to :data:`ROLLOUT_MAX_KEYS` keys
#: or :data:`ROLLOUT_MAX_LAYERS` clock layers (:mod:`.rollout`): the first weighs every flat action by one step
#: on the exact values of the controller above, the second on the first's, and each can only raise the value.
#: The first finds the waits and detours whose value the high level under-rates (a vent worth more at night,
#: a shadow band crossed); the second the moves that keep a second target open as a fallback after a
#: contingency (a courier's parcel).  Each round costs more evaluation (docs/bilevel.md, "The rollout").
CONTROLLER_ROLLOUT = 2
#: Rollout runs by default on splits of up to this many keys (as tied moves): there all its rounds together
#: evaluate at most about the flat model's states, once (they are memoised) ...
ROLLOUT_MAX_KEYS = 1 << 20
#: ... or of up to this many clock layers: every round evaluates the round below from every neighbour of every
#: state it reaches, so a plan's cost grows with the square of its length per round.  Measured: a median plan
#: of 8.3 ms with two rounds on ``rover_targets`` with 10 targets (21 layers, 54 M keys) and 23 ms on
#: ``courier7`` (32 layers), against 9.7 ms with one round on the 50x50 rover (101 layers; 1.2 ms without),
#: whose plans the issue wants under 10 ms.
ROLLOUT_MAX_LAYERS = 48
#: The controller weighs tied moves (``weigh_ties``) by default on splits of up to this many high-level keys
#: (telemetry states x target contexts, about the flat model's states): there it costs ~0-30 % more evaluation
#: time, while on large grids, where many moves tie, it multiplies the controller's states (``rover_targets``
#: with 5 targets: 18-19 s instead of 5.8 s to evaluate; docs/bilevel.md, "The controller").
TIES_MAX_KEYS = 1 << 20


def rollout_rounds_by_default(n_keys: int, n_layers: int) -> int:
    """How many rounds of rollout the controller of a split of ``n_keys`` keys over ``n_layers`` clock layers
    runs unless told (:data:`ROLLOUT_MAX_KEYS`, :data:`ROLLOUT_MAX_LAYERS`)."""
    return CONTROLLER_ROLLOUT if int(n_keys) <= ROLLOUT_MAX_KEYS or int(n_layers) <= ROLLOUT_MAX_LAYERS else 0


def weigh_ties_by_default(n_keys: int) -> bool:
    """Whether the controller of a split of ``n_keys`` keys weighs tied moves unless told (:data:`TIES_MAX_KEYS`)."""
    return n_keys <= TIES_MAX_KEYS
#: Bytes per key of a dense high-level table (value, best) plus the controller's memo (value, decision).
DENSE_BYTES_PER_KEY = 24


def dense_limit() -> int:
    """Largest dense high-level table (bytes): indexing values by key beats hashing while it is small."""
    env = os.environ.get("MDPDSL_BILEVEL_DENSE_BYTES")
    return int(env) if env else 32 << 20


def dense_table(n_keys) -> bool:
    """Whether a high-level table (and the controller's memo) over ``n_keys`` keys is indexed by key."""
    return DENSE_BYTES_PER_KEY * n_keys <= dense_limit()


#: "k, then j" options are built while all of them together have at most this share of the flat model's
#: states, or at most :data:`PAIRS_MIN_STATES` states: past that they would cost more than they save.
PAIRS_FLAT_SHARE = 0.5
PAIRS_MIN_STATES = 1 << 20


def pairs_affordable(dec) -> bool:
    """Whether the default exit values include ``pairs`` (see :data:`PAIRS_FLAT_SHARE`)."""
    m = dec.ir
    K = len(dec.targets)
    if K < 2:
        return False
    size = lambda cids: float(np.prod([m.components[c].size for c in cids], dtype=np.float64))  # noqa: E731
    ys = [size(t.tracking) for t in dec.targets]
    lows = [size(dec.low_level_components(k)) for k in range(K)]
    flat = size(range(len(m.components)))
    pairs = sum(lows[k] * sum(max(1.0, ys[j] - 1) for j in range(K) if j != k) for k in range(K))
    return pairs <= max(PAIRS_FLAT_SHARE * flat, PAIRS_MIN_STATES)


def telemetry_strides(dec) -> dict:
    """Stride of each telemetry component (flat cid) in the telemetry index: the clock outermost, then the
    other telemetry components in reverse declaration order (the numbering of the finish low level)."""
    m = dec.ir
    tel = dec.low_level_components(None)
    clock = m.clock
    order = [clock.cid] + [c for c in reversed(tel) if c != clock.cid]
    out, acc = {}, 1
    for cid in reversed(order):
        out[cid] = acc
        acc *= m.components[cid].size
    return out


def _evaluate(lowering, block):
    """The flat block evaluator's arrays (terminal, mask, cols, probs, entries, R, parts)."""
    res = lowering.evaluate(block, want_parts=True)
    return (res.terminal, res.mask, res.cols, res.probs, res.entries, res.R, res.parts)


# ---------------------------------------------------------------- the flat step

def flat_step(bl):
    """The flat model's step per telemetry state and representative digit (:class:`~.kernels.FlatStep`).

    Also returns each target's goal mask over ``(z, v)``.  Raises ``E701``
    when a target's own action changes another target's tracking or pays
    its reward (the options rely on it).

    The representative states are evaluated a chunk of telemetry states at a
    time, by the model's generated flat-step kernel
    (:func:`~mdpdsl.lower.codegen.generate_step`) on the numba engine where
    the flat model would be built with kernels (:func:`mdpdsl.lower.jit.wanted`),
    its chunks on a pool of threads, else by the numpy block evaluator (the
    reference, and where the kernel flags a chunk: it reports the model error,
    or gives the chunk's arrays).  Both give the same arrays to the last bit.
    """
    b = _FlatStepBuild(bl)
    gen = b.generated_kernel()
    los = range(0, b.nZ, b.chunk)
    if gen is None:
        for lo in los:
            b.numpy_chunk(lo)
    else:
        from ..lower import jit

        got = jit.run_chunks(lambda lo, _hi: b.kernel_chunk(gen, lo), [(lo, lo + 1) for lo in los])
        for lo, verdict in zip(los, got, strict=True):  # errors in chunk order, as one pass finds them
            if isinstance(verdict, MdpdslError):
                raise verdict
            if verdict is not None:  # flagged: the numpy evaluator reports the error (or gives the rows)
                b.numpy_chunk(lo)
    return b.finish()


#: A numpy-engine split whose flat step has at most this many (telemetry state, action, outcome, digit)
#: entries -- one chunk of the block evaluator -- is solved on a heap that keeps what it frees
#: (:func:`mdpdsl.lower.heap.keep_freed_blocks`): the helicopter (261 k entries) faulted 5.0 k pages -> ~0.3 k,
#: solve ~83 -> ~75 ms, peak +4-7 MB.  Larger ones peaked 16-30 % higher that way (rover_visit N=30, 439 k:
#: 135 -> 157 MB; rover_measure N=30 T=60, 1.1 M: 190 -> 250 MB), so they keep glibc's own thresholds.
KEEP_FREED_MAX_ENTRIES = 1 << 18


def _flat_step_entries(bl) -> int:
    V = int(bl.ysize.max()) if bl.n_targets else 1
    return int(bl.nZ) * len(bl.ir.actions) * max(int(bl.flat.max_outcomes), 1) * V


def first_phase(bl):
    """:func:`flat_step` as the solve's first phase.  Every kernel of the solve is loaded before it
    (:func:`load_ahead`, when the split is derived), else here, right after the flat step
    (:func:`load_kernels`), and LLVM's code that maps back in dropped (:mod:`mdpdsl.lower.llvmpages`) before
    the next phase allocates.  A large split's (numba engine) phases make and free arrays of a few MB: from here
    on they are mapped on their own, so that what a phase frees leaves the resident set before the next one
    allocates, and the heap is trimmed after the flat step (:mod:`mdpdsl.lower.heap`); a small one's (numpy
    engine, :data:`KEEP_FREED_MAX_ENTRIES`) are served from the heap, which keeps what they free."""
    from ..lower.heap import keep_freed_blocks, map_large_blocks, trim_heap
    from ..lower.llvmpages import release_llvm_pages

    large = bl.engine == "numba"
    if large:
        map_large_blocks()
    elif _flat_step_entries(bl) <= KEEP_FREED_MAX_ENTRIES:  # a small split's arrays reuse the heap's pages
        keep_freed_blocks()
    F, goals = flat_step(bl)
    if "_loaded_kernels" in bl.__dict__:
        release_after(bl)  # (nothing to drop unless the flat step loaded a kernel: a chunk by numpy)
    else:
        load_kernels(bl, F)
        release_llvm_pages()
    if large:
        trim_heap()
    return F, goals


def load_ahead(bl) -> None:
    """Load every kernel of the exact solve and of the controller's evaluation before the solve, from
    :class:`~mdpdsl.bilevel.BiLevel` (numba engine only): the model's flat-step kernel and
    :func:`.kernels.fill_chunk` on no telemetry states, then every later kernel (:func:`load_kernels`) on an
    empty flat step of the types :func:`flat_step` gives; then drop LLVM's code that their loads mapped back in
    (:mod:`mdpdsl.lower.llvmpages`), once, while nothing of the solve is built.

    The flat solve loads its kernels before its clock starts; so does the split now: its solve maps no LLVM
    code back in (unless a chunk of the flat step falls back to the numpy evaluator, or a kernel is called on
    other types: then it loads there, and :func:`release_after` drops it)."""
    if bl.engine != "numba" or bl.fidelity != "exact":
        return
    from ..lower.heap import map_large_blocks, trim_heap
    from ..lower.llvmpages import release_llvm_pages

    map_large_blocks()
    def loaded(gen) -> int:  # (a split of a model derived before in this process loads nothing new)
        return _kernel_signatures(bl.kernels) + (0 if gen is None else _kernel_signatures(vars(gen.module)))

    before = loaded(step_kernel(bl))
    b = _FlatStepBuild(bl, n_states=0)
    gen = b.generated_kernel()
    if gen is not None:
        b.kernel_chunk(gen, 0)
    F, _goals = b.finish()
    load_kernels(bl, F)
    if loaded(gen) != before:
        release_llvm_pages()
    trim_heap()


def step_kernel(bl):
    """The model's flat-step kernel (:func:`mdpdsl.lower.jit.load_step`) if the split uses one: the numba engine,
    a flat model big enough for kernels (:func:`mdpdsl.lower.jit.wanted`), a model the generator translates;
    else None.  Its machine code loads (from numba's cache) on its first call."""
    if bl.engine != "numba":
        return None
    from ..lower import jit

    if not jit.wanted(bl.flat):
        return None
    m = bl.ir
    ncomp = len(m.components)
    numberings = [[bl._zs.get(c, 0) for c in range(ncomp)]]  # the successor's telemetry index ...
    numberings += [[bl._ymul[j].get(c, 0) for c in range(ncomp)] for j in range(bl.n_targets)]  # ... its digits
    return jit.load_step(bl.flat, [t.goal for t in bl.structure.targets], numberings)


class _FlatStepBuild:
    """The arrays of :func:`flat_step` being filled, and how to fill one chunk of telemetry states."""

    def __init__(self, bl, n_states: Optional[int] = None):
        """``n_states``: fill only the first telemetry states (0: none, the arrays of :func:`load_ahead`); their
        dtypes are the whole split's either way."""
        self.bl = bl
        self.kernels = bl.kernels
        dec = bl.structure
        m = dec.ir
        self.K = K = bl.n_targets
        self.A = A = len(m.actions)
        self.O = O = max(bl.flat.max_outcomes, 1)  # outcome slots: an outcome family has one per member
        self.nZ = nZ = bl.nZ if n_states is None else n_states
        self.ysize = bl.ysize
        self.V = V = int(self.ysize.max()) if K else 1
        self.tel_code = bl.telemetry_codes()
        self.track = bl.tracking_codes()
        self.rest = bl.rest_code
        self.owner = owner = np.full(A, -1, dtype=np.int64)
        for j, t in enumerate(dec.targets):
            owner[list(t.actions)] = j
        self.tgt_of_term = {name: j for j, t in enumerate(dec.targets) for name in t.rewards}
        self.obst = set(dec.obst_rewards)
        ydt = np.int8 if V <= 127 else (np.int16 if V <= 32767 else np.int32)
        zdt = np.int32 if bl.nZ < 2 ** 31 else np.int64
        self.term_z = np.zeros(nZ, dtype=bool)
        self.avail = np.zeros((nZ, A, V), dtype=bool)
        self.pp = np.zeros((nZ, A, O, V))
        self.pz = np.zeros((nZ, A, O, V), dtype=zdt)
        self.pg = np.zeros((nZ, A, O, K, V), dtype=ydt)
        self.r0 = np.zeros((nZ, A))
        self.paid = {}  # chunk start -> (rows, rr block (n, K, V)) of the paid (z, a) rows
        self.goals = [np.zeros((nZ, V), dtype=bool) for _ in range(K)]
        self.ev = np.zeros((max(K, 1), nZ, A), dtype=bool)
        self.touch = np.zeros((nZ, A), dtype=bool)
        self.events = set()  # chunks whose ev/touch are in (the kernel's chunks do them as they go)
        # How to read the next telemetry index and each target's next digit off a flat code.
        zs, codec = bl._zs, bl.codec
        tel = sorted(zs)
        trk = [sorted(bl._ymul[j].items()) for j in range(K)]
        self.decode = (np.array([codec.strides[c] for c in tel], dtype=np.int64),
                       np.array([m.components[c].size for c in tel], dtype=np.int64),
                       np.array([zs[c] for c in tel], dtype=np.int64),
                       np.cumsum([0] + [len(x) for x in trk]).astype(np.int64),
                       np.array([codec.strides[c] for x in trk for c, _ in x], dtype=np.int64),
                       np.array([m.components[c].size for x in trk for c, _ in x], dtype=np.int64),
                       np.array([mul for x in trk for _, mul in x], dtype=np.int64))
        self.chunk = max(1, (1 << 18) // max(1, A * O * V))  # the block evaluator keeps ~400 bytes per row alive

    def codes(self, lo: int, n: int) -> np.ndarray:
        """Flat codes of the representative states of telemetry states ``lo..lo+n-1`` (row ``zi * V + v``)."""
        V = self.V
        vv = np.tile(np.arange(V), n)
        codes = np.repeat(self.tel_code[lo:lo + n], V) + self.rest
        for j in range(self.K):
            codes += self.track[j][np.where(vv < self.ysize[j], vv, 0)]
        return codes

    def _fill(self, lo, n, codes, cols, prob):
        args = (cols, prob, self.V, lo, *self.decode, self.owner, self.ysize, self.pz, self.pg, self.pp)
        # (the numpy engine: this chunk's rows of pp and pz still hold the zeros they were made with)
        bad = self.kernels.fill_step(*args, cleared=True) if self.bl.engine == "numpy" else self.kernels.fill_step(*args)
        if bad[0] >= 0:
            r, a, _i, j = bad
            _unsound(self.bl, a, j, "changes the tracking of", int(codes[r]))

    def _keep_paid(self, lo, n, rr, actions=None):
        """The paid ``(z, a)`` rows of ``rr`` (``(n, A, K, V)``); ``actions``: the only actions that may be paid, as
        rows of an action-major array (``rr`` its transpose; else ``rr`` is C-contiguous)."""
        A = self.A
        per_row = self.K * self.V
        if actions is not None:  # each action's rows holding a nonzero, then (z, a) in order
            base = rr.transpose(1, 0, 2, 3)
            got = [np.flatnonzero((base[a].reshape(n, per_row) != 0.0).any(axis=1)) * A + a for a in sorted(actions)]
            nz_rows = np.sort(np.concatenate(got)) if got and per_row else np.zeros(0, dtype=np.int64)
            if nz_rows.size:
                zi = nz_rows // A
                self.paid[lo] = (lo * A + nz_rows, rr[zi, nz_rows - zi * A])
            return
        # the rows holding a nonzero (numpy's any over a short last axis is slow; few rows are paid)
        nz_rows = unique_ints(np.flatnonzero(rr) // per_row) if per_row else np.zeros(0, dtype=np.int64)
        if nz_rows.size:
            self.paid[lo] = (lo * A + nz_rows, rr.reshape(n * A, self.K, self.V)[nz_rows])

    def numpy_chunk(self, lo: int) -> None:
        """Telemetry states ``lo..`` by the numpy block evaluator."""
        kernels, bl, V, A, K = self.kernels, self.bl, self.V, self.A, self.K
        n = min(self.nZ, lo + self.chunk) - lo
        codes = self.codes(lo, n)
        block = bl.flat.batch_block(codes)
        term, av, cols, probs, entries, _R, parts = _evaluate(bl.flat, block)
        self.term_z[lo:lo + n] = term.reshape(n, V)[:, 0]
        prob = entries.astype(np.float64) if probs is None else np.where(entries, probs, 0.0)
        if bl.engine != "numpy":  # the numba kernel's signature (the numpy engine reads the live slots only)
            cols = np.ascontiguousarray(cols, dtype=np.int64)
        self._fill(lo, n, codes, cols, np.ascontiguousarray(prob))
        sl = slice(lo, lo + n)
        self.avail[sl] = av.reshape(n, V, A).transpose(0, 2, 1)
        # the numpy engine: the target rewards action-major (a term writes only its action's rows, and only
        # those are read back; the numba kernel's signature wants them C-contiguous)
        paid_actions = set() if bl.engine == "numpy" else None
        rr = np.zeros((A, n, K, V)).transpose(1, 0, 2, 3) if paid_actions is not None else np.zeros((n, A, K, V))
        av2 = np.ascontiguousarray(av)
        for name, per_action in parts.items():
            j = self.tgt_of_term.get(name)
            if name not in self.obst and j is None:
                continue
            for a, arr in enumerate(per_action):
                if arr is None:
                    continue
                val = np.ascontiguousarray(np.broadcast_to(np.asarray(arr, dtype=np.float64), (n * V,)))
                val.flags.writeable = False  # copied or not, one array type: one numba signature to load
                bad = kernels.add_term(val, av2, V, a, -1 if j is None else j, name in self.obst, self.owner,
                                       self.ysize, self.r0, lo, rr)
                if bad >= 0:
                    _unsound(bl, a, j, "pays a reward of", int(codes[bad]))
                if paid_actions is not None and j is not None and name not in self.obst:
                    paid_actions.add(a)
        for j, t in enumerate(bl.structure.targets):
            with np.errstate(all="ignore"):
                g = np.broadcast_to(np.asarray(block.ev.value(t.goal)), (n * V,)).reshape(n, V)
            self.goals[j][sl] = g
        self._keep_paid(lo, n, rr, paid_actions)

    def generated_kernel(self):
        """The model's flat-step kernel if this split uses one (:func:`step_kernel`), with what it reads set up."""
        bl = self.bl
        gen = step_kernel(bl)
        if gen is None:
            return None
        from ..lower import jit
        from ..lower.codegen import reward_applies

        m = bl.ir
        T = len(m.rewards)
        self.term_target = np.array([self.tgt_of_term.get(t.name, -1) for t in m.rewards], dtype=np.int64)
        self.term_obst = np.array([t.name in self.obst for t in m.rewards], dtype=bool)
        self.applies = np.array([[reward_applies(t, a) for a in range(self.A)] for t in m.rewards],
                                dtype=bool).reshape(T, self.A)
        try:  # compile or load it here, not on the pool's threads
            self._run_kernel(gen, np.zeros(0, dtype=np.int64))
        except jit.KernelFailure:
            if jit.setting() == "always":
                raise
            return None
        return gen

    def _run_kernel(self, gen, codes):
        from ..lower import jit

        N, A, O = codes.size, self.A, self.O
        # What the kernel writes at every state, or is read only where written, is not cleared first.
        out = (np.empty(N, dtype=bool), np.zeros((N, A), dtype=bool), np.empty((N, A, O, 1 + self.K), dtype=np.int64),
               np.zeros((N, A, O)), np.empty((len(self.bl.ir.rewards), A, N)), np.empty((N, self.K), dtype=bool))
        bad = jit.new_bad()[0]
        flagged = gen.step(0, N, codes, *out, bad) < 0
        return out, flagged

    def kernel_chunk(self, gen, lo: int):
        """Telemetry states ``lo..`` by the generated kernel (on a pool thread: writes only its own rows).
        Returns None, an ``E701`` error to raise, or ``"numpy"`` where the kernel flagged a state."""
        bl, V, A, K = self.bl, self.V, self.A, self.K
        n = min(self.nZ, lo + self.chunk) - lo
        codes = self.codes(lo, n)
        (term, mask, nums, probs, parts, goals), flagged = self._run_kernel(gen, codes)
        if flagged:
            return "numpy"
        self.term_z[lo:lo + n] = term.reshape(n, V)[:, 0]
        paid_rows = np.empty(n * A, dtype=np.int64)  # touched only as far as rows are paid
        paid_vals = np.empty((n * A, K, V))
        fr, fa, _fi, fj, bt, ba, brow, n_paid = self.kernels.fill_chunk(
            nums, probs, mask, parts, self.term_target, self.term_obst, self.applies, V, lo, self.owner, self.ysize,
            self.pz, self.pg, self.pp, self.avail, self.r0, self.ev, self.touch, paid_rows, paid_vals)
        try:
            if fr >= 0:
                _unsound(bl, fa, fj, "changes the tracking of", int(codes[fr]))
            if bt >= 0:
                _unsound(bl, ba, int(self.term_target[bt]), "pays a reward of", int(codes[brow]))
        except MdpdslError as exc:
            return exc
        for j in range(K):
            self.goals[j][lo:lo + n] = goals[:, j].reshape(n, V)
        if n_paid:
            self.paid[lo] = (lo * A + paid_rows[:n_paid], paid_vals[:n_paid].copy())
        self.events.add(lo)
        return None

    def finish(self):
        """The :class:`~.kernels.FlatStep` and the goals, once every chunk is in."""
        nZ, A, K, V = self.nZ, self.A, self.K, self.V
        paid = [self.paid[lo] for lo in sorted(self.paid)]
        rrow = np.full(nZ * A, -1, dtype=np.int32)
        if paid:
            rows = np.concatenate([r for r, _ in paid])
            rrv = np.concatenate([v for _, v in paid])
            rrow[rows] = np.arange(rows.size, dtype=np.int32)
        else:
            rrv = np.zeros((1, max(K, 1), V))
        rrow = rrow.reshape(nZ, A)
        ev, touch = self.ev, self.touch
        if len(self.events) < len(range(0, nZ, self.chunk)):  # some chunks by numpy: their events here, all again
            ev[...] = False
            touch[...] = False
            self.kernels.step_events(self.pp, self.avail, self.pg, self.ysize, self.owner, rrow, rrv, ev, touch)
        F = self.kernels.FlatStep(np.int64(nZ), np.int64(nZ // self.bl.ir.clock.size), np.int64(K), np.int64(A),
                                  np.int64(self.O), self.ysize, self.term_z, self.avail, self.pp, self.pz, self.pg,
                                  self.r0, rrow, rrv, self.owner, touch, ev)
        return F, self.goals


def _unsound(bl, a: int, i: int, what: str, code: int):
    """``E701``: a target's own action ``a`` changes or pays another target ``i``."""
    dec = bl.structure
    m = dec.ir
    j = next(q for q, t in enumerate(dec.targets) if a in t.actions)
    raise MdpdslError(Diagnostic(
        "E701", f"the decomposition is unsound: action '{m.actions[a].name}' belongs to target "
                f"'{dec.targets[j].label}' but {what} target '{dec.targets[i].label}'",
        m.actions[a].span, m.path, example_state=bl.codec.state(int(code)),
        hint="let a target's own actions change only that target's tracking and pay only its rewards "
             "(index the reward by the target and tie it to the action: reward tgts r[k in S] : ... on act[k])"),
        {m.path: m.text})


# ---------------------------------------------------------------- low levels and options

@dataclass
class ExactLow:
    """One option of the exact fidelity: a target's low level (or finish) solved for one exit value."""

    label: str
    target: Optional[int]  # index into the targets; None = finish
    exit: str  # "continue" or "pairs"
    ysize: int
    values: Optional[np.ndarray] = field(repr=False)  # (nZ * Y,) low-level value at (z, y) -> z * Y + y (continue
    # options only; see ExactLow.release_values)
    actions: np.ndarray  # (nZ * Y,) flat action of the low-level policy (-1: none)
    reach: np.ndarray  # (nZ * Y,) something of the target can still be collected (all True for finish)
    goal: np.ndarray  # (nZ * Y,) goal[k] holds (reported; the low level runs on past it)
    requires: tuple = (-1, 0)  # (target j, digit): offered only where j has that digit (-1: anywhere)
    stop: Optional[np.ndarray] = field(default=None, repr=False)
    om: Optional[tuple] = field(default=None, repr=False)  # option model ends and weights (build_options) until the
    # high level takes it over (see ExactHighLevel.option_arrays)
    iterations: int = 0
    solve_seconds: float = 0.0
    option_seconds: float = 0.0
    compile_seconds: float = 0.0
    flat: object = field(default=None, repr=False)  # the FlatStep it was solved on, attached by BiLevel
    _spec: object = field(default=None, repr=False)

    @property
    def spec(self):
        """The low level's IR (:class:`~mdpdsl.bilevel.structure.LowLevelIR`), derived on first use from the
        decomposition it belongs to (solving does not need it), or None."""
        if self._spec is None and getattr(self, "_bl", None) is not None:
            self._spec = self._bl.low_level_spec(self.target)
        return self._spec

    @spec.setter
    def spec(self, value):
        self._spec = value

    @property
    def n_states(self) -> int:
        return int(self.actions.size)

    def release_values(self, bl, F) -> None:
        """Drop the values (nothing of the solve reads them once the options are built: only reports and
        saved missions do) and solve the low level again, the same way, if they are asked for."""
        if self.__dict__.get("_values") is not None:
            self.__dict__["_values"] = None
            self.__dict__["_solve_again"] = (bl, F)

    def _values_again(self):
        bl, F = self.__dict__.pop("_solve_again")
        k = self.target
        values, _actions, _sweeps = _solve(bl, F, -1 if k is None else k, self.ysize, _allowed(bl, k), None,
                                           self.reach)
        return values

    # The views below match the other fidelities' LowLevel (reports, executors, experiments read them).
    @property
    def policy(self):
        """Values, flat actions and sweeps of the low-level policy (states as ``z * Y + y``)."""
        from types import SimpleNamespace

        return SimpleNamespace(values=self.values, actions=self.actions, iterations=self.iterations,
                               backend="backward" if self.iterations else "")

    @property
    def option(self):
        """The option model: ``reward``, ``stops``, ``end`` (CSR, weights ``P * gamma^tau``; None for options the
        controller models lazily)."""
        from types import SimpleNamespace

        import scipy.sparse as sp

        got = self._hl.option_arrays(self._o) if getattr(self, "_hl", None) is not None else None
        if got is None:  # the controller's own options are modelled lazily, where it goes
            return SimpleNamespace(reward=None, stops=self.stop, end=None)
        eptr, ends, ew, reward = got
        end = sp.csr_array((ew, ends, eptr), shape=(self.n_states, self.n_states))
        return SimpleNamespace(reward=reward, stops=self.stop, end=end)

    @property
    def model(self):
        """The low level as a :class:`~mdpdsl.model.CompiledModel` (built on first use; see :func:`to_compiled`)."""
        got = self.__dict__.get("_model")
        if got is None:
            got = to_compiled(self._bl, self)[0]
            self.__dict__["_model"] = got
        return got


def _get_values(low):
    got = low.__dict__.get("_values")
    if got is None and "_solve_again" in low.__dict__:
        got = low.__dict__["_values"] = low._values_again()
    return got


def _set_values(low, values):
    low.__dict__["_values"] = values
    low.__dict__.pop("_solve_again", None)


ExactLow.values = property(_get_values, _set_values, doc="The low level's values (``None`` for the exit-value "
                           "options; solved again on first use after :meth:`ExactLow.release_values`).")


def action_dtype(F) -> type:
    """The dtype of the options' flat actions (``-1``: none): int16 while the actions fit."""
    return np.int16 if int(F.n_actions) < 2 ** 15 else np.int64


def _allowed(bl, k: Optional[int]) -> np.ndarray:
    """Flat actions of low level ``k``: the shared ones and ``k``'s own."""
    dec = bl.structure
    out = np.zeros(len(dec.ir.actions), dtype=bool)
    out[dec.low_level_actions(k)] = True
    return out


def _batched(bl, F, levels) -> bool:
    """Whether ``levels`` (``(t, Y, allowed)``) are solved all at once (:func:`.nplow.low_levels`): with the
    numpy engine on a small sparse split, where each clock layer's step costs mostly a fixed cost per numpy
    call, paid once for all levels instead of once per level (:func:`.nplow.levels_at_once`; the numba
    kernels have no such cost: they run level by level on threads)."""
    return bl.engine == "numpy" and bl.backend == "backward" and bl.max_iter is None \
        and bl.kernels.levels_at_once(F, levels)


def solve_targets(bl, F, goals, ks, executor=None) -> list:
    """:func:`solve_target` of each of ``ks`` (the targets' indices, ``None`` for finish), on ``executor`` (a
    thread pool) if given, or all in one sweep (:func:`_batched`)."""
    Ys = [1 if k is None else int(bl.ysize[k]) for k in ks]
    levels = [(-1 if k is None else k, Y, _allowed(bl, k)) for k, Y in zip(ks, Ys, strict=True)]
    if not _batched(bl, F, levels):
        if executor is None:
            return [solve_target(bl, F, goals, k) for k in ks]
        return list(executor.map(lambda k: solve_target(bl, F, goals, k), ks))
    for k in ks:
        _check_goal(bl, goals, k)
    t0 = time.perf_counter()
    nZ = int(F.nZ)
    values = [np.zeros(nZ * Y) for Y in Ys]
    actions = [np.full(nZ * Y, -1, dtype=action_dtype(F)) for Y in Ys]
    own = [None if k is None else np.zeros(nZ * Y, dtype=bool) for k, Y in zip(ks, Ys, strict=True)]
    reach = [None if k is None else np.ones(nZ * Y, dtype=bool) for k, Y in zip(ks, Ys, strict=True)]
    pairs = bl.kernels.low_levels(F, levels, float(bl.ir.discount), values, actions, own, reach)
    if pairs is not None:  # solve_variants reuses them (and drops them)
        bl.__dict__["_level_pairs"] = (pairs, list(ks))
    dt = (time.perf_counter() - t0) / max(len(ks), 1)
    return [ExactLow(FINISH if k is None else bl.targets[k], k, "continue", Y, v, a,
                     np.ones(nZ, dtype=bool) if r is None else r,
                     goals[k][:, :Y].reshape(-1) if k is not None else np.zeros(nZ, dtype=bool),
                     iterations=int(bl.ir.clock.size), solve_seconds=dt)
            for k, Y, v, a, r in zip(ks, Ys, values, actions, reach, strict=True)]


def _check_goal(bl, goals, k: Optional[int]) -> None:
    """``E702`` when target ``k``'s goal can never hold."""
    if k is not None and not goals[k][:, :int(bl.ysize[k])].any():
        m = bl.ir
        raise MdpdslError(Diagnostic("E702", f"goal[{bl.targets[k]}] can never hold: no state satisfies it",
                                     m.spans.get("goal") or m.spans.get("model"), m.path,
                                     hint="check the goal declaration (or, without one, that the target's bool "
                                          "tracking components can all become true)"), {m.path: m.text})


def solve_target(bl, F, goals, k: Optional[int]) -> ExactLow:
    """Target ``k``'s ``continue`` option (``None``: finish): what is reachable, the low level's values and policy.

    Raises ``E702`` when the target's goal can never hold.
    """
    kernels = bl.kernels

    t0 = time.perf_counter()
    nZ = int(F.nZ)
    t = -1 if k is None else k
    Y = 1 if k is None else int(bl.ysize[k])
    _check_goal(bl, goals, k)
    allowed = _allowed(bl, k)
    own = np.zeros(nZ * Y, dtype=bool)
    reach = np.ones(nZ * Y, dtype=bool)
    if k is not None:
        kernels.low_reach(F, t, Y, allowed, own, reach)
    values, actions, iterations = _solve(bl, F, t, Y, allowed, None, reach)
    goal = goals[k][:, :Y].reshape(-1) if k is not None else np.zeros(nZ, dtype=bool)
    return ExactLow(FINISH if k is None else bl.targets[k], k, "continue", Y, values, actions, reach, goal,
                    iterations=iterations, solve_seconds=time.perf_counter() - t0)


def solve_variants(bl, F, base: list, executor=None) -> list:
    """The targets' options with exit values: ``next`` and ``pairs`` (see :data:`EXITS`), in that order.

    Target k's leg ends once nothing of k is left (``~reach``), worth there
    - ``next``: the largest other target's continue value (that target as in the initial states), at
      least the finish value — one option per target;
    - ``pairs`` ("k, then j"): j's continue value with j's digit ``y``, at least the finish value — one
      per ordered pair and per digit of ``j`` from which something of ``j`` can still be collected, offered
      only where ``j`` has that digit.
    All exit values of one target are solved in one pass over its transitions.
    """
    K = bl.n_targets
    shared = bl.__dict__.pop("_level_pairs", None)  # set up by solve_targets
    if K < 2 or not any(e in bl.exits for e in ("next", "pairs")):
        return []
    fin = np.asarray(base[K].values)
    y0 = bl.initial_tracking()
    per = {}
    for j in range(K):
        lj = base[j]
        for y in range(lj.ysize):
            if lj.reach[y::lj.ysize].any():  # something of j is left from this digit on
                per[j, y] = np.maximum(lj.values[y::lj.ysize], fin)
    jobs = []  # per target: [(label, exit, requires, h)]
    for k in range(K):
        todo = []
        if "next" in bl.exits:
            h = fin.copy()
            for j in range(K):
                if j != k and (j, y0[j]) in per:
                    np.maximum(h, per[j, y0[j]], out=h)
            todo.append((bl.targets[k] + NEXT, "next", (-1, 0), h))
        if "pairs" in bl.exits:
            todo += [(bl.pair_label(k, j, y), "pairs", (j, y), h) for (j, y), h in per.items() if j != k]
        jobs.append(todo)

    if _batched(bl, F, [(k, base[k].ysize, _allowed(bl, k)) for k in range(K) if jobs[k]]):
        return _variants_at_once(bl, F, base, jobs, shared)

    def run(k):
        todo = jobs[k]
        if not todo:
            return []
        t0 = time.perf_counter()
        lk = base[k]
        Hm = np.stack([h for *_x, h in todo])
        actions, iterations = _solve_exits(bl, F, k, lk.ysize, _allowed(bl, k), Hm, lk.reach)
        dt = (time.perf_counter() - t0) / len(todo)
        # these options' values are not used again (only their policies): not kept
        return [ExactLow(label, k, exit, lk.ysize, None, actions[m], lk.reach, lk.goal, req,
                         iterations=iterations, solve_seconds=dt)
                for m, (label, exit, req, _h) in enumerate(todo)]

    got = [run(k) for k in range(K)] if executor is None else list(executor.map(run, range(K)))
    by_exit = {e: [low for lows in got for low in lows if low.exit == e] for e in ("next", "pairs")}
    return by_exit["next"] + by_exit["pairs"]


def _variants_at_once(bl, F, base, jobs, shared=None) -> list:
    """:func:`solve_variants`'s options (``jobs``: per target its ``(label, exit, requires, h)``) in one sweep
    (:func:`.nplow.low_levels_exits`; ``shared``: the pairs :func:`solve_targets` set up, and its targets)."""
    t0 = time.perf_counter()
    ks = [k for k, todo in enumerate(jobs) if todo]
    if not ks:
        return []
    nZ = int(F.nZ)
    levels = [(k, base[k].ysize, _allowed(bl, k)) for k in ks]
    H = [np.ascontiguousarray(np.stack([h for *_x, h in jobs[k]], axis=1)) for k in ks]
    actions = [np.full((len(jobs[k]), nZ * base[k].ysize), -1, dtype=action_dtype(F)) for k in ks]  # rows: options
    if shared is not None:
        shared = (shared[0], [shared[1].index(k) for k in ks]) if all(k in shared[1] for k in ks) else None
    bl.kernels.low_levels_exits(F, levels, H, [base[k].reach for k in ks], float(bl.ir.discount),
                                [a.T for a in actions], shared)
    dt = (time.perf_counter() - t0) / sum(len(jobs[k]) for k in ks)
    out = []
    for k, acts in zip(ks, actions, strict=True):
        lk = base[k]
        # these options' values are not used again (only their policies): not kept
        out += [ExactLow(label, k, exit, lk.ysize, None, acts[m], lk.reach, lk.goal, req,
                         iterations=int(bl.ir.clock.size), solve_seconds=dt)
                for m, (label, exit, req, _h) in enumerate(jobs[k])]
    by_exit = {e: [low for low in out if low.exit == e] for e in ("next", "pairs")}
    return by_exit["next"] + by_exit["pairs"]


def _solve_exits(bl, F, t, Y, allowed, H, reach):
    """Flat actions (one row per exit value ``H[m]``) and sweeps of a target's low level (the values are
    not kept: only these options' policies are used)."""
    kernels = bl.kernels

    if bl.backend != "backward" or bl.max_iter is not None:
        got = [_generic_solve(bl, F, t, Y, allowed, h, reach) for h in H]
        return np.stack([g[1] for g in got]), got[0][2]
    S = int(F.nZ) * Y
    values = np.zeros((S, H.shape[0]))
    actions = np.full((S, H.shape[0]), -1, dtype=action_dtype(F))
    kernels.low_solve_exits(F, t, Y, allowed, np.ascontiguousarray(H.T), reach, float(bl.ir.discount), values, actions)
    del values
    return np.ascontiguousarray(actions.T), int(bl.ir.clock.size)


def _solve(bl, F, t, Y, allowed, exit_h, reach):
    """Values, flat actions and sweeps of a low level (with the leg's exit value ``exit_h``, if any)."""
    kernels = bl.kernels

    if bl.backend != "backward" or bl.max_iter is not None:
        return _generic_solve(bl, F, t, Y, allowed, exit_h, reach)
    nZ = int(F.nZ)
    values = np.zeros(nZ * Y)
    actions = np.full(nZ * Y, -1, dtype=action_dtype(F))
    h = exit_h if exit_h is not None else np.zeros(nZ)
    kernels.low_solve(F, t, Y, allowed, h, exit_h is not None, reach, float(bl.ir.discount), values, actions)
    return values, actions, int(bl.ir.clock.size)


def _generic_solve(bl, F, t, Y, allowed, exit_h, reach):
    """Solve a low level with the configured backend (e.g. value iteration with an iteration cap)."""
    import scipy.sparse as sp

    from ..model import CompiledModel, RewardParts, StateCodec
    from ..solvers.registry import solve

    nZ, O = int(F.nZ), int(F.n_out)
    acts = np.flatnonzero(allowed)
    S, na = nZ * Y, acts.size
    z = np.repeat(np.arange(nZ), Y)
    y = np.tile(np.arange(Y), nZ)
    done = ~reach if exit_h is not None else np.zeros(S, dtype=bool)
    live = ~F.term_z[z] & ~done
    mask = F.avail[z[:, None], acts[None, :], y[:, None]] & live[:, None]
    p = F.pp[z[:, None, None], acts[None, :, None], np.arange(O)[None, None, :], y[:, None, None]]
    z2 = F.pz[z[:, None, None], acts[None, :, None], np.arange(O)[None, None, :], y[:, None, None]].astype(np.int64)
    y2 = F.pg[z[:, None, None], acts[None, :, None], np.arange(O)[None, None, :], t, y[:, None, None]].astype(np.int64) \
        if t >= 0 else np.zeros_like(z2)
    s2 = z2 * Y + y2
    R = F.r0[z[:, None], acts[None, :]].copy()
    if t >= 0:
        rows = F.rrow[z[:, None], acts[None, :]]
        R += np.where(rows >= 0, F.rrv[np.maximum(rows, 0), t, y[:, None]], 0.0)
    keep = (p > 0) & mask[:, :, None]
    if exit_h is not None:
        # The exit value counts on the step that ends the leg.
        into = keep & done[s2] & ~F.term_z[z2]
        R += bl.ir.discount * np.where(into, p * exit_h[z2], 0.0).sum(axis=2)
        keep &= ~done[s2]
    R = np.where(mask, R, 0.0)
    counts = keep.sum(axis=2).reshape(-1)
    indptr = np.zeros(S * na + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    P = sp.csr_array((p[keep], s2[keep], indptr), shape=(S * na, S))
    layers = np.arange(0, S + 1, Y * int(F.zlayer), dtype=np.int64)
    codec = StateCodec([], [], None)
    model = CompiledModel("low", bl.ir.discount, [bl.ir.actions[a].name for a in acts], P, R, mask, F.term_z[z] | done,
                          np.zeros(1, dtype=np.int64), np.ones(1), codec, RewardParts([], [], S, na), layers, "t")
    pol = solve(model, bl.backend, max_iter=bl.max_iter)
    actions = np.where(pol.actions >= 0, acts[np.maximum(pol.actions, 0)], -1)
    values = np.where(done & ~F.term_z[z], exit_h[z] if exit_h is not None else 0.0, pol.values)
    return np.asarray(values, dtype=np.float64), actions.astype(action_dtype(F)), int(pol.iterations)


def _option_stops(bl, F, lows, loff, pol, stop, ev_count, seconds, sweep: bool, run) -> None:
    """Every option's stops into its slice of ``stop`` (``low.stop`` a view), timed into ``seconds``."""
    kernels = bl.kernels
    if sweep:
        t0 = time.perf_counter()
        kernels.option_stops_of(F, [-1 if low.target is None else low.target for low in lows],
                                [low.ysize for low in lows], loff, pol, [low.reach for low in lows],
                                ev_count, stop)
        for o, low in enumerate(lows):
            low.stop = stop[loff[o]:loff[o + 1]]
        seconds += (time.perf_counter() - t0) / max(len(lows), 1)
        return

    def stops(o):
        t0 = time.perf_counter()
        low = lows[o]
        sl = slice(int(loff[o]), int(loff[o + 1]))
        kernels.option_stops(F, -1 if low.target is None else low.target, low.ysize, pol[sl], low.reach, ev_count,
                             stop[sl])
        low.stop = stop[sl]
        seconds[o] += time.perf_counter() - t0

    run(stops, range(len(lows)))


def build_options(bl, F, lows) -> tuple:
    """Stops and option models of every option (in place).

    Every option's policy and stops go into one array each over all options
    (the options' own become views of them); the high level's own options
    (the first ``n_hl``) write their rows' rewards and row pointers straight
    into one array each (one row per state that does not stop: see
    :data:`~.layout.Opts`).  Returns ``(loff, pol, stop, orank, eptr, rewards)``;
    the ends stay per option (``low.om``) until :meth:`ExactHighLevel._concatenate`.
    """
    from .layout import ROW_SHIFT, row_ranks

    kernels = bl.kernels

    gamma = float(bl.ir.discount)
    ev_count = F.ev.sum(axis=0, dtype=np.int32) if bl.n_targets else np.zeros((int(F.nZ), int(F.n_actions)),
                                                                              dtype=np.int32)
    loff = np.zeros(len(lows) + 1, dtype=np.int64)
    np.cumsum([low.n_states for low in lows], out=loff[1:])
    n_hl = sum(1 for low in lows if low.exit in HIGH_LEVEL_EXITS)
    pol = np.empty(int(loff[-1]), dtype=action_dtype(F))
    stop = np.empty(int(loff[-1]), dtype=bool)
    for o, low in enumerate(lows):  # the low levels' policies (an exit-value solve's rows share one array) joined
        pol[loff[o]:loff[o + 1]] = low.actions
        low.actions = pol[loff[o]:loff[o + 1]]
    _load_option_kernels(bl, F, ev_count, pol, stop, gamma)
    seconds = np.zeros(len(lows))

    # A small split on the numpy engine: its options in one sweep, in turn (numpy's cost per call dominates and
    # threads fight over the GIL); a larger one option by option on the pool (each call's arrays stay small).
    sweep = bl.engine == "numpy" and int(loff[n_hl]) <= SWEEP_MAX_STATES
    run = _run_all(len(lows), parallel=not sweep)
    _option_stops(bl, F, lows, loff, pol, stop, ev_count, seconds, sweep, run)
    ev_count = None  # only the stops read it: freed before the option models allocate
    orank = row_ranks(stop[:int(loff[n_hl])], ROW_SHIFT)
    roff = np.zeros(n_hl + 1, dtype=np.int64)
    np.cumsum([low.n_states - int(np.count_nonzero(low.stop)) for low in lows[:n_hl]], out=roff[1:])
    eptr = np.zeros(int(roff[-1]) + 1, dtype=np.int64)
    ropt = np.empty(int(roff[-1]))

    def model(o):  # the controller's own options get their models where it goes
        t0 = time.perf_counter()
        low = lows[o]
        lo, hi, rlo, rhi = int(loff[o]), int(loff[o + 1]), int(roff[o]), int(roff[o + 1])
        low.om = kernels.option_model(F, -1 if low.target is None else low.target, low.ysize, pol[lo:hi],
                                      stop[lo:hi], gamma, ropt[rlo:rhi], eptr[rlo + 1:rhi + 1])
        seconds[o] += time.perf_counter() - t0

    if sweep:
        t0 = time.perf_counter()
        got = kernels.option_models(F, [-1 if low.target is None else low.target for low in lows[:n_hl]],
                                    [low.ysize for low in lows[:n_hl]], loff[:n_hl + 1], pol, stop, gamma, ropt,
                                    eptr[1:])
        for low, om in zip(lows[:n_hl], got, strict=True):
            low.om = om
        seconds[:n_hl] += (time.perf_counter() - t0) / max(n_hl, 1)
    else:
        run(model, range(n_hl))
        for o in range(1, n_hl):  # each option's row ends count from 0: shift them past the options before it
            eptr[roff[o] + 1:roff[o + 1] + 1] += eptr[roff[o]]
    for o, low in enumerate(lows):
        low.option_seconds = float(seconds[o])
    return loff, pol, stop, orank, eptr, ropt


#: The numpy engine builds the options of a split in one sweep over the clock layers, in turn, while the high
#: level's options have at most this many states (the helicopter: 58 k; past it the sweep's arrays outgrow the
#: caches: sample_return's 0.96 M took 3.6 s that way, 2.1 s option by option on two threads).
SWEEP_MAX_STATES = 1 << 18


def _run_all(n: int, parallel: bool = True):
    """``run(f, items)``: ``f`` over ``items`` in a pool of this machine's cores (the kernels release the GIL;
    each option writes its own slices), or in turn (``parallel=False``: a small split on the numpy engine,
    whose many small calls hold the GIL: threads only fight over it)."""
    workers = max(1, min(n, os.cpu_count() or 1)) if parallel else 1

    def run(f, items):
        if workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(f, items))
        else:
            for i in items:
                f(i)

    return run


def _call_option_kernels(bl, F, ev_count, pol, stop, gamma) -> None:
    """The option kernels on an empty option (numba: loads them from its cache)."""
    kernels = bl.kernels
    t = 0 if bl.n_targets else -1
    kernels.option_stops(F, t, 0, pol[:0], np.zeros(0, dtype=bool), ev_count, stop[:0])
    kernels.option_model(F, t, 0, pol[:0], stop[:0], gamma, np.zeros(0), np.zeros(0, dtype=np.int64))


def load_kernels(bl, F) -> None:
    """Load every kernel the rest of the solve and the controller's evaluation call (numba: from its cache), on
    empty inputs of the types they get, right after the flat step (numba engine only).

    Loading a cached kernel maps ~40-55 MB of LLVM's library code back in (:mod:`mdpdsl.lower.llvmpages`), and
    each phase's first call used to load its kernels on top of everything the solve had built by then (the
    controller's, at the evaluation, on top of the flat step, the options and the high level: the peak).  Here
    LLVM's code is still mapped from the flat step's loads and only the flat step is built; the caller
    releases it once.  A kernel later called on other types (a split past 2**31 ends) just loads then."""
    if bl.engine != "numba":
        return
    kernels = bl.kernels
    nothing = np.zeros(0, dtype=bool)
    pol = np.zeros(0, dtype=action_dtype(F))
    gamma = float(bl.ir.discount)
    t = 0 if bl.n_targets else -1
    if bl.backend == "backward" and bl.max_iter is None:  # else the low levels are solved by the backend
        allowed = _allowed(bl, None)
        if bl.n_targets:
            kernels.low_reach(F, t, 0, allowed, nothing, nothing)
        kernels.low_solve(F, t, 0, allowed, np.zeros(0), False, nothing, gamma, np.zeros(0), pol)
        if bl.n_targets >= 2 and any(e in bl.exits for e in ("next", "pairs")):
            kernels.low_solve_exits(F, t, 0, allowed, np.zeros((0, 1)), nothing, gamma, np.zeros((0, 1)),
                                    np.zeros((0, 1), dtype=pol.dtype))
    _call_option_kernels(bl, F, np.zeros((0, 0), dtype=np.int32), pol, nothing, gamma)
    bl.__dict__["_loaded_kernels"] = ExactHighLevel.load_kernels(bl, F)
    if bl.backend == "backward" and bl.max_iter is None:  # (another backend's solver loads kernels of its own)
        bl.__dict__["_kernel_signatures"] = _kernel_signatures(kernels)


def _kernel_signatures(kernels) -> int:
    """How many compiled variants the kernels of a module (or a namespace dict) have loaded (numba dispatchers'
    ``signatures``)."""
    names = kernels if isinstance(kernels, dict) else vars(kernels)
    return sum(len(v.signatures) for v in names.values() if isinstance(getattr(v, "signatures", None), list))


def release_after(bl) -> None:
    """After a phase of the solve: drop LLVM's code that its kernels' loads mapped back in
    (:func:`~mdpdsl.lower.llvmpages.release_llvm_pages`, which reads ``/proc/self/smaps``: 5-40 ms), unless it
    loaded none since :func:`load_kernels` (then nothing was mapped back)."""
    from ..lower.llvmpages import release_llvm_pages

    seen = bl.__dict__.get("_kernel_signatures")
    if seen is not None:
        now = _kernel_signatures(bl.kernels)
        if now == seen:
            return
        bl.__dict__["_kernel_signatures"] = now
    release_llvm_pages()


def _load_option_kernels(bl, F, ev_count, pol, stop, gamma) -> None:
    """Load the option kernels (numba: from its cache) on an empty option, then drop the LLVM code that maps
    back in (:mod:`mdpdsl.lower.llvmpages`) before the options allocate: the phase's peak then holds no LLVM
    (nothing to drop where :func:`load_kernels` loaded them)."""
    if bl.engine != "numba":
        return
    from ..lower.heap import map_large_blocks, trim_heap
    from ..lower.llvmpages import release_llvm_pages

    if "_loaded_kernels" not in bl.__dict__:
        _call_option_kernels(bl, F, ev_count, pol, stop, gamma)
        release_llvm_pages()
    # A large split's options and tables are made of arrays of a few MB: from here on they are mapped on their
    # own, so that what is freed leaves the resident set (and what the earlier phases left free is given back).
    map_large_blocks()
    trim_heap()


def _first_row(op, g: int) -> int:
    """How many of the high level's option states before ``g`` run (do not stop): the row of ``g`` if it runs."""
    b = g >> int(op.rshift)
    if b >= op.Orank.size:
        return int(op.Eptr.size - 1)
    return int(op.Orank[b]) + int(np.count_nonzero(~op.stop[b << int(op.rshift):g]))


def _prim_states(F):
    """Where primitive steps are offered, and which: at every telemetry state, the actions that are events
    (a target's own action, or a step that may change a target's tracking or pay it)."""
    pact = (F.touch | (F.owner >= 0)[None, :]) & _any_last(F.avail) & ~F.term_z[:, None]
    return _any_last(pact), pact


def _any_last(x):
    """``x.any(axis=-1)`` of a bool array; a short last axis of a C-contiguous one is read as one integer of its
    bytes (numpy's reductions over a short last axis are slow)."""
    width = x.shape[-1]
    if width in (1, 2, 4, 8) and x.flags.c_contiguous:
        return x.view(np.dtype(f"u{width}"))[..., 0] != 0
    return x.any(axis=-1)


def build_high_level(bl, F, lows) -> "ExactHighLevel":
    if bl.engine == "numba":  # a large split: the continue options' values are not kept (reports solve again);
        for low in lows:  # the options do not read them, so they go before the options allocate
            low.release_values(bl, F)
    built = build_options(bl, F, lows)
    return ExactHighLevel(bl, F, lows, built=built)


class ExactHighLevel:
    """The high level and the controller of the exact fidelity (a thin layer over :mod:`.kernels`).

    States are keys ``context * nZ + telemetry`` (see :mod:`.kernels`);
    :class:`~mdpdsl.bilevel.BiLevel` converts flat codes.
    """

    def __init__(self, bl, F, lows, opts=None, built=None, n_keys=None):
        kernels = bl.kernels

        K = bl.n_targets
        NO = len(lows)
        n_hl = sum(1 for low in lows if low.exit in HIGH_LEVEL_EXITS)  # the high level's own options come first
        if opts is None:
            opts = self._concatenate(bl, F, lows, n_hl, *built)
        self.opts = opts
        for o, low in enumerate(lows):  # the options' arrays now live in ``opts`` (views, not copies)
            lo, hi = int(opts.loff[o]), int(opts.loff[o + 1])
            low.actions = opts.pol[lo:hi]
            low.stop = opts.stop[lo:hi]
            low.om = None
            low._hl, low._o = self, o
        eptr = opts.Eptr
        step = 1 << 20  # the longest row, a chunk at a time: a diff of the whole array would be its size again
        max_row = max((int(np.diff(eptr[i:i + step + 1]).max(initial=0)) for i in range(0, max(eptr.size - 1, 1), step)),
                      default=0) * n_hl
        nZ = int(F.nZ)
        self.dense = dense_table(nZ * int(bl.n_contexts))
        n_keys = nZ * int(bl.n_contexts) if n_keys is None else n_keys  # (a table of fewer keys: load_kernels)
        self.n_keys = n_keys
        self.flat = F
        self.kernels = bl.kernels
        self.dims = kernels.Dims(nZ=F.nZ, zlayer=F.zlayer, K=np.int64(K), NO=np.int64(n_hl), NC=np.int64(NO),
                                 gamma=np.float64(bl.ir.discount), n_actions=F.n_actions, n_out=F.n_out,
                                 max_succ=np.int64(max_row + int(F.n_actions) * int(F.n_out) + 1),
                                 n_alt=np.int64(bl.alternatives), ties=np.bool_(bl.weigh_ties),
                                 lookahead=np.bool_(bl.lookahead))
        prim, pact = _prim_states(F)
        self.steps = kernels.Steps(term_z=F.term_z, prim=prim, pact=pact, owner=F.owner, avail=F.avail, pp=F.pp,
                                   pz=F.pz, pg=F.pg, r0=F.r0, rrow=F.rrow, rrv=F.rrv, touch=F.touch,
                                   cstride=bl.cstride, ysize=bl.ysize)
        self.data = (self.dims, self.opts, self.steps)
        self.lazy = kernels.new_lazy()
        self.table = kernels.new_table(self.dense, n_keys)
        self._memo = None
        self._loaded = set() if bl.engine == "numba" else None  # the kernels called so far (numba)
        self._preloaded = bl.__dict__.get("_loaded_kernels", frozenset())  # ... and those load_kernels loaded
        self.rollout = rounds_of(self, bl.rollout)  # the last round of rollout (see .rollout), None for none

    @classmethod
    def load_kernels(cls, bl, F) -> frozenset:
        """Load the high level's and the controller's kernels (numba: from its cache) on a high level of no
        options and no keys over ``F``, the LLVM code they map back in kept (see :func:`load_kernels`);
        returns their names (:meth:`_load`)."""
        from .layout import ROW_SHIFT, row_ranks

        none = np.zeros(0, dtype=bool)
        built = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=action_dtype(F)), none, row_ranks(none, ROW_SHIFT),
                 np.zeros(1, dtype=np.int64), np.zeros(0))
        hl = cls(bl, F, [], opts=cls._concatenate(bl, F, [], 0, *built), n_keys=1)
        names = ("hl_ensure", "ctrl_values") + (("ctrl_steps",) if bl.rollout else ())  # the rollout decides too
        for name in names:
            hl._load(name, release=False)
        return frozenset(names)

    @staticmethod
    def _concatenate(bl, F, lows, n_hl, loff, pol, stop, orank, eptr, ropt):
        """The options' :data:`~.layout.Opts`: the high level's own options' ends joined (per option until now,
        freed as they are copied); the rest is already joined (:func:`build_options`)."""
        from .layout import ROW_SHIFT, row_pointers

        kernels = bl.kernels

        eager = lows[:n_hl]
        ydt = np.int8 if int(bl.ysize.max(initial=1)) <= 127 else np.int32
        n_e = int(eptr[-1])
        eptr = row_pointers(eptr)
        ez = np.empty(n_e, dtype=np.int32)
        ey = np.empty(n_e, dtype=ydt)
        ew = np.empty(n_e)
        e_off = 0
        for low in eager:
            b, c = low.om
            m = int(b.size)
            ez[e_off:e_off + m] = b // low.ysize
            ey[e_off:e_off + m] = b % low.ysize
            ew[e_off:e_off + m] = c
            e_off += m
            low.om = None  # free as we go
        return kernels.Opts(
            otarget=np.array([-1 if low.target is None else low.target for low in lows], dtype=np.int64),
            oreq_t=np.array([low.requires[0] for low in lows], dtype=np.int64),
            oreq_y=np.array([low.requires[1] for low in lows], dtype=np.int64),
            loff=loff, pol=pol, stop=stop, rshift=np.int64(ROW_SHIFT), Orank=orank, Ropt=ropt, Eptr=eptr, Ez=ez,
            Ey=ey, Ew=ew)

    def option_arrays(self, o: int):
        """``(eptr, ends, weights, rewards)`` of option ``o``'s model per low-level state (ends as local low-level
        states; the states that stop have empty rows and reward 0), or None for the controller's own options
        (built lazily)."""
        if o >= int(self.dims.NO):
            return None
        op = self.opts
        lo, hi = int(op.loff[o]), int(op.loff[o + 1])
        run = ~op.stop[lo:hi]
        r_lo = _first_row(op, lo)
        r_hi = r_lo + int(np.count_nonzero(run))
        lens = np.zeros(hi - lo, dtype=np.int64)
        lens[run] = np.diff(op.Eptr[r_lo:r_hi + 1])
        eptr = np.zeros(hi - lo + 1, dtype=np.int64)
        np.cumsum(lens, out=eptr[1:])
        sl = slice(int(op.Eptr[r_lo]), int(op.Eptr[r_hi]))
        t = int(op.otarget[o])
        Y = int(self.steps.ysize[t]) if t >= 0 else 1
        ends = op.Ez[sl].astype(np.int64) * Y + op.Ey[sl]
        rewards = np.zeros(hi - lo)
        rewards[run] = op.Ropt[r_lo:r_hi]
        return eptr, ends, op.Ew[sl], rewards

    @property
    def memo(self):
        if self._memo is None:
            kernels = self.kernels

            self._memo = kernels.new_memo(self.dense, self.n_keys)
        return self._memo

    @memo.setter
    def memo(self, value):
        self._memo = value

    def _load(self, name: str, release: bool = True) -> None:
        """Load kernel ``name`` (numba: from its cache) on no keys the first time, then drop the LLVM code that
        maps back in (:mod:`mdpdsl.lower.llvmpages`; not with ``release=False``) and the heap's free space
        (:mod:`mdpdsl.lower.heap`) before it allocates: the peak of its first call then holds neither.  A kernel
        :func:`load_kernels` loaded is not called again: only the heap is trimmed."""
        if self._loaded is None or name in self._loaded:
            return
        from ..lower.heap import trim_heap
        from ..lower.llvmpages import release_llvm_pages

        self._loaded.add(name)
        trim_heap()
        if name in self._preloaded:
            return
        none = np.zeros(0, dtype=np.int64)
        if name == "hl_ensure":
            self.ensure(none)
            # and the lookup every reader of values calls afterwards (a small kernel; loaded later, its LLVM
            # pages would map back on top of the controller's tables)
            self.kernels.hl_lookup(self.dense, self.table[0], self.table[1], self.table[3], none)
        elif name == "ctrl_values":
            self.base_values(none)
        elif name == "ctrl_steps":
            self.base_decide(none)
        if release:
            release_llvm_pages()
            trim_heap()

    # ---------------------------------------------------------------- the high level
    def ensure(self, keys) -> int:
        """Discover and solve the high level at ``keys`` (and everything they lead to); returns how many are new."""
        kernels = self.kernels

        keys = np.ascontiguousarray(keys, dtype=np.int64)
        if keys.size:
            self._load("hl_ensure")
        *tab, new = kernels.hl_ensure(*self.data, self.dense, *self.table, keys)
        self.table = tuple(tab)
        return int(new)

    @property
    def n_states(self) -> int:
        return int(self.table[5])

    def slots(self, keys) -> np.ndarray:
        kernels = self.kernels

        keys = np.ascontiguousarray(keys, dtype=np.int64)
        self.ensure(keys)
        return kernels.hl_lookup(self.dense, self.table[0], self.table[1], self.table[3], keys)

    def values(self, keys) -> np.ndarray:
        """The high level's value (the non-interrupting controller's exact return) at each key."""
        s = self.slots(keys)
        return np.where(s >= 0, self.table[3][np.maximum(s, 0)], 0.0)

    def best(self, keys) -> np.ndarray:
        s = self.slots(keys)
        return np.where(s >= 0, self.table[4][np.maximum(s, 0)], -1).astype(np.int64)

    def q_values(self, key: int) -> np.ndarray:
        """Q of every option and primitive step at one key (NaN: not offered)."""
        kernels = self.kernels

        self.base_decide(np.array([key], dtype=np.int64))  # solves what the controller's options need
        return kernels.state_q(*self.data, self.dense, self.table[0], self.table[1], self.table[3], self.table[4],
                               np.int64(key), self.lazy)

    # ---------------------------------------------------------------- the controller
    def decide(self, keys):
        """``(decision, flat action)`` of the controller (the rollout's, with ``rollout``) at each key (-1 at
        terminal states)."""
        if self.rollout is not None:
            return self.rollout.decide(keys)
        return self.base_decide(keys)

    def controller_values(self, keys) -> np.ndarray:
        """Exact expected discounted return of the controller (the rollout's, with ``rollout``) from each key."""
        if self.rollout is not None:
            return self.rollout.values(keys)
        return self.base_values(keys)

    def path(self, key: int, threshold: float, max_steps: int):
        """The controller's most likely path from ``key`` (see :func:`.kernels.ctrl_path`)."""
        if self.rollout is not None:
            return self.rollout.path(key, threshold, max_steps)
        return self.base_path(key, threshold, max_steps)

    def base_decide(self, keys):
        """``(decision, flat action)`` of the base controller (without the rollout) at each key."""
        kernels = self.kernels

        keys = np.ascontiguousarray(keys, dtype=np.int64)
        if keys.size:
            self._load("ctrl_steps")
        out = kernels.ctrl_steps(*self.data, self.dense, *self.table, *self.memo, self.lazy, keys)
        self.table = tuple(out[:6])
        self.memo = tuple(out[6:11])
        self.lazy = out[11]
        return out[12], out[13]

    def base_values(self, keys) -> np.ndarray:
        """Exact expected discounted return of the base controller (interrupting, without the rollout) from each key."""
        kernels = self.kernels

        keys = np.ascontiguousarray(keys, dtype=np.int64)
        if keys.size:
            self._load("ctrl_values")
        out = kernels.ctrl_values(*self.data, self.dense, *self.table, *self.memo, self.lazy, keys)
        self.table = tuple(out[:6])
        self.memo = tuple(out[6:11])
        self.lazy = out[11]
        return out[12]

    def base_path(self, key: int, threshold: float, max_steps: int):
        """The base controller's most likely path from ``key`` (see :func:`.kernels.ctrl_path`)."""
        kernels = self.kernels

        out = kernels.ctrl_path(*self.data, self.dense, *self.table, *self.memo, self.lazy, np.int64(key),
                                float(threshold), int(max_steps))
        self.table = tuple(out[:6])
        self.memo = tuple(out[6:11])
        self.lazy = out[11]
        keys, dec, act, rew, prob, end, alt_step, alt_key, alt_p = out[12:]
        return keys, dec, act, rew, prob, int(end), alt_step, alt_key, alt_p

    def edges(self, keys):
        """Offered actions and successors of solved states (see :func:`.kernels.hl_edges`)."""
        kernels = self.kernels

        keys = np.ascontiguousarray(keys, dtype=np.int64)
        self.ensure(keys)
        return kernels.hl_edges(*self.data, self.dense, self.table[0], self.table[1], self.table[3], self.table[4], keys)

    def known(self):
        """``(keys, values, decisions)`` of every state the high level has solved."""
        keys = self.table[2][:self.table[5]].copy()
        s = self.slots(keys) if keys.size else keys
        return keys, self.table[3][s], self.table[4][s]

    def restore(self, keys, values, decisions, memo_keys=None, memo_values=None, memo_decisions=None) -> None:
        """Fill the tables from saved arrays (see :mod:`mdpdsl.bilevel.io`)."""
        kernels = self.kernels

        self.table = tuple(kernels.hl_restore(self.dense, *self.table, np.asarray(keys, dtype=np.int64),
                                              np.asarray(values, dtype=np.float64),
                                              np.asarray(decisions, dtype=np.int32)))
        if memo_keys is not None and len(memo_keys):
            self.memo = tuple(kernels.memo_restore(self.dense, *self.memo, np.asarray(memo_keys, dtype=np.int64),
                                                   np.asarray(memo_values, dtype=np.float64),
                                                   np.asarray(memo_decisions, dtype=np.int32)))

    def memo_items(self):
        """``(keys, values, decisions)`` of the controller computed so far."""
        kernels = self.kernels

        if self._memo is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int32)
        return kernels.memo_items(self.dense, *self.memo, self.table[2][:self.table[5]].copy())

    def step(self, key: int, decision: int):
        """Successor keys (-1: the flat model ended), probabilities, reward and flat action of one decision."""
        kernels = self.kernels

        ks, ps, r, a = kernels.step(*self.data, np.int64(key), np.int64(decision))
        return ks, ps, float(r), int(a)


def to_compiled(bl, low: ExactLow):
    """A low level as a :class:`~mdpdsl.model.CompiledModel` (the low level's own IR and state numbering).

    Built from the flat step it was solved on; states are renumbered into the
    low-level IR's codec order (clock outermost).  Its rewards are the low
    level's (the ``obst`` terms and the target's ``tgts`` terms); the exit
    values of ``pairs`` options are not part of the model.
    """
    import scipy.sparse as sp

    from ..lower import Lowering
    from ..model import CompiledModel, RewardParts
    from .structure import low_level_ir

    F = low.flat
    k = low.target
    spec = low.spec if low.spec is not None else low_level_ir(bl.structure, k, until_goal=False)
    codec = Lowering(spec.ir).codec
    m = bl.ir
    nZ, O = int(F.nZ), int(F.n_out)
    Y = low.ysize
    t = -1 if k is None else k
    acts = np.asarray(spec.actions, dtype=np.int64)
    S, na = nZ * Y, acts.size
    # codec index of each (z, y)
    z = np.repeat(np.arange(nZ), Y)
    y = np.tile(np.arange(Y), nZ)
    ci = np.zeros(S, dtype=np.int64)
    for pos, cid in enumerate(spec.components):
        comp = m.components[cid]
        if cid in bl._zs:
            digit = (z // bl._zs[cid]) % comp.size
        else:
            digit = (y // bl._ymul[k][cid]) % comp.size
        ci += digit * int(codec.strides[pos])
    mask = F.avail[z[:, None], acts[None, :], y[:, None]] & ~F.term_z[z][:, None]
    ii = np.arange(O)[None, None, :]
    p = F.pp[z[:, None, None], acts[None, :, None], ii, y[:, None, None]]
    z2 = F.pz[z[:, None, None], acts[None, :, None], ii, y[:, None, None]].astype(np.int64)
    y2 = F.pg[z[:, None, None], acts[None, :, None], ii, t, y[:, None, None]].astype(np.int64) if t >= 0 \
        else np.zeros_like(z2)
    R = F.r0[z[:, None], acts[None, :]].copy()
    if t >= 0:
        rows = F.rrow[z[:, None], acts[None, :]]
        R += np.where(rows >= 0, F.rrv[np.maximum(rows, 0), t, y[:, None]], 0.0)
    R = np.where(mask, R, 0.0)
    order = np.argsort(ci)  # new index -> old (z, y) index
    inv = np.empty(S, dtype=np.int64)
    inv[order] = np.arange(S)
    cols = inv[z2 * Y + y2]
    keep = (p > 0) & mask[:, :, None]
    cols_o, p_o, keep_o = cols[order], p[order], keep[order]
    # merge outcomes with the same successor, columns sorted (the compiler's canonical rows)
    key = np.where(keep_o, cols_o, np.iinfo(np.int64).max)
    srt = np.argsort(key, axis=2, kind="stable")
    key = np.take_along_axis(key, srt, axis=2)
    p_o = np.take_along_axis(np.where(keep_o, p_o, 0.0), srt, axis=2)
    keep_o = key != np.iinfo(np.int64).max
    for j in range(O - 1, 0, -1):
        dup = keep_o[..., j] & keep_o[..., j - 1] & (key[..., j] == key[..., j - 1])
        p_o[..., j - 1] += np.where(dup, p_o[..., j], 0.0)
        keep_o[..., j] &= ~dup
    counts = keep_o.sum(axis=2).reshape(-1)
    indptr = np.zeros(S * na + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    P = sp.csr_array((p_o[keep_o], key[keep_o], indptr), shape=(S * na, S))
    layers = np.arange(0, S + 1, S // m.clock.size, dtype=np.int64)
    parts = RewardParts([], [], S, na)
    return CompiledModel(spec.ir.name, m.discount, [m.actions[a].name for a in acts], P, R[order], mask[order],
                         F.term_z[z][order], np.zeros(0, dtype=np.int64), np.zeros(0), codec, parts, layers,
                         m.clock.name, ir=spec.ir), order


def high_level_compiled(bl):
    """The exact high level as a :class:`~mdpdsl.model.CompiledModel` over the states solved so far.

    Actions are the options then the primitive steps; rows hold
    ``weight / gamma`` so that the usual backup ``R + gamma * P V`` is the
    semi-MDP backup ``R + sum weight * V``.
    """
    import scipy.sparse as sp

    from ..model import CompiledModel, RewardParts, StateCodec

    H = bl.exact
    keys, _v, _b = H.known()
    codes = bl.codes_of_keys(keys)
    order = np.argsort(codes)
    keys, codes = keys[order], codes[order]
    n, O = keys.size, len(bl.option_labels)
    rs, ra, rr, es, ek, ew = H.edges(keys)
    gamma = bl.ir.discount
    succ = np.searchsorted(codes, bl.codes_of_keys(ek)) if ek.size else np.zeros(0, dtype=np.int64)
    row_of_edge = rs[es] * O + ra[es]
    srt = np.lexsort((succ, row_of_edge))
    counts = np.bincount(row_of_edge, minlength=n * O)
    indptr = np.zeros(n * O + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    P = sp.csr_array((ew[srt] / gamma, succ[srt], indptr), shape=(n * O, n))
    R = np.zeros((n, O))
    mask = np.zeros((n, O), dtype=bool)
    R[rs, ra] = rr
    mask[rs, ra] = True
    codec = StateCodec(bl.codec.components, bl.codec.order, codes)
    roots = np.unique(bl.roots())
    init = codec.index_of_code(roots)
    init = init[init >= 0]
    clock = bl.ir.clock
    t = bl._clock_of(codes)
    layers = np.searchsorted(t, np.arange(clock.size + 1), side="left").astype(np.int64)
    parts = RewardParts(["option_reward"], [None], n, O)
    for o in range(O):
        parts.set("option_reward", o, R[:, o])
    return CompiledModel(f"{bl.ir.name}.high", gamma, list(bl.option_labels), P, R, mask, ~mask.any(axis=1), init,
                         np.full(init.size, 1.0 / max(init.size, 1)), codec, parts, layers, clock.name,
                         reachable_only=True)


class ExactView:
    """The exact fidelity's high level seen as flat codes (what the reports and the decision graph read).

    States are listed in code order: the engines discover them in different orders (:mod:`.engines`), and
    what is read from here (the decision graph, its drawing) must not depend on which engine ran.
    """

    def __init__(self, bl):
        self.bl = bl

    def _known(self):
        keys, values, best = self.bl.exact.known()
        order = np.argsort(self.bl.codes_of_keys(keys), kind="stable")
        return keys[order], values[order], best[order]

    @property
    def keys(self) -> np.ndarray:
        return self._known()[0]

    @property
    def codes(self) -> np.ndarray:
        return self.bl.codes_of_keys(self.keys)

    @property
    def values(self) -> np.ndarray:
        return self._known()[1]

    @property
    def best(self) -> np.ndarray:
        return self._known()[2].astype(np.int64)

    def edges(self):
        """Yield (state code, option, next code or None, weight, reward) for every offered option and step."""
        keys = self.keys.copy()
        rs, ra, rr, es, ek, ew = self.bl.exact.edges(keys)
        codes = self.bl.codes_of_keys(keys)
        nxt = self.bl.codes_of_keys(ek) if ek.size else ek
        by_row = np.split(np.arange(es.size), np.searchsorted(es, np.arange(1, rs.size)))
        for r in range(rs.size):
            idx = by_row[r]
            if idx.size == 0:
                yield int(codes[rs[r]]), int(ra[r]), None, 0.0, float(rr[r])
            for e in idx:
                yield int(codes[rs[r]]), int(ra[r]), int(nxt[e]), float(ew[e]), float(rr[r])

    def ensure(self, codes) -> int:
        return self.bl.exact.ensure(self.bl.keys_of_codes(codes))

    def value_of(self, codes) -> np.ndarray:
        return self.bl.exact.values(self.bl.keys_of_codes(codes))

    def best_of(self, codes) -> np.ndarray:
        return self.bl.exact.best(self.bl.keys_of_codes(codes))
