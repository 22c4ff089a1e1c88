"""Derive the bi-level split of a model from its tags, and check that it is sound.

The targets are the elements of the set that indexes the ``tracking``
families (or the set of the ``goal`` declaration).  For target ``k`` the
low-level model keeps the ``telemetry`` components and ``k``'s own tracking
components, the actions that are not members of another target's action
family, the ``obst`` rewards and ``k``'s ``tgts`` rewards, and ends when the
flat model terminates or ``goal[k]`` holds.  The ``finish`` low level keeps
telemetry only and the ``obst`` rewards, and runs until the flat model ends.

Soundness: every expression a low level evaluates must be a function of that
low level's own components.  The check is syntactic first (which components
an expression reads, recorded in a networkx dependency graph) and, where an
expression reads a foreign component, semantic: the expression is evaluated
on the product of the domains it reads and must not vary along the foreign
axes.  (``not (exists j: pays(j))`` in a measurement bonus reads every
target's tracking, but cannot change the bonus when targets are never
neighbours.)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Optional

import numpy as np

from .. import ir
from ..errors import Diagnostic, MdpdslError, Span
from ..evaluate import Evaluator
from ..values import format_value

if TYPE_CHECKING:
    import networkx as nx

__all__ = ["TargetSpec", "Decomposition", "derive_structure", "substitute", "low_level_ir", "FINISH"]

#: Label of the finish option (the reference's exit actions).
FINISH = "finish"
_SEMANTIC_LIMIT = 40_000_000


@dataclass
class TargetSpec:
    """One target of the decomposition."""

    value: object  # the IR value of the set element
    label: str
    tracking: list[int]  # flat component ids of this target's tracking
    goal: ir.Node
    rewards: list[str]  # names of this target's tgts terms
    actions: list[int]  # flat action ids that belong to this target only


@dataclass
class Decomposition:
    """The split, as derived from the tags (see the module docstring)."""

    ir: ir.ModelIR
    target_set: str
    targets: list[TargetSpec]
    telemetry: list[int]
    high_level_only: list[int]
    shared_actions: list[int]
    obst_rewards: list[str]

    @property
    def dependencies(self) -> nx.DiGraph:
        """Expressions -> the state components they read (:func:`dependency_graph`; built on first use)."""
        got = self.__dict__.get("_dependencies")
        if got is None:
            got = dependency_graph(self)
            self.__dict__["_dependencies"] = got
        return got

    @property
    def codec(self):
        """The flat model's state codec (no matrices are built)."""
        got = self.__dict__.get("_codec")
        if got is None:
            from ..lower import Lowering

            got = Lowering(self.ir).codec
            self.__dict__["_codec"] = got
        return got

    def target(self, label: str) -> TargetSpec:
        for t in self.targets:
            if t.label == str(label):
                return t
        raise KeyError(label)

    def low_level_components(self, k: Optional[int]) -> list[int]:
        """Flat component ids of low level ``k`` (index into ``targets``; ``None`` = finish)."""
        comps = list(self.telemetry)
        if k is not None:
            comps += self.targets[k].tracking
        return sorted(comps)

    def low_level_actions(self, k: Optional[int]) -> list[int]:
        acts = list(self.shared_actions)
        if k is not None:
            acts += self.targets[k].actions
        return sorted(acts)

    def low_level_rewards(self, k: Optional[int]) -> list[str]:
        names = list(self.obst_rewards)
        if k is not None:
            names += self.targets[k].rewards
        return names


def _fail(model_ir: ir.ModelIR, code: str, message: str, span: Optional[Span] = None, hint=None, notes=(), example=None):
    raise MdpdslError(Diagnostic(code, message, span or model_ir.spans.get("model"), model_ir.path, hint=hint,
                                 notes=tuple(notes), example_state=example), {model_ir.path: model_ir.text})


