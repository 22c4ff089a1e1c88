"""Test helpers shared by the ecosystem tests: an independent reference solver and Storm glue.

``optimal_values`` is deliberately separate from :mod:`mdpdsl.solvers` so the
Storm round trip compares two independent computations.
"""

from __future__ import annotations

import numpy as np


def optimal_values(model, tol: float = 1e-13, max_iter: int = 100_000) -> np.ndarray:
    """Discounted optimal values ``V`` (terminal states 0) by backward induction or value iteration.

    With a clock (``model.layers``), states of layer ``i`` only lead to later
    layers, so one backward sweep over the layers is exact.  Without one,
    plain value iteration runs to ``tol``.
    """
    S, A = model.n_states, model.n_actions
    gamma = float(model.discount)
    P = model.P.tocsr()
    R = np.asarray(model.R, dtype=np.float64)
    mask = np.asarray(model.mask, dtype=bool)
    V = np.zeros(S)

    def backup(lo, hi, V):
        rows = P[lo * A:hi * A]
        Q = R[lo:hi] + gamma * (rows @ V).reshape(hi - lo, A)
        Q = np.where(mask[lo:hi], Q, -np.inf)
        out = Q.max(axis=1)
        return np.where(np.isneginf(out), 0.0, out)

    if model.layers is not None:
        layers = np.asarray(model.layers)
        for i in range(layers.size - 2, -1, -1):
            lo, hi = int(layers[i]), int(layers[i + 1])
            V[lo:hi] = backup(lo, hi, V)
        # One more sweep must not change anything if the layering is right.
        assert np.allclose(backup(0, S, V), V, atol=1e-9)
        return V
    for _ in range(max_iter):
        new = backup(0, S, V)
        # With discount 1 (allowed only where every policy ends, E409) the change itself is the stopping rule.
        if np.max(np.abs(new - V)) < (tol if gamma >= 1 else tol * (1 - gamma) / max(gamma, 1e-12)):
            return new
        V = new
    raise RuntimeError("value iteration did not converge")


def storm_environment(precision: float = 1e-12):
    import stormpy

    env = stormpy.Environment()
    env.solver().min_max().precision = stormpy.Rational(precision)
    return env


def storm_values(storm_model, prop: str, precision: float = 1e-12) -> np.ndarray:
    """All states' values of ``prop`` on a stormpy model."""
    import stormpy

    props = stormpy.parse_properties(prop)
    res = stormpy.model_checking(storm_model, props[0], environment=storm_environment(precision))
    return np.array([res.get_value(s) for s in range(storm_model.nr_states)])


def read_prism_explicit(directory, stem: str) -> dict:
    """Parse PRISM explicit MDP files (``.tra``, ``.lab`` and ``.trew``/``.srew``) with no help from mdpdsl.

    Returns the rows as numpy arrays: ``src, choice, dst, prob`` (and
    ``action`` labels), the labels as ``{name: [states]}``, and the rewards
    as ``trew`` (aligned with the transitions) or ``srew`` (per state).
    """
    from pathlib import Path

    d = Path(directory)
    lines = (d / f"{stem}.tra").read_text().splitlines()
    S, C, T = (int(v) for v in lines[0].split())
    rows = [line.split() for line in lines[1:]]
    assert len(rows) == T
    out = {"S": S, "C": C, "T": T,
           "src": np.array([int(r[0]) for r in rows]), "choice": np.array([int(r[1]) for r in rows]),
           "dst": np.array([int(r[2]) for r in rows]), "prob": np.array([float(r[3]) for r in rows]),
           "action": [r[4] if len(r) > 4 else None for r in rows]}
    lab = (d / f"{stem}.lab").read_text().splitlines()
    names = {}
    for decl in lab[0].split():
        i, n = decl.split("=")
        names[i] = n.strip('"')
    labels = {n: [] for n in names.values()}
    for line in lab[1:]:
        s, ids = line.split(":")
        for i in ids.split():
            labels[names[i]].append(int(s))
    out["labels"] = labels
    if (d / f"{stem}.trew").is_file():
        rew = (d / f"{stem}.trew").read_text().splitlines()
        S2, C2, N = (int(v) for v in rew[0].split())
        assert (S2, C2) == (S, C) and len(rew) - 1 == N
        key = {(s, c, t): i for i, (s, c, t) in enumerate(zip(out["src"].tolist(), out["choice"].tolist(), out["dst"].tolist(), strict=True))}
        trew = np.zeros(T)
        for line in rew[1:]:
            s, c, t, r = line.split()
            trew[key[(int(s), int(c), int(t))]] = float(r)
        out["trew"] = trew
    if (d / f"{stem}.srew").is_file():
        rew = (d / f"{stem}.srew").read_text().splitlines()
        S2, N = (int(v) for v in rew[0].split())
        assert S2 == S and len(rew) - 1 == N
        srew = np.zeros(S)
        for line in rew[1:]:
            s, r = line.split()
            srew[int(s)] = float(r)
        out["srew"] = srew
    return out


