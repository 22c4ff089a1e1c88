"""Offline/online split: save a solved decomposition, load it to plan without re-solving.

A mission file (``.npz``, no pickle) holds each low level's matrices, policy
and option model, and the high level's decision points, values and options,
plus a fingerprint of the model's semantics (:func:`mdpdsl.fingerprint.ir_fingerprint`:
the resolved model, its parameters and data, not its text): loading it
against a different model is refused, a comment or a reformatting is fine.  :func:`export_levels` writes every level as a
standalone compiled model (``.npz``) with a JSON manifest, for other planners.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write, make_directory, open_npz
from ..fingerprint import ir_fingerprint
from ..lower import Lowering
from ..model import CompiledModel, RewardParts, StateCodec
from ..policy import Policy
from .highlevel import HighLevel, Transitions
from .lowlevel import LowLevel, OptionModel
from .structure import low_level_ir

__all__ = ["fingerprint", "save_mission", "load_mission", "export_levels"]

#: 2: the fingerprint is of the semantics; 1 (read too): of the text and parameters.
FORMAT = 2
#: The exact fidelity's arrays: ``exact-4`` rows of option models only where options run
#: (:data:`~.layout.Opts`); ``exact-3`` (read too) a reward and a row pointer per option state.
LAYOUT = "exact-4"


def fingerprint(model_ir) -> str:
    """The fingerprint a mission of ``model_ir`` carries (see :func:`mdpdsl.fingerprint.ir_fingerprint`)."""
    return ir_fingerprint(model_ir)


def _text_fingerprint(model_ir) -> str:
    """What format 1 missions carry: a digest of the model text and parameters."""
    h = hashlib.sha256()
    h.update(model_ir.text.encode())
    h.update(json.dumps({k: (v if not hasattr(v, "item") else v.item()) for k, v in sorted(model_ir.params.items())},
                        sort_keys=True).encode())
    return h.hexdigest()


_FLAT_STEP = ("term_z", "avail", "pp", "pz", "pg", "r0", "rrow", "rrv", "owner", "touch", "ev")
_OPTION = ("values", "reach", "goal")  # per option; policies, stops and option models live in the Opts arrays


def _exact_arrays(bl) -> tuple[dict, dict]:
    """The exact fidelity's mission: the flat step, every option, the solved high level and controller values."""
    H = bl.exact
    F = H.flat
    arrays = {f"fs_{name}": getattr(F, name) for name in _FLAT_STEP}
    arrays.update({f"opts_{name}": arr for name, arr in zip(H.opts._fields, H.opts, strict=True)})
    lows = []
    for i, low in enumerate(bl.lows):
        for name in _OPTION:
            if getattr(low, name) is not None:
                arrays[f"op{i}_{name}"] = getattr(low, name)
        lows.append({"label": low.label, "target": low.target, "exit": low.exit, "ysize": low.ysize,
                     "requires": list(low.requires), "iterations": low.iterations})
    keys, values, best = H.known()
    arrays.update(hl_keys=keys, hl_values=values, hl_best=best)
    mk, mv, md = H.memo_items()
    arrays.update(ctrl_keys=mk, ctrl_values=mv, ctrl_decisions=md)
    for i, r in enumerate(H.rollout.chain() if H.rollout is not None else []):
        rk, rv, rd, ra = r.items()
        arrays.update({f"roll{i}_keys": rk, f"roll{i}_values": rv, f"roll{i}_decisions": rd, f"roll{i}_actions": ra})
    return arrays, {"options": lows, "exits": list(bl.exits), "alternatives": bl.alternatives,
                    "weigh_ties": bl.weigh_ties, "lookahead": bl.lookahead, "rollout": bl.rollout}


