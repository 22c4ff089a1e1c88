"""Export a :class:`~mdpdsl.model.CompiledModel` for cross-checking with probabilistic model checkers.

Three formats are written:

``prism`` (:func:`export_prism`)
    PRISM's explicit files: ``NAME.tra`` (transitions), ``NAME.sta`` (state
    valuations), ``NAME.lab`` (labels), and the reward as ``NAME.trew``
    (transition rewards, the default) or ``NAME.srew`` (state rewards, only
    when the reward does not depend on the action), plus ``NAME.props`` with
    the property that reproduces mdpdsl's optimum.
``drn`` (:func:`export_drn`)
    Storm's explicit *DRN* format: one file with the transitions, the total
    reward and one reward model per reward term as *action* rewards, the
    labels and (as comments) the state valuations.
``prism-lang`` (:func:`export_prism_lang`, in :mod:`mdpdsl.export_prism_lang`)
    A PRISM-language ``mdp`` module built from the model's IR.

Conventions shared by every format
----------------------------------
States
    State ``i`` of the file is state ``i`` of the compiled model (the same
    numbering as :attr:`CompiledModel.codec`).  ``.sta`` and the DRN comments
    give each state's valuation; family members such as ``visited[1]`` are
    named ``visited_1`` (PRISM identifiers cannot contain brackets) and enum
    values are written as their 0-based ordinals.
Choices
    Only *available* actions become choices, in declaration order, and each
    choice carries its action's name (``move[up]`` becomes ``move_up``).
Terminal states
    mdpdsl's terminal states have no actions and value 0.  PRISM and Storm
    treat a state without choices as a *deadlock* (PRISM silently adds a
    self-loop; mdpdsl's language forbids non-terminal deadlocks, error
    ``E403``), so the export makes the convention explicit: every terminal
    state gets exactly one choice, a probability-1 self-loop labelled
    ``terminal`` with reward 0, and the state label ``terminal``.  Its
    discounted value is therefore 0, as in mdpdsl.
Rewards
    mdpdsl's rewards are state-action rewards ``R(s, a)``.  A transition
    reward ``r(s, a, s') = R(s, a)`` on every successor ``s'`` has the same
    expectation, so ``.trew`` and DRN action rewards are exact.
Initial states
    PRISM and Storm have a *set* of initial states (label ``init``); mdpdsl's
    initial distribution is uniform over that set.  The expected optimum
    from the initial distribution is the mean of the checker's values over the
    ``init`` states.
Discount
    Neither explicit format stores a discount.  The discounted optimum that
    mdpdsl computes, ``V(s) = max_a R(s,a) + γ Σ P(s'|s,a) V(s')``, is
    Storm's discounted cumulative reward::

        R{"reward"}max=? [ Cdiscount=γ ]

    (see :func:`storm_property`), in which the reward of step ``k`` counts
    ``γ^k``.  PRISM itself has no discounted-reward operator; its files are
    still useful for structure and undiscounted checks.
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path
from typing import Optional

import numpy as np

from .errors import Diagnostic, MdpdslError
from .model import CompiledModel, atomic_write
from .values import format_value

__all__ = [
    "FORMATS",
    "export",
    "export_prism",
    "export_drn",
    "storm_property",
    "prism_identifier",
    "variable_names",
    "action_labels",
    "TERMINAL_LABEL",
]

#: The formats :func:`export` accepts.
FORMATS = ("prism", "drn", "prism-lang")

#: Label of terminal states and of their self-loop choice.
TERMINAL_LABEL = "terminal"

#: Name of the total-reward structure in every format.
REWARD_NAME = "reward"


def storm_property(model: CompiledModel, reward: str = REWARD_NAME) -> str:
    """The Storm property whose value is mdpdsl's discounted optimum.

    Parameters
    ----------
    model:
        The compiled model (its :attr:`~CompiledModel.discount` is used).
    reward:
        Name of the reward structure.

    Returns
    -------
    str
        For example ``R{"reward"}max=? [ Cdiscount=0.95 ]``.
    """
    return f'R{{"{reward}"}}max=? [ Cdiscount={_num(model.discount)} ]'


def prism_identifier(name: str) -> str:
    """A PRISM identifier for a component, action or reward name (``visited[a]`` -> ``visited_a``).

    Examples
    --------
    >>> prism_identifier("visited[1]")
    'visited_1'
    >>> prism_identifier("move[up,2]")
    'move_up_2'
    """
    out = re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_")
    if not out or not (out[0].isalpha() or out[0] == "_"):
        out = "v_" + out
    return out


def _unique(names: list[str], reserved: set[str]) -> list[str]:
    seen = set(reserved)
    out = []
    for n in names:
        cand = n
        k = 2
        while cand in seen:
            cand = f"{n}_{k}"
            k += 1
        seen.add(cand)
        out.append(cand)
    return out


#: Words PRISM reserves, which cannot name variables or actions.
PRISM_KEYWORDS = frozenset(
    """A bool clock const ctmc C double dtmc E endinit endinvariant endmodule endobservables endplayer
    endrewards endsystem false formula filter func F global G init invariant I int label max mdp min
    module X nondeterministic observable observables of Pmax Pmin P pomdp popt probabilistic prob pta
    rate rewards Rmax Rmin R S stochastic system true U W smg player label""".split()
)


def variable_names(model: CompiledModel) -> list[str]:
    """PRISM/Storm variable names of the state components, in declaration order (made unique)."""
    return _unique([_safe(prism_identifier(n)) for n in model.codec.names], set())


def action_labels(model: CompiledModel) -> list[str]:
    """Choice labels of the actions (sanitised, unique, never :data:`TERMINAL_LABEL`)."""
    return _unique([_safe(prism_identifier(n)) for n in model.action_names], {TERMINAL_LABEL})


def _safe(name: str) -> str:
    return name + "_" if name in PRISM_KEYWORDS else name


def _num(x: float) -> str:
    """Shortest exact decimal text of a float (ints without a dot)."""
    x = float(x)
    if x == 0:
        return "0"
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _state_values(model: CompiledModel) -> list[list[str]]:
    """Per component, the text of each digit (bool -> true/false, enum -> ordinal)."""
    return [[format_value(v) for v in c.values_of(np.arange(c.size))] for c in model.codec.components]


def _valuation_texts(model: CompiledModel, sep: str, template: str) -> list[str]:
    """One text per state, e.g. ``(1,1,true)``; ``template`` receives name/value pairs."""
    names = variable_names(model)
    texts = _state_values(model)
    S = model.n_states
    out = []
    chunk = 65536
    for lo in range(0, S, chunk):
        idx = np.arange(lo, min(S, lo + chunk))
        d = model.codec.digits(idx)
        cols = [[texts[j][v] for v in d[:, j]] for j in range(len(names))]
        for row in zip(*cols):
            out.append(sep.join(template.format(n=n, v=v) for n, v in zip(names, row)))
    return out


class _Choices:
    """The model's choices in export order: available actions, then the terminal self-loops."""

    def __init__(self, model: CompiledModel):
        S, A = model.n_states, model.n_actions
        self.model = model
        mask = np.asarray(model.mask, dtype=bool).copy()
        terminal = np.asarray(model.terminal, dtype=bool)
        if np.any(mask[terminal]):
            raise MdpdslError(Diagnostic("E801", "a terminal state has an available action; cannot export"))
        no_action = ~mask.any(axis=1)
        if np.any(no_action & ~terminal):
            s = int(np.flatnonzero(no_action & ~terminal)[0])
            raise MdpdslError(Diagnostic("E403", f"state {model.codec.format(s)} has no available action and is not terminal",
                                         example_state=model.codec.state(s)))
        self.n_states = S
        self.n_actions = A
        # For every state: its (row of P or -1 for the self-loop, action index or -1).
        self.counts = np.where(terminal, 1, mask.sum(axis=1)).astype(np.int64)
        self.start = np.concatenate([[0], np.cumsum(self.counts)])
        self.n_choices = int(self.start[-1])
        s_idx, a_idx = np.nonzero(mask)  # row-major: state-major, actions in order
        self.terminal = terminal
        # Build per-choice arrays in global choice order.
        st = np.concatenate([s_idx, np.flatnonzero(terminal)])
        ac = np.concatenate([a_idx, np.full(int(terminal.sum()), -1)])
        order = np.lexsort((ac, st))
        self.state = st[order]
        self.action = ac[order]
        self.local = np.arange(self.n_choices) - self.start[self.state]
        P = model.P
        rows = np.where(self.action >= 0, self.state * A + np.maximum(self.action, 0), -1)
        lens = np.where(rows >= 0, P.indptr[np.maximum(rows, 0) + 1] - P.indptr[np.maximum(rows, 0)], 1)
        self.tstart = np.concatenate([[0], np.cumsum(lens)])
        n_tr = int(self.tstart[-1])
        self.dst = np.empty(n_tr, dtype=np.int64)
        self.prob = np.empty(n_tr, dtype=np.float64)
        self.tchoice = np.repeat(np.arange(self.n_choices), lens)
        real = rows >= 0
        # Gather the CSR rows of real choices.
        r = rows[real]
        starts = P.indptr[r].astype(np.int64)
        l = lens[real]
        pos = np.repeat(starts - np.concatenate([[0], np.cumsum(l)[:-1]]), l) + np.arange(int(l.sum()))
        tmask = np.repeat(real, lens)
        self.dst[tmask] = P.indices[pos]
        self.prob[tmask] = P.data[pos]
        self.dst[~tmask] = self.state[~real]
        self.prob[~tmask] = 1.0
        keep = self.prob > 0
        if not np.all(keep):
            self.dst, self.prob, self.tchoice = self.dst[keep], self.prob[keep], self.tchoice[keep]
            counts = np.bincount(self.tchoice, minlength=self.n_choices)
            self.tstart = np.concatenate([[0], np.cumsum(counts)])
        self.n_transitions = int(self.dst.size)
        self.reward = np.where(self.action >= 0, model.R[self.state, np.maximum(self.action, 0)], 0.0)

    def labels(self, model: CompiledModel) -> list[str]:
        names = action_labels(model) + [TERMINAL_LABEL]
        return [names[a] for a in self.action]  # -1 picks TERMINAL_LABEL

    def part_rewards(self, model: CompiledModel) -> list[tuple[str, np.ndarray]]:
        """Per reward term: its reward on each choice (0 on terminal self-loops)."""
        out = []
        names = _unique([_safe(prism_identifier(n)) for n in model.reward_parts.names], {REWARD_NAME})
        for name, term in zip(names, model.reward_parts.names):
            full = model.reward_parts[term]
            out.append((name, np.where(self.action >= 0, full[self.state, np.maximum(self.action, 0)], 0.0)))
        return out