def _find_target_set(m: ir.ModelIR) -> str:
    if m.goal_set:
        return m.goal_set
    tracking_sets = {c.index_set for c in m.components if c.tag == "tracking" and c.index_set}
    if len(tracking_sets) == 1:
        return tracking_sets.pop()
    if not tracking_sets:
        _fail(m, "E700", "the model has no target set: no 'tracking' state family is indexed by a set",
              hint="declare the targets' tracking as a family, e.g. 'state visited[k in targets] : bool tracking', "
                   "or declare 'goal[k in targets] : ...'")
    _fail(m, "E700", f"the tracking families are indexed by several sets ({', '.join(sorted(tracking_sets))}); "
                     "which one holds the targets is ambiguous",
          hint="declare 'goal[k in TARGETS] : ...' to name the target set")


def _check_supported(m: ir.ModelIR) -> None:
    """E703 for constructs the decomposition does not analyse yet: rewards that read the successor state.

    Outcome families need nothing of their own: a family variable is neither a
    component nor a foreign read, so the low levels' checks and IR treat a family
    like the outcomes it stands for, and the exact fidelity reads every member's
    outcome off the flat step.
    """
    for r in m.rewards:
        if ir.reads_successor(r.value):
            _fail(m, "E703", f"the bi-level decomposition does not handle rewards that read the successor state yet "
                             f"(reward '{r.name}')", r.span, hint="solve the flat model (without --bilevel)")


def derive_structure(m: ir.ModelIR) -> Decomposition:
    """Derive and check the decomposition of a resolved model.

    Raises
    ------
    MdpdslError
        ``E700`` no target set, ``E704`` tracking that no level can track,
        ``E205`` a component or reward without a tag, ``E701`` an unsound
        low level (naming the expression and the foreign component read).
    """
    _check_supported(m)
    target_set = _find_target_set(m)
    fs = m.sets.get(target_set)
    if fs is None:
        _fail(m, "E700", f"the goal set '{target_set}' is not a named set")
    _check_tags(m)
    values = fs.values()
    labels = [fs.label(v) for v in values]
    telemetry = [c.cid for c in m.components if c.tag == "telemetry"]
    by_target, hl_only = _split_tracking(m, target_set, values)
    goals = _target_goals(m, target_set, values, labels, by_target)
    shared, own = _split_actions(m, target_set, values)
    obst, tgts = _split_rewards(m, target_set, values)
    targets = [TargetSpec(v, label, by_target[v], goals[v], tgts[v], own[v]) for v, label in zip(values, labels, strict=True)]
    dec = Decomposition(m, target_set, targets, telemetry, hl_only, shared, obst)
    for k in [None] + list(range(len(targets))):
        check_low_level(dec, k)
    return dec


def _check_tags(m: ir.ModelIR) -> None:
    """E205 for a component or reward without a tag, E704 for a clock that is not telemetry."""
    untagged = [c for c in m.components if c.tag is None]
    if untagged:
        c = untagged[0]
        _fail(m, "E205", f"state '{c.name}' has no tag; the bi-level split needs every component tagged "
                         "'telemetry' or 'tracking'", c.span,
              hint=f"add a tag: state {c.family} ... telemetry (kept by every low level) or tracking (what was achieved)")
    untagged_r = [r for r in m.rewards if r.tag is None]
    if untagged_r:
        r = untagged_r[0]
        _fail(m, "E205", f"reward '{r.name}' has no tag; the bi-level split needs 'tgts' or 'obst'", r.span,
              hint="write 'reward tgts NAME ...' for target rewards, 'reward obst NAME ...' for everything else")
    clock = m.clock
    if clock is not None and clock.tag != "telemetry":
        _fail(m, "E704", f"the clock '{clock.name}' must be telemetry (every low level needs the time)", clock.span)