def _load_exact(bl, z, meta) -> None:
    from . import layout as kernels
    from .exact import ExactHighLevel, ExactLow

    m = bl.ir
    F = kernels.FlatStep(np.int64(bl.nZ), np.int64(bl.nZ // m.clock.size), np.int64(bl.n_targets),
                         np.int64(len(m.actions)), np.int64(z["fs_pp"].shape[2]), bl.ysize,
                         *[z[f"fs_{name}"] for name in _FLAT_STEP])
    opts = _saved_opts(z, meta)
    lows = []
    for i, info in enumerate(meta["options"]):
        values, reach, goal = [z[f"op{i}_{name}"] if f"op{i}_{name}" in z.files else None for name in _OPTION]
        low = ExactLow(info["label"], info["target"], info["exit"], int(info["ysize"]), values, None, reach, goal,
                       requires=tuple(info["requires"]), iterations=int(info.get("iterations", 0)))
        low.flat, low._bl = F, bl
        lows.append(low)
    bl.exits = tuple(meta.get("exits", bl.exits))
    bl.alternatives = int(meta.get("alternatives", 0))  # missions saved before it weighed its best option alone
    bl.weigh_ties = bool(meta.get("weigh_ties", False))
    bl.lookahead = bool(meta.get("lookahead", False))  # missions saved before the controller looked ahead
    bl.rollout = int(meta.get("rollout", 0))  # missions saved before the rollout ran none
    bl.lows = lows
    bl.option_labels = [low.label for low in lows] + [f"act:{a.name}" for a in m.actions]
    bl.exact = ExactHighLevel(bl, F, lows, opts=opts)
    bl.exact.restore(z["hl_keys"], z["hl_values"], z["hl_best"], z["ctrl_keys"], z["ctrl_values"],
                     z["ctrl_decisions"])
    for i, r in enumerate(bl.exact.rollout.chain() if bl.exact.rollout is not None else []):
        if f"roll{i}_keys" in z.files:
            r.restore(*(z[f"roll{i}_{name}"] for name in ("keys", "values", "decisions", "actions")))
    from .exact import ExactView

    bl.high = ExactView(bl)


def _saved_opts(z, meta):
    """The options' :data:`~.layout.Opts` of a mission; a mission of layout ``exact-3`` (a reward and a row
    pointer per low-level state) gets the rows of the states that do not stop, with the same values."""
    from . import layout

    if meta.get("layout") == LAYOUT:
        got = {name: z[f"opts_{name}"] for name in layout.Opts._fields}
        got["rshift"] = np.int64(got["rshift"])
        return layout.Opts(**got)
    got = {name: z[f"opts_{name}"] for name in layout.Opts._fields if f"opts_{name}" in z.files}
    n_hl = int(got["Eptr"].size - 1)  # the high level's own options' states had rows
    run = ~got["stop"][:n_hl]
    eptr = np.zeros(int(np.count_nonzero(run)) + 1, dtype=np.int64)
    eptr[1:] = got["Eptr"][1:][run]  # the states that stop had empty rows
    got.update(rshift=np.int64(layout.ROW_SHIFT), Orank=layout.row_ranks(got["stop"][:n_hl], layout.ROW_SHIFT),
               Ropt=got["Ropt"][run], Eptr=layout.row_pointers(eptr))
    return layout.Opts(**got)


def save_mission(bl, path) -> Path:
    """Write everything :meth:`BiLevel.plan` needs (atomically)."""
    bl._require_solved()
    if bl.exact is not None:
        arrays, extra = _exact_arrays(bl)
        meta = {"kind": "mdpdsl.Mission", "format": FORMAT, "fidelity": bl.fidelity, "fingerprint": fingerprint(bl.ir),
                "model": bl.ir.name, "stats": {k: v for k, v in bl.stats.items() if isinstance(v, (int, float))},
                "layout": LAYOUT,
                **extra}
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
    arrays = {}
    meta = {"kind": "mdpdsl.Mission", "format": FORMAT, "fidelity": bl.fidelity, "fingerprint": fingerprint(bl.ir),
            "model": bl.ir.name, "options": bl.option_labels, "lows": [], "stats": {k: v for k, v in bl.stats.items()
                                                                                    if isinstance(v, (int, float))}}
    for i, low in enumerate(bl.lows):
        m, o = low.model, low.option
        pre = f"ll{i}_"
        arrays.update({
            pre + "P_indptr": m.P.indptr, pre + "P_indices": m.P.indices, pre + "P_data": m.P.data,
            pre + "R": m.R, pre + "mask": m.mask, pre + "terminal": m.terminal,
            pre + "values": low.policy.values, pre + "actions": low.policy.actions,
            pre + "goal": low.goal, pre + "flat_terminal": low.flat_terminal, pre + "reach": low.reach,
            pre + "stops0": low.stops0, pre + "pre_goal": low.pre_goal, pre + "completing": low.completing,
            pre + "stops": o.stops, pre + "reward": o.reward, pre + "duration": o.duration,
            pre + "E_indptr": o.end.indptr, pre + "E_indices": o.end.indices, pre + "E_data": o.end.data,
        })
        if o.deterministic:
            arrays[pre + "end_state"] = o.end_state
            arrays[pre + "end_weight"] = o.end_weight
        meta["lows"].append({"label": low.label, "target": low.target, "deterministic": o.deterministic,
                             "backend": low.policy.backend})
    codes, tr = bl.high.arrays()
    arrays.update({"hl_codes": codes, "hl_values": bl.high.values, "hl_best": bl.high.best, "hl_offered": tr.offered,
                   "hl_reward": tr.reward, "hl_duration": tr.duration, "hl_indptr": tr.indptr, "hl_succ": tr.succ,
                   "hl_weight": tr.weight, "hl_terminal": tr.terminal})
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def load_mission(bl, path) -> None:
    """Fill an unsolved :class:`BiLevel` from a mission file written by :func:`save_mission`."""
    with open_npz(path, "mdpdsl.Mission", "a bi-level mission file",
                  hint="write one with 'mdpdsl solve FILE --bilevel -o mission.npz'") as (z, meta):
        _load_into(bl, Path(path), z, meta)


def _load_into(bl, path, z, meta) -> None:
    old_format = meta.get("format", 1) < 2
    if meta["fingerprint"] != (_text_fingerprint(bl.ir) if old_format else fingerprint(bl.ir)):
        notes = ("it was written by an older mdpdsl, whose fingerprint covers the model's text: "
                 "any edit, even of a comment, tells it apart",) if old_format else ()
        raise MdpdslError(Diagnostic("E803", f"{path} was solved for a different model or different parameters",
                                     notes=notes,
                                     hint=f"it belongs to model '{meta['model']}'; pass the same file and -p values, or re-solve"))
    if meta["fidelity"] != bl.fidelity:
        raise MdpdslError(Diagnostic("E803", f"{path} holds a '{meta['fidelity']}' solution, not '{bl.fidelity}'",
                                     hint=f"pass --fidelity {meta['fidelity']}"))
    if bl.fidelity == "exact":
        if meta.get("layout") not in (LAYOUT, "exact-3"):
            raise MdpdslError(Diagnostic("E803", f"{path} was written by an older mdpdsl (its exact fidelity had no "
                                                 "exit values)", hint="re-solve: mdpdsl solve FILE --bilevel -o mission.npz"))
        _load_exact(bl, z, meta)
        bl.stats.update(meta.get("stats", {}))
        bl.stats["loaded_from"] = str(path)
        return
    import scipy.sparse as sp  # the other fidelities' option models are sparse matrices

    dec = bl.structure
    lows = []
    for i, info in enumerate(meta["lows"]):
        pre = f"ll{i}_"
        spec = low_level_ir(dec, info["target"])
        lw = Lowering(spec.ir)
        S, A = z[pre + "R"].shape
        P = sp.csr_array((z[pre + "P_data"], z[pre + "P_indices"], z[pre + "P_indptr"]), shape=(S * A, S))
        layers = np.arange(0, S + 1, lw.layer_size, dtype=np.int64) if spec.ir.clock is not None else None
        model = CompiledModel(spec.ir.name, spec.ir.discount, [a.name for a in spec.ir.actions], P, z[pre + "R"],
                              z[pre + "mask"], z[pre + "terminal"], np.zeros(0, dtype=np.int64), np.zeros(0), lw.codec,
                              RewardParts([], [], S, A), layers, spec.ir.clock.name if spec.ir.clock else None, ir=spec.ir)
        policy = Policy(z[pre + "values"], z[pre + "actions"], info["backend"], 0, 0.0, True, "loaded", None, 0.0,
                        lw.codec, model.action_names, model.discount)
        E = sp.csr_array((z[pre + "E_data"], z[pre + "E_indices"], z[pre + "E_indptr"]), shape=(S, S))
        opt = OptionModel(E, z[pre + "reward"], z[pre + "duration"], z[pre + "stops"], info["deterministic"],
                          z[pre + "end_state"] if info["deterministic"] else None,
                          z[pre + "end_weight"] if info["deterministic"] else None)
        lows.append(LowLevel(info["label"], spec, model, policy, z[pre + "goal"], z[pre + "flat_terminal"], z[pre + "reach"],
                             opt, np.asarray(spec.actions, dtype=np.int64), flat_strides=bl.codec.strides[spec.components],
                             stops0=z[pre + "stops0"], pre_goal=z[pre + "pre_goal"], completing=z[pre + "completing"]))
    bl.lows = lows
    bl._build_fidelity_tables()
    high = HighLevel(bl._expand, bl._clock_of, bl.n_options, bl.option_labels)
    codes = z["hl_codes"]
    tr = Transitions(z["hl_offered"], z["hl_reward"], z["hl_duration"], z["hl_indptr"], z["hl_succ"], z["hl_weight"],
                     z["hl_terminal"])
    high._merge(codes, z["hl_values"], z["hl_best"], tr)
    bl.high = high
    bl.stats.update(meta.get("stats", {}))
    bl.stats["loaded_from"] = str(path)


def export_levels(bl, directory) -> Path:
    """Write each level as a compiled model (``.npz``) plus ``manifest.json`` into ``directory``.

    At ``exact`` fidelity the low levels written are the targets' and
    finish's (the other options share their target's matrices and differ
    only in their exit values, listed in the manifest).
    """
    bl._require_solved()
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise MdpdslError(Diagnostic("E803", f"{d} exists and is not a directory"))
    make_directory(d)
    manifest = {"model": bl.ir.name, "fidelity": bl.fidelity, "discount": bl.ir.discount, "targets": bl.targets,
                "fingerprint": fingerprint(bl.ir), "low_level": [], "high_level": None}
    if bl.exact is not None:
        from .exact import to_compiled

        for i, low in enumerate(bl.lows[:bl.n_targets + 1]):
            model, _order = to_compiled(bl, low)
            name = f"low_{i:02d}_{_safe(low.label)}.npz"
            model.save(d / name)
            comps = bl.structure.low_level_components(low.target)
            manifest["low_level"].append({
                "target": low.label, "file": name, "states": model.n_states, "actions": model.n_actions,
                "components": [bl.ir.components[c].name for c in comps], "flat_actions": list(model.action_names),
            })
        manifest["options"] = [{"label": low.label, "target": bl.targets[low.target] if low.target is not None else None,
                                "exit": low.exit,
                                "then": bl.targets[low.requires[0]] if low.requires[0] >= 0 else None}
                               for low in bl.lows]
    else:
        _export_lows(bl, d, manifest)
    hl = high_level_model(bl)
    hl.save(d / "high.npz")
    manifest["high_level"] = {"file": "high.npz", "states": hl.n_states, "actions": hl.n_actions,
                              "options": bl.option_labels,
                              "note": "P holds probability x gamma^(tau-1): Q = R + gamma * P V gives the option values"}
    atomic_write(d / "manifest.json", lambda f: f.write(json.dumps(manifest, indent=2).encode()))
    return d


def _export_lows(bl, d: Path, manifest: dict) -> None:
    for i, low in enumerate(bl.lows):
        name = f"low_{i:02d}_{_safe(low.label)}.npz"
        low.model.save(d / name)
        manifest["low_level"].append({
            "target": low.label, "file": name, "states": low.model.n_states, "actions": low.model.n_actions,
            "components": [bl.ir.components[c].name for c in low.spec.components],
            "flat_actions": [bl.ir.actions[int(a)].name for a in low.flat_actions],
        })


def _safe(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in label)


def high_level_model(bl) -> CompiledModel:
    """The high level as a :class:`CompiledModel` over the discovered decision points.

    Its rows hold ``weight / gamma`` so that the usual backup ``R + gamma * P V``
    is the semi-MDP backup ``R + sum weight * V``.
    """
    if bl.exact is not None:
        from .exact import high_level_compiled

        return high_level_compiled(bl)
    import scipy.sparse as sp

    codes, tr = bl.high.arrays()
    n, O = tr.offered.shape
    gamma = bl.ir.discount
    pos = bl.high.find(tr.succ)
    P = sp.csr_array((tr.weight / gamma, pos, tr.indptr), shape=(n * O, n))
    codec = StateCodec(bl.codec.components, bl.codec.order, codes)
    roots = np.unique(bl.roots())
    init = codec.index_of_code(roots)
    clock = bl.ir.clock
    t = bl._clock_of(codes)
    layers = np.searchsorted(t, np.arange(clock.size + 1), side="left").astype(np.int64)
    R = np.where(tr.offered, tr.reward, 0.0)
    parts = RewardParts(["option_reward"], [None], n, O)
    for o in range(O):
        parts.set("option_reward", o, R[:, o])
    return CompiledModel(f"{bl.ir.name}.high", gamma, list(bl.option_labels), P, R, tr.offered.copy(),
                         ~tr.offered.any(axis=1), init, np.full(init.size, 1.0 / init.size), codec, parts, layers,
                         clock.name, reachable_only=True)
