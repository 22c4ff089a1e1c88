"""The compiler's output: :class:`CompiledModel`, its :class:`StateCodec`, and ``.npz`` I/O.

States are mixed-radix codes over the components' digits.  The clock (if
any) is the outermost digit, so a clock layer is a contiguous block of state
indices; the first-declared other component varies fastest (local successor
order: a move changes the code by a small stride).  A full-product model has
one state per code; a reachable-only model keeps a sorted subset of codes.

Transition probabilities are one CSR matrix ``P`` of shape ``(S*A, S)`` whose
row ``s*A + a`` is the distribution after action ``a`` in state ``s``
(state-major: all actions of a state are adjacent, which is what a fused
per-state kernel wants).  Unavailable actions and terminal states have empty
rows; ``mask[s, a]`` says which actions are available.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Mapping, Optional, Sequence

import numpy as np

if TYPE_CHECKING:  # scipy is imported where matrices are built (importing it costs ~0.25 s of start-up)
    import scipy.sparse as sp

from .errors import Diagnostic, MdpdslError
from .files import atomic_write, open_npz  # they lived here; still importable from here
from .values import ValueDomain, format_state

__all__ = ["ComponentSpec", "StateCodec", "RewardParts", "CompiledModel", "load", "atomic_write"]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class ComponentSpec(ValueDomain):
    """What the codec needs to know of a state component.

    ``value(digit)`` and ``digit(value)`` convert between digits and user
    values (:meth:`~mdpdsl.values.ValueDomain.value_of`,
    :meth:`~mdpdsl.values.ValueDomain.digit_of`).
    """

    name: str
    kind: str  # "range" | "bool" | "enum"
    lo: int
    size: int
    labels: Optional[tuple] = None
    tag: Optional[str] = None
    is_clock: bool = False
    family: str = ""
    index: tuple = ()

    value = ValueDomain.value_of
    digit = ValueDomain.digit_of

    def to_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "lo": self.lo, "size": self.size,
                "labels": list(self.labels) if self.labels else None, "tag": self.tag,
                "is_clock": self.is_clock, "family": self.family, "index": list(self.index)}

    @staticmethod
    def from_json(d: dict) -> "ComponentSpec":
        return ComponentSpec(d["name"], d["kind"], d["lo"], d["size"],
                             tuple(d["labels"]) if d.get("labels") else None, d.get("tag"),
                             d.get("is_clock", False), d.get("family", d["name"]), tuple(d.get("index", ())))


class StateCodec:
    """Maps named valuations to state indices and back.

    Parameters
    ----------
    components:
        Component specs in declaration order.
    order:
        Component positions from the outermost (slowest) digit to the innermost.
    codes:
        For a subset model, the sorted mixed-radix codes of its states.
    """

    def __init__(self, components: Sequence[ComponentSpec], order: Sequence[int], codes: Optional[np.ndarray] = None):
        self.components = list(components)
        self.order = tuple(int(i) for i in order)
        self.shape = tuple(self.components[i].size for i in self.order)
        strides = np.ones(len(self.components), dtype=np.int64)
        acc = 1
        for i in reversed(self.order):
            strides[i] = acc
            acc *= self.components[i].size
        self.strides = strides
        self.n_codes = int(acc)
        self.codes = None if codes is None else np.asarray(codes, dtype=np.int64)
        self._by_name = {c.name: i for i, c in enumerate(self.components)}

    @property
    def n_states(self) -> int:
        return self.n_codes if self.codes is None else int(self.codes.size)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.components]

    def component(self, name: str) -> ComponentSpec:
        return self.components[self._by_name[name]]

    def position(self, name: str) -> int:
        return self._by_name[name]

    # ---------------------------------------------------------------- codes
    def code_of_index(self, index) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64)
        return index if self.codes is None else self.codes[index]

    def index_of_code(self, code, missing: int = -1) -> np.ndarray:
        code = np.asarray(code, dtype=np.int64)
        if self.codes is None:
            return code
        pos = np.searchsorted(self.codes, code)
        pos_c = np.minimum(pos, max(self.codes.size - 1, 0))
        found = (self.codes.size > 0) & (self.codes[pos_c] == code)
        return np.where(found, pos_c, missing)

    def digits(self, index) -> np.ndarray:
        """Digits of states (``(n, C)`` in declaration order) from state indices."""
        code = self.code_of_index(np.atleast_1d(index))
        sizes = np.array([c.size for c in self.components], dtype=np.int64)
        return (code[:, None] // self.strides[None, :]) % sizes[None, :]

    def digit(self, index, name: str) -> np.ndarray:
        i = self._by_name[name]
        code = self.code_of_index(index)
        return (code // self.strides[i]) % self.components[i].size

    def values(self, index, name: str) -> np.ndarray:
        return self.components[self._by_name[name]].values_of(self.digit(index, name))

    def code_of_digits(self, digits) -> np.ndarray:
        digits = np.atleast_2d(np.asarray(digits, dtype=np.int64))
        return digits @ self.strides

    # ---------------------------------------------------------------- valuations
    def parse(self, text: str, defaults: Optional[Mapping[str, object]] = None) -> dict:
        """Parse ``"x=1,y=2,visited[a]=true"`` into a valuation dict.

        Raises
        ------
        MdpdslError
            ``E802`` for an empty text, a part that is not ``NAME=VALUE``, or a component given twice.
        """
        out: dict = {}
        seen: dict = {}
        parts = _split_assignments(text)
        if not parts:
            raise self._bad("the state is empty", hint="give components as NAME=VALUE, e.g. "
                            + ",".join(f"{c.name}=..." for c in self.components[:3]))
        for part in parts:
            if "=" not in part:
                raise self._bad(f"'{part}' is not NAME=VALUE")
            name, value = (s.strip() for s in part.split("=", 1))
            key = _normalise_name(name)
            if key in seen:
                raise self._bad(f"'{key}' is given twice ({seen[key]} and {part})", hint="give each component once")
            seen[key] = part
            out[name] = value
        return out

    def index(self, valuation: Mapping[str, object] | str, defaults: Optional[Mapping[str, int]] = None) -> int:
        """State index of a valuation; components left out take ``defaults`` (digits).

        Raises
        ------
        MdpdslError
            ``E802`` for unknown components, values outside a domain, missing
            components without a default, or states outside a subset model.
        """
        if isinstance(valuation, str):
            valuation = self.parse(valuation)
        digits = np.zeros(len(self.components), dtype=np.int64)
        seen = set()
        for name, value in valuation.items():
            name = _normalise_name(name)
            if name not in self._by_name:
                from .errors import suggest
                raise self._bad(f"unknown state component '{name}'", hint=suggest(name, self._by_name))
            c = self.components[self._by_name[name]]
            try:
                digits[self._by_name[name]] = c.digit(value)
            except (ValueError, TypeError):
                raise self._bad(f"{name}={value} is outside the domain {c.domain_text()}") from None
            seen.add(name)
        missing = [c.name for c in self.components if c.name not in seen]
        for name in missing:
            if defaults is not None and name in defaults:
                digits[self._by_name[name]] = defaults[name]
            else:
                raise self._bad(f"the state does not give '{name}'",
                                hint="give every component whose init is not a single value, e.g. " + ",".join(f"{m}=..." for m in missing[:3]))
        code = int(self.code_of_digits(digits)[0])
        idx = int(self.index_of_code(code))
        if idx < 0:
            raise self._bad("that state is not in this model (it was built reachable-only)",
                            hint="compile without --reachable to plan from any state")
        return idx

    def checked_index(self, index) -> int:
        """``index`` as a state index, if it is a whole number in ``0..n_states-1``.

        Raises
        ------
        MdpdslError
            ``E802`` otherwise (negative indices do not count from the end; fractions are not truncated).
        """
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise self._bad(f"a state index is a whole number, not {index!r}")
        if not 0 <= int(index) < self.n_states:
            raise self._bad(f"state index {int(index)} is out of range: this model's states are 0..{self.n_states - 1}")
        return int(index)

    def state(self, index: int) -> dict:
        """The named valuation of state ``index`` (``E802`` unless ``0 <= index < n_states``)."""
        d = self.digits(self.checked_index(index))[0]
        return {c.name: c.value(d[i]) for i, c in enumerate(self.components)}

    def states(self, indices: Iterable[int]) -> list[dict]:
        raw = np.asarray(list(indices))
        if raw.size == 0:
            return []
        if not np.issubdtype(raw.dtype, np.integer):
            raise self._bad(f"state indices are whole numbers, not {raw.dtype} values")
        idx = raw.astype(np.int64)
        if idx.min() < 0 or idx.max() >= self.n_states:
            bad = int(idx[(idx < 0) | (idx >= self.n_states)][0])
            raise self._bad(f"state index {bad} is out of range: this model's states are 0..{self.n_states - 1}")
        d = self.digits(idx)
        return [{c.name: c.value(row[i]) for i, c in enumerate(self.components)} for row in d]

    def constant_digits(self, indices) -> dict:
        """Component name -> digit, for the components that take one value over ``indices``.

        Used as defaults when a state is given with those components left out
        (e.g. the clock and flags of the initial states).
        """
        idx = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        if idx.size == 0:
            return {}
        d = self.digits(idx)
        return {c.name: int(d[0, i]) for i, c in enumerate(self.components) if np.all(d[:, i] == d[0, i])}

    def format(self, index: int) -> str:
        return format_state(self.state(index), sep=",")

    @staticmethod
    def _bad(message, hint=None) -> MdpdslError:
        return MdpdslError(Diagnostic("E802", message, hint=hint))

    def to_json(self) -> dict:
        return {"components": [c.to_json() for c in self.components], "order": list(self.order)}


def _normalise_name(name: str) -> str:
    name = name.strip()
    if "[" in name:
        base, rest = name.split("[", 1)
        return base.strip() + "[" + rest.replace(" ", "").replace('"', "").replace("'", "")
    return name


def _split_assignments(text: str) -> list[str]:
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    if "".join(cur).strip():
        parts.append("".join(cur).strip())
    return [p for p in parts if p]


class RewardParts:
    """The reward split by term (``tgts``/``obst`` tags kept), without storing S×A per term.

    Full-product builds keep each term in its compact broadcast form (only the
    axes it reads); reachable builds keep one column per action.
    """

    def __init__(self, names: Sequence[str], tags: Sequence[Optional[str]], n_states: int, n_actions: int,
                 grid_shape: Optional[tuple] = None, mask: Optional[np.ndarray] = None):
        self.names = list(names)
        self.tags = dict(zip(names, tags, strict=True))
        self.n_states = n_states
        self.n_actions = n_actions
        self.grid_shape = grid_shape
        self.mask = mask  # (S, A) availability; compact arrays are not masked, __getitem__ is
        self._parts: dict[str, list] = {n: [None] * n_actions for n in names}

    def set(self, name: str, action: int, array) -> None:
        self._parts[name][action] = array

    def raw(self, name: str) -> list:
        return self._parts[name]

    def __iter__(self):
        return iter(self.names)

    def __len__(self):
        return len(self.names)

    def __contains__(self, name):
        return name in self._parts

    def __getitem__(self, name: str) -> np.ndarray:
        """The ``(S, A)`` contribution of one reward term."""
        out = np.zeros((self.n_states, self.n_actions), dtype=np.float64)
        for a, arr in enumerate(self._parts[name]):
            if arr is None:
                continue
            if self.grid_shape is not None:
                out[:, a] = np.broadcast_to(arr, self.grid_shape).reshape(-1)
            else:
                out[:, a] = arr
        if self.mask is not None:
            out[~self.mask] = 0.0
        return out

    def by_tag(self, tag: str) -> list[str]:
        return [n for n in self.names if self.tags.get(n) == tag]


@dataclass
class CompiledModel:
    """A compiled MDP: sparse transitions, rewards, mask, initial distribution, codec.

    Attributes
    ----------
    name:
        The model's name (from ``mdp NAME``).
    discount:
        γ.
    action_names:
        Action names in declaration order (family members as ``move[up]``).
    P:
        ``(S*A, S)`` CSR transition matrix, row ``s*A + a``.
    R:
        ``(S, A)`` expected immediate reward of taking ``a`` in ``s``.
    mask:
        ``(S, A)`` available actions (all False in terminal states).
    terminal:
        ``(S,)`` terminal (absorbing, value 0) states.
    init_index, init_prob:
        The initial distribution as a sparse vector.
    codec:
        Named valuations <-> indices.
    reward_parts:
        Each reward term's ``(S, A)`` contribution, by name.
    layers:
        With a clock: ``layers[i]:layers[i+1]`` are the state indices of the
        ``i``-th clock value; ``None`` otherwise.
    """

    name: str
    discount: float
    action_names: list[str]
    P: sp.csr_array
    R: np.ndarray
    mask: np.ndarray
    terminal: np.ndarray
    init_index: np.ndarray
    init_prob: np.ndarray
    codec: StateCodec
    reward_parts: RewardParts
    layers: Optional[np.ndarray] = None
    clock: Optional[str] = None
    params: dict = field(default_factory=dict)
    source_path: Optional[str] = None
    build_seconds: float = 0.0
    reachable_only: bool = False
    ir: object = field(default=None, repr=False)

    # ---------------------------------------------------------------- sizes
    @property
    def n_states(self) -> int:
        return int(self.R.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.R.shape[1])

    @property
    def n_transitions(self) -> int:
        return int(self.P.nnz)

    @property
    def initial(self) -> np.ndarray:
        """The initial distribution as a dense ``(S,)`` vector."""
        out = np.zeros(self.n_states, dtype=np.float64)
        np.add.at(out, self.init_index, self.init_prob)
        return out

    def transition(self, action: int | str) -> sp.csr_array:
        """``P_a``: the ``(S, S)`` transition matrix of one action."""
        a = self.action_index(action)
        import scipy.sparse as sp

        rows = np.arange(self.n_states, dtype=np.int64) * self.n_actions + a
        return sp.csr_array(self.P[rows])

    @property
    def transitions(self) -> list[sp.csr_array]:
        """Per-action transition matrices (computed on access)."""
        return [self.transition(a) for a in range(self.n_actions)]

    def action_index(self, action: int | str) -> int:
        if isinstance(action, (int, np.integer)):
            if not 0 <= int(action) < self.n_actions:
                raise MdpdslError(Diagnostic("E802", f"action {action} is out of range 0..{self.n_actions - 1}"))
            return int(action)
        if action not in self.action_names:
            from .errors import suggest
            raise MdpdslError(Diagnostic("E802", f"unknown action '{action}'", hint=suggest(str(action), self.action_names)))
        return self.action_names.index(action)

    # ---------------------------------------------------------------- states
    def state_index(self, valuation: Mapping[str, object] | str, use_init_defaults: bool = True) -> int:
        """Index of a state given by name -> value (components with a single init value may be left out)."""
        return self.codec.index(valuation, self.init_defaults() if use_init_defaults else None)

    def state(self, index: int) -> dict:
        return self.codec.state(index)

    def init_defaults(self) -> dict:
        """Digits of components whose initial value is unique (they may be left out of ``--at``)."""
        return self.codec.constant_digits(self.init_index)

    def layer_of(self, index) -> np.ndarray:
        if self.layers is None:
            raise ValueError("model has no clock")
        return np.searchsorted(self.layers, np.asarray(index), side="right") - 1

    def summary(self) -> dict:
        return {
            "name": self.name,
            "states": self.n_states,
            "actions": self.n_actions,
            "transitions": self.n_transitions,
            "discount": self.discount,
            "clock": self.clock,
            "layers": None if self.layers is None else int(self.layers.size - 1),
            "reachable_only": self.reachable_only,
        }

    # ---------------------------------------------------------------- bilevel / ecosystem hooks
    def bilevel(self, fidelity: str = "exact", **options):
        """Derive the bi-level decomposition of this model (see :mod:`mdpdsl.bilevel`)."""
        from .bilevel import derive

        return derive(self, fidelity=fidelity, **options)

    def to_env(self, **options):
        """A Gymnasium environment simulating this model (needs the ``gym`` extra).

        ``options`` go to :class:`mdpdsl.gym_env.MdpEnv` (``max_episode_steps``,
        ``invalid_action``, ``invalid_reward``, ``render_mode``, ``observation``).
        """
        from .gym_env import MdpEnv

        return MdpEnv(self, **options)

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to an ``.npz`` file atomically (no pickle)."""
        meta = {
            "format": FORMAT_VERSION,
            "kind": "mdpdsl.CompiledModel",
            "name": self.name,
            "discount": self.discount,
            "action_names": self.action_names,
            "codec": self.codec.to_json(),
            "clock": self.clock,
            "params": {k: (v if not isinstance(v, np.generic) else v.item()) for k, v in self.params.items()},
            "source_path": self.source_path,
            "reachable_only": self.reachable_only,
            "reward_parts": self.reward_parts.names,
            "reward_tags": [self.reward_parts.tags.get(n) for n in self.reward_parts.names],
        }
        arrays = {
            "meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            "P_indptr": self.P.indptr,
            "P_indices": self.P.indices,
            "P_data": self.P.data,
            "P_shape": np.asarray(self.P.shape, dtype=np.int64),
            "R": self.R,
            "mask": self.mask,
            "terminal": self.terminal,
            "init_index": self.init_index,
            "init_prob": self.init_prob,
        }
        if self.layers is not None:
            arrays["layers"] = self.layers
        if self.codec.codes is not None:
            arrays["codes"] = self.codec.codes
        for i, n in enumerate(self.reward_parts.names):
            arrays[f"part_{i}"] = self.reward_parts[n]
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def codec_from_json(d: dict, codes=None) -> StateCodec:
    return StateCodec([ComponentSpec.from_json(c) for c in d["components"]], d["order"], codes)