def _fmt_array(a: np.ndarray) -> list[str]:
    return [_num(x) for x in a.tolist()]


def _write_text(path: Path, text_parts) -> Path:
    def writer(f):
        for part in text_parts:
            f.write(part.encode("utf-8"))

    return atomic_write(path, writer)


def _check_dir(directory: str | os.PathLike) -> Path:
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise MdpdslError(Diagnostic("E803", f"{d} exists and is not a directory"))
    if not d.exists():
        if not d.parent.exists():
            raise MdpdslError(Diagnostic("E803", f"cannot create {d}: directory {d.parent} does not exist"))
        d.mkdir()
    return d


def _manifest(model: CompiledModel, fmt: str, files: dict, extra: Optional[dict] = None) -> dict:
    init = np.asarray(model.init_index, dtype=np.int64)
    out = {
        "exported_by": "mdpdsl",
        "format": fmt,
        "model": model.name,
        "source": model.source_path,
        "params": {k: (v.item() if hasattr(v, "item") else v) for k, v in model.params.items()},
        "states": model.n_states,
        "discount": model.discount,
        "property": storm_property(model),
        "initial_distribution": "uniform over the states labelled init" if np.allclose(model.init_prob, 1.0 / max(init.size, 1))
        else "see init_prob",
        "initial_states": int(init.size),
        "terminal_convention": f"each terminal state has one zero-reward self-loop choice labelled '{TERMINAL_LABEL}'",
        "variables": dict(zip(variable_names(model), model.codec.names)),
        "actions": dict(zip(action_labels(model), model.action_names)),
        "files": files,
    }
    if not np.allclose(model.init_prob, 1.0 / max(init.size, 1)):
        out["init_prob"] = dict(zip(map(str, init.tolist()), model.init_prob.tolist()))
    if extra:
        out.update(extra)
    return out