def _split_tracking(m: ir.ModelIR, target_set: str, values) -> tuple[dict, list[int]]:
    """Each target's tracking components, and the tracking only the high level keeps (E704 if actions change it)."""
    by_target = {v: [] for v in values}
    hl_only = []
    for c in m.components:
        if c.tag != "tracking":
            continue
        if c.index_set == target_set:
            by_target[c.index_value[0]].append(c.cid)
        else:
            hl_only.append(c.cid)
    updated = {cid for a in m.actions for o in a.outcomes for cid in o.updates}
    for cid in hl_only:
        if cid in updated:
            c = m.components[cid]
            _fail(m, "E704", f"tracking component '{c.name}' is not indexed by the target set '{target_set}', "
                             "yet actions change it: no level of the split can track it", c.span,
                  hint=f"index it by the targets (state {c.family}[k in {target_set}] ...) or make it telemetry")
    return by_target, hl_only


def _target_goals(m: ir.ModelIR, target_set: str, values, labels, by_target) -> dict:
    """Each target's goal: declared, or every bool tracking component of the target is true (E702 if neither)."""
    goals = {}
    for v, label in zip(values, labels, strict=True):
        if m.goals and v in m.goals:
            goals[v] = m.goals[v]
        else:
            bools = [cid for cid in by_target[v] if m.components[cid].kind == "bool"]
            if not bools:
                _fail(m, "E702", f"target '{label}' has no goal: it has no bool tracking component and no goal declaration",
                      hint=f"declare 'goal[k in {target_set}] : ...'")
            items = tuple(ir.Comp(cid, ir.BOOL) for cid in bools)
            goals[v] = items[0] if len(items) == 1 else ir.And(items)
    return goals


def _split_actions(m: ir.ModelIR, target_set: str, values) -> tuple[list[int], dict]:
    """Shared actions, and each target's own: members of an action family indexed by the target set."""
    shared, own = [], {v: [] for v in values}
    for a in m.actions:
        if a.index_set == target_set and a.index_value:
            own[a.index_value[0]].append(a.aid)
        else:
            shared.append(a.aid)
    return shared, own


def _split_rewards(m: ir.ModelIR, target_set: str, values) -> tuple[list[str], dict]:
    """The obst rewards, and each target's tgts rewards (E701 for a tgts reward no low level would pay)."""
    obst, tgts = [], {v: [] for v in values}
    for r in m.rewards:
        if r.tag == "obst":
            obst.append(r.name)
        elif r.index_set == target_set and r.index_value:
            tgts[r.index_value[0]].append(r.name)
        else:
            _fail(m, "E701", f"tgts reward '{r.name}' is not indexed by the target set '{target_set}', so no low level "
                             "would ever pay it", r.span,
                  hint=f"index it by the targets (reward tgts {r.family}[k in {target_set}] ...) or tag it obst")
    return obst, tgts


# ---------------------------------------------------------------- dependencies and soundness


def _expressions(dec: Decomposition, k: Optional[int]):
    """(description, node, span, action-or-None) for every expression low level k evaluates."""
    m = dec.ir
    keep = set(dec.low_level_components(k))
    out = []
    if m.terminal is not None:
        out.append(("the terminal condition", m.terminal, m.spans.get("terminal"), None))
    if k is not None:
        out.append((f"goal[{dec.targets[k].label}]", dec.targets[k].goal, m.spans.get("goal"), None))
    for aid in dec.low_level_actions(k):
        a = m.actions[aid]
        if a.guard is not None:
            out.append((f"the guard of action '{a.name}'", a.guard, a.guard_span or a.span, None))
        for j, o in enumerate(a.outcomes):
            where = f"action '{a.name}'" + (f", outcome {j + 1}" if len(a.outcomes) > 1 else "")
            out.append((f"the probability of {where}", o.prob, o.prob.span or o.span, None))
            for cid, node in o.updates.items():
                if cid in keep:
                    out.append((f"the update of '{m.components[cid].name}' in {where}", node, node.span or o.span, None))
    names = set(dec.low_level_rewards(k))
    acts = dec.low_level_actions(k)
    for r in m.rewards:
        if r.name in names:
            for aid in acts if ir.uses_action(r.value) else [None]:
                if aid is not None and r.actions is not None and aid not in r.actions:
                    continue
                out.append((f"reward '{r.name}'", r.value, r.span, aid))
    return out