def load(path: str | os.PathLike) -> CompiledModel:
    """Load a model written by :meth:`CompiledModel.save` (no pickle)."""
    import scipy.sparse as sp

    with open_npz(path, "mdpdsl.CompiledModel", "an mdpdsl model") as (z, meta):
        P = sp.csr_array((z["P_data"], z["P_indices"], z["P_indptr"]), shape=tuple(z["P_shape"]))
        codec = codec_from_json(meta["codec"], z["codes"] if "codes" in z else None)
        R = z["R"]
        parts = RewardParts(meta["reward_parts"], meta["reward_tags"], R.shape[0], R.shape[1])
        for i, n in enumerate(meta["reward_parts"]):
            arr = z[f"part_{i}"]
            for a in range(R.shape[1]):
                parts.set(n, a, arr[:, a])
        return CompiledModel(
            name=meta["name"], discount=meta["discount"], action_names=meta["action_names"], P=P, R=R,
            mask=z["mask"], terminal=z["terminal"], init_index=z["init_index"], init_prob=z["init_prob"],
            codec=codec, reward_parts=parts, layers=z["layers"] if "layers" in z else None,
            clock=meta.get("clock"), params=meta.get("params", {}), source_path=meta.get("source_path"),
            reachable_only=meta.get("reachable_only", False),
        )
