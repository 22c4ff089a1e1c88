"""Translate a model's IR into a PRISM-language ``mdp`` module.

The IR (:mod:`mdpdsl.ir`) is fully resolved: parameters, constants and
formulas are folded in and families are expanded, so every expression is over
state components and constant tables.  The translation is direct:

- each component becomes a variable (``x : [1..10];``, ``b : bool;``; enums
  become their ordinals ``[0..n-1]``), family members are named ``visited_1``;
- the initial support becomes an ``init ... endinit`` predicate (PRISM has
  initial *sets*; mdpdsl's distribution is uniform over that set);
- each action becomes one command ``[up] !terminal & guard -> p1:(...) + ...;``
  and terminal states get the explicit self-loop ``[terminal] terminal -> true;``
  (see :mod:`mdpdsl.interop.export` for why);
- rewards become transition-reward items ``[up] true : value;`` in a
  ``rewards "reward"`` structure (the total) and one structure per term, so
  ``R(s, a)`` is exact; the ``action`` keyword inside rewards is resolved per
  command;
- table lookups with a state-dependent index, family selections and
  membership in constant sets are expanded into conditionals and
  disjunctions; ``//``, ``%``, ``abs``, ``sqrt`` and ``round`` are written
  with PRISM's ``floor``, ``pow``, ``max`` so that they agree with mdpdsl
  for every sign (``round`` rounds half to even, as numpy does).

The model is not expressible (``E801``) when the IR contains a construct with
no PRISM counterpart, or a non-finite constant.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write_text
from ..model import CompiledModel
from .labels import state_labels
from .naming import (
    REWARD_NAME,
    TERMINAL_LABEL,
    action_labels,
    checker_names,
    number_text,
    reward_names,
    storm_property,
    variable_names,
)

__all__ = ["export_prism_lang", "prism_program"]


def _fail(message: str, node: Optional[ir.Node] = None, path: Optional[str] = None) -> MdpdslError:
    return MdpdslError(Diagnostic("E801", f"cannot express the model in the PRISM language: {message}",
                                  getattr(node, "span", None), path if getattr(node, "span", None) else None,
                                  hint="export the explicit formats instead (--format prism or --format drn)"))


def _real(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise _fail(f"the constant {x} is not finite")
    text = repr(abs(x))
    if "." not in text and "e" not in text:
        text += ".0"
    return f"(-{text})" if x < 0 else text


def _int(x: int) -> str:
    x = int(x)
    return f"({x})" if x < 0 else str(x)


class _Translator:
    def __init__(self, mir: ir.ModelIR, names: list[str]):
        self.mir = mir
        self.names = names

    def const(self, value, ty: ir.Ty) -> str:
        if isinstance(value, (bool, np.bool_)) or ty.kind == "bool":
            return "true" if bool(value) else "false"
        if ty.kind in ("int", "enum"):
            return _int(value)
        if ty.kind == "real":
            return _real(value)
        if isinstance(value, (int, np.integer)):
            return _int(value)
        if isinstance(value, (float, np.floating)):
            return _real(value)
        raise _fail(f"a constant of type {ty} has no PRISM counterpart")

    def expr(self, node: ir.Node, action: Optional[int] = None) -> str:
        e = lambda n: self.expr(n, action)  # noqa: E731
        t = type(node)
        if t is ir.Lit:
            return self.const(node.value, node.ty)
        if t is ir.Comp:
            return self.names[node.cid]
        if t is ir.Cmp:
            op = "=" if node.op == "==" else node.op
            return f"({e(node.left)} {op} {e(node.right)})"
        if t is ir.And:
            return "(" + " & ".join(e(i) for i in node.items) + ")"
        if t is ir.Or:
            return "(" + " | ".join(e(i) for i in node.items) + ")"
        if t is ir.Un:
            return f"(!{e(node.operand)})" if node.op == "not" else f"(-{e(node.operand)})"
        if t is ir.Bin:
            a, b = e(node.left), e(node.right)
            op = node.op
            if op in ("+", "-", "*", "/"):
                return f"({a} {op} {b})"
            if op == "//":
                return f"floor({a} / {b})"
            if op == "%":  # floor modulo, as numpy: a - b*floor(a/b)
                return f"({a} - {b} * floor({a} / {b}))"
            if op == "^":
                return f"pow({a}, {b})"
            raise _fail(f"operator {op}", node, self.mir.path)
        if t is ir.If:
            return f"({e(node.test)} ? {e(node.then)} : {e(node.orelse)})"
        if t is ir.Fn:
            args = [e(a) for a in node.args]
            name = node.name
            if name in ("min", "max"):
                return f"{name}({', '.join(args)})"
            if name in ("floor", "ceil"):
                return f"{name}({args[0]})"
            if name == "abs":
                return f"max({args[0]}, -{args[0]})"
            if name == "sqrt":
                return f"pow({args[0]}, 0.5)"
            if name == "real":
                return f"(1.0 * {args[0]})"
            if name == "round":  # half to even, as numpy
                x = args[0]
                f = f"floor({x})"
                return (f"(({x}) - {f} = 0.5 ? ({f} - 2 * floor({f} / 2) = 0 ? {f} : {f} + 1) : floor(({x}) + 0.5))")
            raise _fail(f"the function {name}()", node, self.mir.path)
        if t is ir.Lookup:
            return self.lookup(node, action)
        if t is ir.Select:
            idx = e(node.index)
            # Same precedence as the evaluator: later positions win, option 0 is the default.
            out = e(node.options[0])
            for pos, opt in zip(node.positions[1:], node.options[1:], strict=True):
                out = f"({idx} = {self.const(pos, node.index.ty)} ? {e(opt)} : {out})"
            return out
        if t is ir.InRange:
            x = e(node.item)
            return f"({x} >= {_int(node.lo)} & {x} <= {_int(node.hi)})"
        if t is ir.InValues:
            items = [e(i) for i in node.items]
            members = sorted(node.members, key=lambda m: tuple(str(v) for v in m))
            if not members:
                return "false"
            terms = []
            for m in members:
                conj = [f"{x} = {self.const(v, i.ty)}" for x, v, i in zip(items, m, node.items, strict=True)]
                terms.append("(" + " & ".join(conj) + ")")
            return "(" + " | ".join(terms) + ")"
        if t is ir.ActionIs:
            if action is None:
                raise _fail("'action' used outside a reward", node, self.mir.path)
            return "true" if action in node.actions else "false"
        raise _fail(f"the construct {t.__name__}", node, self.mir.path)

    def lookup(self, node: ir.Lookup, action: Optional[int]) -> str:
        table = self.mir.tables[node.table]
        args = [self.expr(a, action) for a in node.args]

        def build(dim: int, prefix: tuple) -> str:
            if dim == len(args):
                return self.const(table.array[prefix].item(), table.ty)
            dom = table.domains[dim]
            out = build(dim + 1, prefix + (dom.size - 1,))
            for p in range(dom.size - 2, -1, -1):
                v = dom.lo + p if dom.kind == "range" else p
                out = f"({args[dim]} = {_int(v)} ? {build(dim + 1, prefix + (p,))} : {out})"
            return out

        if any(d.kind not in ("range", "enum") for d in table.domains):
            raise _fail(f"table {node.table} is indexed by a set of values", node, self.mir.path)
        return build(0, ())


def _init_predicate(mir: ir.ModelIR, tr: _Translator) -> str:
    parts = []
    for c in mir.components:
        name = tr.names[c.cid]
        if c.init is not None:
            digits = sorted(int(d) for d in np.asarray(c.init).tolist())
        elif mir.init_predicate is None:
            digits = [0]
        else:
            continue
        vals = [c.lo + d if c.kind == "range" else d for d in digits]
        if c.kind == "bool":
            if set(digits) == {0, 1}:
                continue
            parts.append(name if digits == [1] else f"!{name}")
        elif vals == list(range(vals[0], vals[-1] + 1)):
            if len(digits) == c.size:
                continue
            parts.append(f"{name} = {_int(vals[0])}" if len(vals) == 1 else f"({name} >= {_int(vals[0])} & {name} <= {_int(vals[-1])})")
        else:
            parts.append("(" + " | ".join(f"{name} = {_int(v)}" for v in vals) + ")")
    if mir.init_predicate is not None:
        parts.append(tr.expr(mir.init_predicate))
    return " & ".join(parts) if parts else "true"


def prism_program(model: CompiledModel) -> str:
    """The PRISM-language text of ``model`` (see the module docstring for the translation).

    Parameters
    ----------
    model:
        A model compiled from source (it carries its IR in ``model.ir``).

    Returns
    -------
    str
        A complete ``mdp`` program with one module, the labels of
        :func:`~mdpdsl.interop.labels.state_labels` and reward structures ``reward`` (total) and one per term.

    Raises
    ------
    MdpdslError
        ``E801`` if the model has no IR (e.g. loaded from ``.npz``) or uses a
        construct PRISM cannot express.
    """
    mir = model.ir
    if mir is None:
        raise MdpdslError(Diagnostic("E801", "this model has no source IR (it was loaded from a file), so it cannot be written "
                                             "in the PRISM language", hint="compile it from its .mdp source, or export --format drn"))
    names = variable_names(model)
    if len(names) != len(mir.components):  # pragma: no cover - codec and IR always agree
        raise _fail("the components and the codec disagree")
    tr = _Translator(mir, names)
    labels = action_labels(model)
    module = checker_names([model.name], set(names) | set(labels) | {TERMINAL_LABEL})[0]
    term = tr.expr(mir.terminal) if mir.terminal is not None else None
    out = [
        f"// Generated by mdpdsl from model '{model.name}'" + (f" ({model.source_path})" if model.source_path else ""),
        f"// Discount {number_text(model.discount)}: mdpdsl's optimum is Storm's {storm_property(model)}",
        "// Terminal states have one zero-reward self-loop [terminal]; the initial distribution",
        "// is uniform over the init states.",
        "mdp",
        "",
        f"module {module}",
    ]
    out += _variable_lines(mir, names)
    out.append("")
    out += _command_lines(mir, tr, labels, term)
    out += ["endmodule", ""]
    out.append(f"init {_init_predicate(mir, tr)} endinit")
    out.append("")
    out += _label_lines(model, tr, term)
    out.append("")
    out += _reward_lines(mir, tr, labels)
    return "\n".join(out)


def _label_lines(model: CompiledModel, tr: _Translator, term: Optional[str]) -> list[str]:
    """``label "terminal" = ...;`` (``false`` without terminal states), the goals and the model's own labels.

    ``init`` is PRISM's built-in label of the ``init ... endinit`` states.
    """
    out = []
    for lab in state_labels(model)[1:]:
        if lab.name == TERMINAL_LABEL:
            text = term if term is not None else "false"
        elif lab.node is None:
            raise _fail(f"the label '{lab.source}' has no expression in the model's IR")
        else:
            text = tr.expr(lab.node)
        out.append(f'label "{lab.name}" = {text};')
    return out


def _variable_lines(mir: ir.ModelIR, names: list[str]) -> list[str]:
    """One declaration per component (enums as ordinals, with a comment naming the labels)."""
    out = []
    for c, n in zip(mir.components, names, strict=True):
        if c.kind == "bool":
            out.append(f"  {n} : bool;")
        else:
            hi = c.lo + c.size - 1 if c.kind == "range" else c.size - 1
            lo = c.lo if c.kind == "range" else 0
            note = f"  // {c.name}" + (f" in {{{', '.join(c.labels)}}} (ordinals)" if c.kind == "enum" else "")
            out.append(f"  {n} : [{_int(lo)}..{_int(hi)}];" + (note if (n != c.name or c.kind == "enum") else ""))
    return out


def _command_lines(mir: ir.ModelIR, tr: _Translator, labels: list[str], term: Optional[str]) -> list[str]:
    """One command per action (guarded by ``!terminal``), then the terminal self-loop."""
    out = []
    for a, lab in zip(mir.actions, labels, strict=True):
        guard = []
        if term is not None:
            guard.append(f"!{term}")
        if a.guard is not None:
            guard.append(tr.expr(a.guard))
        outcomes = []
        for o in a.outcomes:
            ups = [f"({tr.names[cid]}' = {tr.expr(node)})" for cid, node in sorted(o.updates.items())]
            upd = " & ".join(ups) if ups else "true"
            if len(a.outcomes) == 1 and isinstance(o.prob, ir.Lit) and float(o.prob.value) == 1.0:
                outcomes.append(upd)
            else:
                outcomes.append(f"{tr.expr(o.prob)} : {upd}")
        out.append(f"  [{lab}] {' & '.join(guard) if guard else 'true'} -> " + " + ".join(outcomes) + ";")
    if term is not None:
        out.append(f"  [{TERMINAL_LABEL}] {term} -> true;")
    return out


def _reward_lines(mir: ir.ModelIR, tr: _Translator, labels: list[str]) -> list[str]:
    """The ``reward`` structure (every term) and one structure per term, as transition-reward items."""

    def items(terms) -> list[str]:
        lines = []
        for a, lab in zip(mir.actions, labels, strict=True):
            vals = []
            for rt in terms:
                if rt.actions is not None and a.aid not in rt.actions:
                    continue
                if isinstance(rt.value, ir.Lit) and float(rt.value.value) == 0:
                    continue
                vals.append(tr.expr(rt.value, action=a.aid))
            if vals:
                lines.append(f"  [{lab}] true : {' + '.join(vals)};")
        return lines

    out = [f'rewards "{REWARD_NAME}"', *items(mir.rewards), "endrewards", ""]
    for rt, n in zip(mir.rewards, reward_names([t.name for t in mir.rewards]), strict=True):
        out += [f'rewards "{n}"', *items([rt]), "endrewards", ""]
    return out


def export_prism_lang(model: CompiledModel, path: str | os.PathLike) -> dict[str, Path]:
    """Write :func:`prism_program` to ``path`` and its property to ``path`` with suffix ``.props``.

    Returns
    -------
    dict
        ``{"prism": path, "props": props_path}``.

    Raises
    ------
    MdpdslError
        ``E801`` when the model is not expressible, ``E803`` for file errors.
    """
    path = Path(path)
    text = prism_program(model)
    files = {"prism": atomic_write_text(path, [text])}
    files["props"] = atomic_write_text(path.with_suffix(".props"), [
        f"// mdpdsl's discounted optimum (gamma = {number_text(model.discount)}); Storm syntax\n",
        storm_property(model) + "\n"])
    return files