def export_prism(model: CompiledModel, directory: str | os.PathLike, *, rewards: str = "transition",
                 basename: Optional[str] = None) -> dict[str, Path]:
    """Write PRISM explicit files (``.tra``, ``.sta``, ``.lab``, ``.trew`` or ``.srew``, ``.props``).

    Parameters
    ----------
    model:
        The compiled model.
    directory:
        Output directory (created if missing; its parent must exist).
    rewards:
        ``"transition"`` (default): write ``NAME.trew`` with ``r(s, a, s') =
        R(s, a)``, exact for every model.  ``"state"``: write ``NAME.srew``,
        allowed only when ``R(s, a)`` is the same for every available action
        of each state.
    basename:
        File stem (default: the model's name).

    Returns
    -------
    dict
        The written files by kind (``"tra"``, ``"sta"``, ``"lab"``, ``"trew"``
        or ``"srew"``, ``"props"``, ``"json"``).

    Raises
    ------
    MdpdslError
        ``E804`` for an unknown ``rewards`` mode, ``E801`` when
        ``rewards="state"`` but the reward depends on the action, ``E803``
        when the directory cannot be written.

    Notes
    -----
    File layouts (PRISM manual, "Explicit Model Files"):

    - ``.tra``: ``S C T`` then ``src choice dst prob action`` per transition;
    - ``.sta``: ``(v1,...,vn)`` then ``i:(x1,...,xn)`` per state;
    - ``.lab``: ``0="init" 1="deadlock" 2="terminal"`` then ``i: l1 l2``;
      ``deadlock`` is declared for PRISM's sake and never used;
    - ``.trew``: ``S C N`` then ``src choice dst r`` per nonzero reward;
    - ``.srew``: ``S N`` then ``i r`` per nonzero reward.

    Only one reward file is written: an ``NAME.srew`` or ``NAME.trew`` of the
    other kind left in ``directory`` by an earlier export is removed, so that
    importing the directory never counts the reward twice.
    """
    if rewards not in ("transition", "state"):
        raise MdpdslError(Diagnostic("E804", f"unknown reward mode '{rewards}'", hint="use 'transition' or 'state'"))
    ch = _Choices(model)
    if rewards == "state":
        state_r = _state_reward(model)
    d = _check_dir(directory)
    stem = basename or prism_identifier(model.name)
    files: dict[str, Path] = {}
    labels = ch.labels(model)
    S = model.n_states

    # .tra
    src = ch.state[ch.tchoice]
    loc = ch.local[ch.tchoice]
    lab = [labels[c] for c in ch.tchoice.tolist()]

    def tra_lines():
        yield f"{S} {ch.n_choices} {ch.n_transitions}\n"
        buf = io.StringIO()
        probs = _fmt_array(ch.prob)
        for i, (s, c, t, p, a) in enumerate(zip(src.tolist(), loc.tolist(), ch.dst.tolist(), probs, lab)):
            buf.write(f"{s} {c} {t} {p} {a}\n")
            if i % 100000 == 99999:
                yield buf.getvalue()
                buf = io.StringIO()
        yield buf.getvalue()

    files["tra"] = _write_text(d / f"{stem}.tra", tra_lines())

    # .sta
    names = variable_names(model)
    vals = _valuation_texts(model, ",", "{v}")
    files["sta"] = _write_text(d / f"{stem}.sta", ["(" + ",".join(names) + ")\n"] +
                               [f"{i}:({v})\n" for i, v in enumerate(vals)])

    # .lab
    init = np.zeros(S, dtype=bool)
    init[np.asarray(model.init_index, dtype=np.int64)] = True
    term = np.asarray(model.terminal, dtype=bool)

    def lab_lines():
        yield f'0="init" 1="deadlock" 2="{TERMINAL_LABEL}"\n'
        for s in np.flatnonzero(init | term).tolist():
            ls = (["0"] if init[s] else []) + (["2"] if term[s] else [])
            yield f"{s}: {' '.join(ls)}\n"

    files["lab"] = _write_text(d / f"{stem}.lab", lab_lines())

    if rewards == "transition":
        rew = ch.reward[ch.tchoice]
        nz = np.flatnonzero(rew != 0)

        def trew_lines():
            yield f"{S} {ch.n_choices} {nz.size}\n"
            rs = _fmt_array(rew[nz])
            yield "".join(f"{s} {c} {t} {r}\n" for s, c, t, r in
                          zip(src[nz].tolist(), loc[nz].tolist(), ch.dst[nz].tolist(), rs))

        files["trew"] = _write_text(d / f"{stem}.trew", trew_lines())
    else:
        nz = np.flatnonzero(state_r != 0)
        files["srew"] = _write_text(d / f"{stem}.srew", [f"{S} {nz.size}\n"] +
                                    [f"{s} {r}\n" for s, r in zip(nz.tolist(), _fmt_array(state_r[nz]))])
    # A reward file of the other kind left by an earlier export would be imported twice.
    stale = d / f"{stem}.{'srew' if rewards == 'transition' else 'trew'}"
    if stale.is_file():
        stale.unlink()

    files["props"] = _write_text(d / f"{stem}.props", [
        f"// mdpdsl's discounted optimum (gamma = {_num(model.discount)}); Storm syntax, PRISM has no discount operator\n",
        storm_property(model) + "\n",
    ])
    man = _manifest(model, "prism", {k: v.name for k, v in files.items()}, {"rewards": rewards})
    files["json"] = _write_text(d / f"{stem}.json", [json.dumps(man, indent=2) + "\n"])
    return files