def dependency_graph(dec: Decomposition) -> nx.DiGraph:
    """Expressions -> the state components they read (edges), for every part of the model."""
    import networkx as nx  # a record for readers of the split: the checks below walk the expressions themselves

    g = nx.DiGraph()
    m = dec.ir
    for c in m.components:
        g.add_node(f"state:{c.name}", kind="component", tag=c.tag, cid=c.cid)
    seen = set()
    for k in [None] + list(range(len(dec.targets))):
        for desc, node, span, _aid in _expressions(dec, k):
            if desc in seen:
                continue
            seen.add(desc)
            g.add_node(desc, kind="expression", line=span.line if span else None)
            for cid in ir.components_read(node):
                g.add_edge(desc, f"state:{m.components[cid].name}")
    return g


def check_low_level(dec: Decomposition, k: Optional[int]) -> None:
    m = dec.ir
    keep = set(dec.low_level_components(k))
    who = "the finish low level" if k is None else f"the low level of target '{dec.targets[k].label}'"
    for desc, node, span, aid in _expressions(dec, k):
        reads = ir.components_read(node)
        foreign = sorted(reads - keep)
        if not foreign:
            continue
        varies = _varies_along(m, node, sorted(reads), foreign, aid)
        if varies is None:
            continue
        cid, state_a, val_a, state_b, val_b = varies
        comp = m.components[cid]
        owner = "another target's tracking" if comp.tag == "tracking" and comp.index_set == dec.target_set else (
            "tracking that only the high level keeps" if comp.tag == "tracking" else "a component it does not keep")
        _fail(m, "E701", f"the decomposition is unsound: {desc} reads '{comp.name}' ({owner}), which {who} does not have",
              span, example=state_a,
              notes=[f"it is {format_value(val_a, 'g')} there, but {format_value(val_b, 'g')} when only '{comp.name}' "
                     f"changes to {format_value(state_b[comp.name], 'g')}"],
              hint="make the expression depend only on telemetry and the target's own tracking "
                   "(e.g. index the action or reward by the target: action measure[k in targets] ...)")


def _varies_along(m: ir.ModelIR, node: ir.Node, reads: list[int], foreign: list[int], aid):
    """None if ``node`` does not change along the foreign components; else an example of a change."""
    sizes = [m.components[c].size for c in reads]
    total = int(np.prod(sizes)) if sizes else 1
    axis = {cid: i for i, cid in enumerate(reads)}
    if total > _SEMANTIC_LIMIT:
        # Too large to verify by evaluation: treat a syntactic read as a dependence.
        return foreign[0], {}, "?", {m.components[foreign[0]].name: "?"}, "?"
    comps = m.components

    def comp_value(cid):
        i = axis[cid]
        sh = [1] * len(reads)
        sh[i] = sizes[i]
        return comps[cid].values_of(np.arange(sizes[i], dtype=np.int64).reshape(sh))

    ev = Evaluator(m.tables, comp_value)
    if aid is not None:
        ev = ev.with_action(aid)
    with np.errstate(all="ignore"):
        val = np.broadcast_to(np.asarray(ev.value(node)), tuple(sizes))
    for cid in foreign:
        i = axis[cid]
        base = np.take(val, [0], axis=i)
        diff = val != base
        if np.any(diff):
            pos = np.unravel_index(int(np.flatnonzero(diff)[0]), tuple(sizes))
            other = list(pos)
            other[i] = 0
            sa = {comps[c].name: comps[c].value_of(pos[axis[c]]) for c in reads}
            sb = {comps[c].name: comps[c].value_of(other[axis[c]]) for c in reads}
            va, vb = val[pos].item(), val[tuple(other)].item()
            return cid, sa, va, sb, vb
    return None


# ---------------------------------------------------------------- the low-level IR