def storm_model_from_prism_explicit(directory, stem: str):
    """A stormpy MDP built from PRISM explicit files through stormpy's sparse-model API.

    (Storm's own explicit-file parser uses a different header dialect and
    rejects negative rewards, so the files are parsed here and handed to
    Storm's matrix builder; the numbers come from the files only.)
    """
    import stormpy
    from stormpy.developer import storage

    f = read_prism_explicit(directory, stem)
    S, C, T = f["S"], f["C"], f["T"]
    # Global choice index of each transition: choices are numbered state-major.
    first = {}
    row = np.empty(T, dtype=np.int64)
    groups = []
    n = -1
    prev = None
    for i, (s, c) in enumerate(zip(f["src"].tolist(), f["choice"].tolist(), strict=True)):
        if (s, c) != prev:
            n += 1
            prev = (s, c)
            if s not in first:
                first[s] = n
                groups.append(n)
        row[i] = n
    assert n + 1 == C and len(groups) == S
    builder = stormpy.datastructures.SparseMatrixBuilder(rows=C, columns=S, entries=T, has_custom_row_grouping=True, row_groups=S)
    builder.add_next_values(row.tolist(), f["dst"].tolist(), f["prob"].tolist(), groups)
    matrix = builder.build()
    labeling = storage.StateLabeling(S)
    for name, states in f["labels"].items():
        labeling.add_label(name)
        for s in states:
            labeling.add_label_to_state(name, s)
    if "trew" in f:
        # r(s, a, t) weighted by P(t | s, a): the expected reward of each choice.
        sar = np.bincount(row, weights=f["prob"] * f["trew"], minlength=C)
        rm = storage.SparseRewardModel(optional_state_action_reward_vector=sar.tolist())
    else:
        rm = storage.SparseRewardModel(optional_state_reward_vector=f["srew"].tolist())
    comps = storage.SparseModelComponents(transition_matrix=matrix, state_labeling=labeling, reward_models={"reward": rm})
    return storage.SparseMdp(comps)


def storm_state_indices(storm_model, model) -> np.ndarray:
    """Our state index of every Storm state, from Storm's state valuations (PRISM-language builds)."""
    import json

    from mdpdsl.export import variable_names

    names = variable_names(model)
    sv = storm_model.state_valuations
    out = np.empty(storm_model.nr_states, dtype=np.int64)
    for s in range(storm_model.nr_states):
        j = json.loads(str(sv.to_json(s)))
        val = {c.name: (c.labels[j[n]] if c.kind == "enum" else j[n]) for n, c in zip(names, model.codec.components, strict=True)}
        out[s] = model.state_index(val, use_init_defaults=False)
    return out


def read_storm_explicit(directory, stem: str) -> dict:
    """Parse Storm's explicit MDP files (``.tra`` with its hint, ``#DECLARATION`` labels, header-less rewards).

    Returns ``src, choice, dst, prob`` arrays, ``labels`` as ``{name: [states]}``,
    ``choice_labels`` as ``{(state, choice): label}``, and ``trew`` (aligned
    with the transitions) or ``srew`` (per state).
    """
    from pathlib import Path

    d = Path(directory)
    lines = (d / f"{stem}.tra").read_text().splitlines()
    assert lines[0] == "mdp"
    rows = [line.split() for line in lines[1:]]
    out = {"src": np.array([int(r[0]) for r in rows]), "choice": np.array([int(r[1]) for r in rows]),
           "dst": np.array([int(r[2]) for r in rows]), "prob": np.array([float(r[3]) for r in rows])}

    def declared(path):
        text = path.read_text().splitlines()
        assert text[0] == "#DECLARATION" and text[2] == "#END"
        return text[1].split(), [line.split() for line in text[3:]]

    names, rows = declared(d / f"{stem}.lab")
    out["labels"] = {n: [] for n in names}
    for s, *labs in rows:
        for lab in labs:
            out["labels"][lab].append(int(s))
    names, rows = declared(d / f"{stem}.chlab")
    out["choice_labels"] = {(int(s), int(c)): lab for s, c, lab in rows}
    assert set(out["choice_labels"].values()) <= set(names)
    if (d / f"{stem}.trew").is_file():
        key = {k: i for i, k in enumerate(zip(out["src"].tolist(), out["choice"].tolist(), out["dst"].tolist(), strict=True))}
        trew = np.zeros(len(key))
        for line in (d / f"{stem}.trew").read_text().splitlines():
            s, c, t, r = line.split()
            trew[key[(int(s), int(c), int(t))]] = float(r)
        out["trew"] = trew
    if (d / f"{stem}.srew").is_file():
        srew = np.zeros(int(out["src"].max()) + 1)
        for line in (d / f"{stem}.srew").read_text().splitlines():
            s, r = line.split()
            srew[int(s)] = float(r)
        out["srew"] = srew
    return out


def with_labels(model):
    """``model`` with two labels filled in by hand, the way ``label`` declarations fill them (issue 14).

    ``low``: the first state component at its least value; ``at[V]`` (a family
    member): the first component at its greatest value ``V``.  Sets
    ``model.labels`` (name -> boolean array) and the IR's ``labels`` (name ->
    condition), and returns the model.
    """
    import types

    from mdpdsl import ir

    mir = model.ir
    comp = mir.components[0]
    assert model.codec.names[0] == comp.name
    digits = model.codec.digits(np.arange(model.n_states))[:, 0]
    top = comp.size - 1

    def equals(digit):
        value = comp.values_of(np.array([digit]))[0]
        return ir.Cmp("==", ir.Comp(comp.cid, comp.ty), ir.Lit(value.item(), comp.ty))

    member = f"at[{comp.format_digit(top)}]"
    model.labels = {"low": digits == 0, member: digits == top}
    mir.labels = [types.SimpleNamespace(name="low", family="low", index=(), node=equals(0), span=None),
                  types.SimpleNamespace(name=member, family="at", index=(comp.format_digit(top),), node=equals(top),
                                        span=None)]
    return model