def _state_reward(model: CompiledModel) -> np.ndarray:
    mask = np.asarray(model.mask, dtype=bool)
    R = np.asarray(model.R, dtype=np.float64)
    hi = np.where(mask, R, -np.inf).max(axis=1)
    lo = np.where(mask, R, np.inf).min(axis=1)
    has = mask.any(axis=1)
    differs = has & (hi != lo)
    if differs.any():
        s = int(np.flatnonzero(differs)[0])
        raise MdpdslError(Diagnostic(
            "E801", "the reward depends on the action, so it cannot be written as state rewards (.srew)",
            example_state=model.codec.state(s),
            hint="export transition rewards instead (the default, --rewards transition)"))
    return np.where(has, hi, 0.0)


def export_drn(model: CompiledModel, path: str | os.PathLike) -> Path:
    """Write the model in Storm's DRN format.

    Parameters
    ----------
    model:
        The compiled model.
    path:
        The ``.drn`` file to write (atomically).

    Returns
    -------
    pathlib.Path
        The written file.

    Notes
    -----
    Reward models: ``reward`` (the total ``R(s, a)``) first, then one per
    reward term (``visit_1``, ``hazard``, ...), all as action rewards; state
    rewards are not used.  Labels: ``init`` on the initial support,
    ``terminal`` on terminal states.  Each state is followed by a comment line
    ``//[x=1 & y=2 & ...]`` with its valuation (Storm ignores it).  Check the
    discounted optimum with :func:`storm_property`::

        R{"reward"}max=? [ Cdiscount=0.95 ]
    """
    ch = _Choices(model)
    labels = ch.labels(model)
    parts = ch.part_rewards(model)
    reward_names = [REWARD_NAME] + [n for n, _ in parts]
    rew_cols = [_fmt_array(ch.reward)] + [_fmt_array(r) for _, r in parts]
    rew_text = ["[" + ", ".join(vals) + "]" for vals in zip(*rew_cols)]
    probs = _fmt_array(ch.prob)
    dst = ch.dst.tolist()
    tstart = ch.tstart.tolist()
    S = model.n_states
    init = np.zeros(S, dtype=bool)
    init[np.asarray(model.init_index, dtype=np.int64)] = True
    term = np.asarray(model.terminal, dtype=bool)
    vals = _valuation_texts(model, "\t& ", "{n}={v}")
    start = ch.start.tolist()

    def lines():
        yield (f"// Exported by mdpdsl from model '{model.name}'"
               + (f" ({model.source_path})" if model.source_path else "") + "\n")
        yield f"// Discounted optimum (gamma = {_num(model.discount)}): {storm_property(model)}\n"
        yield (f"// Terminal states have one zero-reward self-loop '{TERMINAL_LABEL}'; "
               "the initial distribution is uniform over the init states.\n")
        yield "@type: MDP\n@value_type: double\n@parameters\n\n@reward_models\n"
        yield " ".join(reward_names) + "\n"
        yield f"@nr_states\n{S}\n@nr_choices\n{ch.n_choices}\n@model\n"
        buf = io.StringIO()
        for s in range(S):
            ls = (" init" if init[s] else "") + (f" {TERMINAL_LABEL}" if term[s] else "")
            buf.write(f"state {s}{ls}\n//[{vals[s]}]\n")
            for c in range(start[s], start[s + 1]):
                buf.write(f"\taction {labels[c]} {rew_text[c]}\n")
                for k in range(tstart[c], tstart[c + 1]):
                    buf.write(f"\t\t{dst[k]} : {probs[k]}\n")
            if s % 20000 == 19999:
                yield buf.getvalue()
                buf = io.StringIO()
        yield buf.getvalue()

    return _write_text(Path(path), lines())