def substitute(node: Optional[ir.Node], mapping: dict, memo: Optional[dict] = None) -> Optional[ir.Node]:
    """Rebuild ``node`` with each ``Comp(cid)`` replaced by ``mapping[cid]`` (a node)."""
    if node is None:
        return None
    memo = {} if memo is None else memo
    key = id(node)
    got = memo.get(key)
    if got is not None:
        return got[1]
    t = type(node)
    if t is ir.Comp:
        out = mapping[node.cid]
    elif t is ir.Lit or t is ir.ActionIs or t is ir.FamilyVar:
        out = node
    elif t is ir.Lookup:
        out = ir.Lookup(node.table, tuple(substitute(a, mapping, memo) for a in node.args), node.ty, node.span)
    elif t is ir.Select:
        out = ir.Select(tuple(substitute(o, mapping, memo) for o in node.options), node.positions,
                        substitute(node.index, mapping, memo), node.ty, node.span)
    elif t is ir.Un:
        out = ir.Un(node.op, substitute(node.operand, mapping, memo), node.ty, node.span)
    elif t is ir.Bin:
        out = ir.Bin(node.op, substitute(node.left, mapping, memo), substitute(node.right, mapping, memo), node.ty, node.span)
    elif t is ir.Cmp:
        out = ir.Cmp(node.op, substitute(node.left, mapping, memo), substitute(node.right, mapping, memo), node.ty, node.span)
    elif t is ir.And:
        out = ir.And(tuple(substitute(i, mapping, memo) for i in node.items), node.ty, node.span)
    elif t is ir.Or:
        out = ir.Or(tuple(substitute(i, mapping, memo) for i in node.items), node.ty, node.span)
    elif t is ir.If:
        out = ir.If(substitute(node.test, mapping, memo), substitute(node.then, mapping, memo),
                    substitute(node.orelse, mapping, memo), node.ty, node.span)
    elif t is ir.Fn:
        out = ir.Fn(node.name, tuple(substitute(a, mapping, memo) for a in node.args), node.ty, node.span)
    elif t in (ir.Sum, ir.Product, ir.Cases):
        out = _rebuild(node, [substitute(c, mapping, memo) for c in node.children()])
    elif t is ir.InRange:
        out = ir.InRange(substitute(node.item, mapping, memo), node.lo, node.hi, node.ty, node.span)
    elif t is ir.InValues:
        out = ir.InValues(tuple(substitute(i, mapping, memo) for i in node.items), node.members, node.ty, node.span)
    else:  # pragma: no cover
        raise TypeError(node)
    memo[key] = (node, out)
    return out


def _remap_actions(acts: Optional[frozenset], amap: dict) -> Optional[frozenset]:
    if acts is None:
        return None
    return frozenset(amap[a] for a in acts if a in amap)


def _remap_action_tests(node, amap, memo=None):
    """Renumber ``action == NAME`` tests for the low level's action numbering."""
    if node is None:
        return None
    memo = {} if memo is None else memo
    if id(node) in memo:
        return memo[id(node)][1]
    if isinstance(node, ir.ActionIs):
        out = ir.ActionIs(_remap_actions(node.actions, amap), node.ty, node.span)
    elif not node.children():
        out = node
    else:
        kids = [_remap_action_tests(c, amap, memo) for c in node.children()]
        out = _rebuild(node, kids)
    memo[id(node)] = (node, out)
    return out