def export(model: CompiledModel, fmt: str, output: str | os.PathLike, **options) -> dict[str, Path]:
    """Export ``model`` in ``fmt`` (one of :data:`FORMATS`) to ``output``.

    Parameters
    ----------
    model:
        The compiled model.
    fmt:
        ``"prism"`` (``output`` is a directory), ``"drn"`` or ``"prism-lang"``
        (``output`` is a directory, or a file path ending in ``.drn`` /
        ``.prism``).
    output:
        Where to write.
    **options:
        ``rewards=`` for ``"prism"`` (see :func:`export_prism`).

    Returns
    -------
    dict
        The written files by kind.

    Raises
    ------
    MdpdslError
        ``E804`` for an unknown format or option, ``E801`` when the model
        cannot be expressed in the format, ``E803`` for file errors.
    """
    out = Path(output)
    stem = prism_identifier(model.name)
    if fmt == "prism":
        bad = set(options) - {"rewards"}
        if bad:
            raise MdpdslError(Diagnostic("E804", f"option {sorted(bad)[0]} does not apply to --format prism"))
        return export_prism(model, out, **options)
    if options.get("rewards") not in (None, "transition"):
        raise MdpdslError(Diagnostic("E804", f"--rewards {options['rewards']} only applies to --format prism"))
    if fmt == "drn":
        target = out if out.suffix == ".drn" else _check_dir(out) / f"{stem}.drn"
        return {"drn": export_drn(model, target)}
    if fmt == "prism-lang":
        from .export_prism_lang import export_prism_lang

        target = out if out.suffix in (".prism", ".nm") else _check_dir(out) / f"{stem}.prism"
        return export_prism_lang(model, target)
    raise MdpdslError(Diagnostic("E804", f"unknown export format '{fmt}'", hint="use one of " + ", ".join(FORMATS)))