def _rebuild(node, kids):
    t = type(node)
    if t is ir.Lookup:
        return ir.Lookup(node.table, tuple(kids), node.ty, node.span)
    if t is ir.Select:
        return ir.Select(tuple(kids[:-1]), node.positions, kids[-1], node.ty, node.span)
    if t is ir.Un:
        return ir.Un(node.op, kids[0], node.ty, node.span)
    if t is ir.Bin:
        return ir.Bin(node.op, kids[0], kids[1], node.ty, node.span)
    if t is ir.Cmp:
        return ir.Cmp(node.op, kids[0], kids[1], node.ty, node.span)
    if t is ir.And:
        return ir.And(tuple(kids), node.ty, node.span)
    if t is ir.Or:
        return ir.Or(tuple(kids), node.ty, node.span)
    if t is ir.If:
        return ir.If(kids[0], kids[1], kids[2], node.ty, node.span)
    if t is ir.Fn:
        return ir.Fn(node.name, tuple(kids), node.ty, node.span)
    if t is ir.InRange:
        return ir.InRange(kids[0], node.lo, node.hi, node.ty, node.span)
    if t is ir.InValues:
        return ir.InValues(tuple(kids), node.members, node.ty, node.span)
    if t is ir.Sum or t is ir.Product:
        return t(tuple(kids), node.ops, node.ty, node.span, node.step_spans)
    if t is ir.Cases:
        n = len(node.tests)
        return ir.Cases(tuple(kids[:n]), tuple(kids[n:2 * n]), kids[2 * n], node.ty, node.span)
    raise TypeError(node)  # pragma: no cover


@dataclass
class LowLevelIR:
    """A low-level model's IR and how its numbering maps to the flat model's."""

    ir: ir.ModelIR
    target: Optional[int]  # index into Decomposition.targets; None = finish
    components: list[int]  # flat cid of each low-level component (low-level cid = position)
    actions: list[int]  # flat aid of each low-level action
    goal: Optional[ir.Node]  # the goal in low-level numbering (None for finish)
    flat_terminal: Optional[ir.Node]  # the flat terminal condition in low-level numbering


def low_level_ir(dec: Decomposition, k: Optional[int], until_goal: bool = True) -> LowLevelIR:
    """The IR of low level ``k`` (``None``: finish), built from the flat IR's own expressions.

    With ``until_goal=False`` the low level does not end at its goal: it runs
    on until the flat model ends, so its value at the goal is what the target's
    own rewards and the obstacle terms still give afterwards (at least the
    finish option's value there) — a continuation instead of 0.
    """
    m = dec.ir
    comps = dec.low_level_components(k)
    acts = dec.low_level_actions(k)
    cmap = {cid: i for i, cid in enumerate(comps)}
    amap = {aid: i for i, aid in enumerate(acts)}
    mapping = {}
    for c in m.components:
        if c.cid in cmap:
            mapping[c.cid] = ir.Comp(cmap[c.cid], c.ty)
        else:
            # Foreign components provably do not matter (check_low_level); any value will do.
            mapping[c.cid] = ir.Lit(c.ir_value_of(0), c.ty)
    memo: dict = {}

    def sub(node):
        return _remap_action_tests(substitute(node, mapping, memo), amap)

    new_comps = [replace(m.components[cid], cid=i) for i, cid in enumerate(comps)]
    new_actions = []
    for i, aid in enumerate(acts):
        a = m.actions[aid]
        outcomes = [ir.OutcomeIR(sub(o.prob), {cmap[c]: sub(v) for c, v in o.updates.items() if c in cmap}, o.span,
                                 o.family) for o in a.outcomes]
        new_actions.append(replace(a, aid=i, guard=sub(a.guard), outcomes=outcomes))
    names = set(dec.low_level_rewards(k))
    rewards = [replace(r, value=sub(r.value), actions=_remap_actions(r.actions, amap)) for r in m.rewards if r.name in names]
    flat_terminal = sub(m.terminal)
    goal = sub(dec.targets[k].goal) if k is not None else None
    if goal is None or not until_goal:
        terminal = flat_terminal
    elif flat_terminal is None:
        terminal = goal
    else:
        terminal = ir.Or((flat_terminal, goal))
    label = FINISH if k is None else dec.targets[k].label
    spans = dict(m.spans)
    lir = ir.ModelIR(
        name=f"{m.name}.low[{label}]", path=m.path, text=m.text, discount=m.discount, params=dict(m.params),
        sets=m.sets, tables=m.tables, components=new_comps, actions=new_actions, rewards=rewards,
        terminal=terminal, init_predicate=None, goals={}, goal_set=None, heuristic=None,
        families={}, spans=spans,
    )
    return LowLevelIR(lir, k, comps, acts, goal, flat_terminal)
