"""State: ``state`` declarations (scalar components and families), their initial values, the clock claim."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import ast, ir
from ..errors import suggest
from ..ir import BOOL, INT, Ty
from ..values import format_value
from .context import EMPTY_SCOPE, Job, Scope

TAGS = ("telemetry", "tracking")


@dataclass(frozen=True)
class Domain:
    """A component's domain: ``kind`` is ``"bool"``, ``"enum"`` or ``"range"``; values are ``lo .. lo+size-1`` as digits."""

    kind: str
    lo: int
    size: int
    ty: Ty
    enum_set: Optional[str] = None
    labels: Optional[list] = None


class StateBuilder(Job):
    """Resolves ``state`` declarations into :class:`~mdpdsl.ir.Component` objects."""

    def state_decl(self, item: ast.StateDecl) -> None:
        ctx = self.ctx
        tag = self.tag(item)
        if item.binder is not None:
            self.family(item, tag)
            return
        c = self.make_component(item, item.name, (), (), None, tag, EMPTY_SCOPE)
        if c is None:
            ctx.names.broken.add(item.name)
        if c is not None and ctx.names.declare(item.name, "state", c.cid, item.name_span):
            ctx.families[item.name] = [c.cid]
            ctx.family_sets[item.name] = None

    def tag(self, item: ast.StateDecl) -> Optional[str]:
        """The component's tag (``telemetry``/``tracking``), reporting unknown and repeated ones."""
        tag = None
        for name, span in item.tags:
            if name not in TAGS:
                self.ctx.error("E205", f"unknown tag '{name}' on state '{item.name}'", span,
                               hint=suggest(name, TAGS) or "state tags are 'telemetry' and 'tracking'")
            elif tag is not None:
                self.ctx.error("E205", f"state '{item.name}' has two tags", span, hint="a component is either telemetry or tracking")
            else:
                tag = name
        return tag

    def family(self, item: ast.StateDecl, tag: Optional[str]) -> None:
        """``state v[t in S] : ...``: one component per element of ``S``."""
        ctx = self.ctx
        bound = self.exprs.binder_elements(item.binder, EMPTY_SCOPE)
        if bound is None:
            ctx.names.broken.add(item.name)
            return
        if item.clock is not None:
            ctx.error("E206", "a state family cannot be the clock", item.clock)
        index_set = bound.domain.name or None
        cids = []
        for label, lit in bound.elements:
            scope = Scope({item.binder.var: lit})
            c = self.make_component(item, f"{item.name}[{label}]", (label,), (lit.value,), index_set, tag, scope)
            if c is not None:
                cids.append(c.cid)
        if len(cids) != len(bound.elements):  # a member failed (reported): the family is unusable
            ctx.names.broken.add(item.name)
            return
        index_ty = bound.elements[-1][1].ty if bound.elements else INT
        if ctx.names.declare(item.name, "family", (cids, bound.domain, index_ty), item.name_span):
            ctx.families[item.name] = cids
            ctx.family_sets[item.name] = index_set

    def make_component(self, item: ast.StateDecl, name, index, index_value, index_set, tag, scope) -> Optional[ir.Component]:
        dom = self.domain(item, name, scope)
        if dom is None:
            return None
        if item.clock is not None and dom.kind != "range":
            self.ctx.error("E206", f"the clock '{name}' must have an integer range domain", item.clock)
        comp = ir.Component(
            cid=len(self.ctx.components), name=name, family=item.name, index=index, index_value=index_value,
            index_set=index_set, kind=dom.kind, lo=dom.lo, size=dom.size, enum_set=dom.enum_set, labels=dom.labels,
            tag=tag, is_clock=item.clock is not None, init=None, span=item.name_span, ty=dom.ty,
        )
        if item.init is not None:
            comp.init = self.init_digits(comp, item.init, scope)
        self.ctx.components.append(comp)
        return comp

    def domain(self, item: ast.StateDecl, name: str, scope: Scope) -> Optional[Domain]:
        """The domain of component ``name``: ``bool``, an inline ``{a, b}`` of new names, or a set expression."""
        dom = item.domain
        if isinstance(dom, ast.BoolDomain):
            return Domain("bool", 0, 2, BOOL)
        if self.is_inline_enumeration(item, dom):
            return self.inline_enumeration(item, dom)
        if self.reuses_elements(item, dom):
            return None
        fs = self.exprs.set_expr(dom, scope, what=f"the domain of '{name}'")
        if fs is None:
            return None
        if fs.kind == "enum":
            return Domain("enum", 0, fs.size, ir.enum_ty(fs.name), fs.name, list(fs.elements))
        if fs.kind == "range":
            return Domain("range", fs.lo, fs.size, INT)
        self.ctx.error("E411", f"the domain of '{name}' must be bool, lo..hi, or a set of names", dom.span)
        return None

    def is_inline_enumeration(self, item: ast.StateDecl, dom) -> bool:
        if not (isinstance(dom, ast.SetLiteral) and dom.items and all(isinstance(e, ast.Name) for e in dom.items)):
            return False
        sets, entries = self.ctx.sets, self.ctx.names.entries
        return (all(e.ident not in entries for e in dom.items)
                # the next member of a family with an inline enumeration: its set exists already
                or (item.name in sets and [e.ident for e in dom.items] == sets[item.name].elements))

    def inline_enumeration(self, item: ast.StateDecl, dom: ast.SetLiteral) -> Domain:
        """``state mode : {idle, busy}``: a set named after the component, declared with the first member."""
        labels = [e.ident for e in dom.items]
        set_name = item.name
        if set_name not in self.ctx.sets:
            self.ctx.sets[set_name] = ir.FiniteSet(set_name, "enum", labels, span=dom.span)
            for i, e in enumerate(dom.items):
                self.ctx.names.declare(e.ident, "element", (set_name, i), e.span)
        return Domain("enum", 0, len(labels), ir.enum_ty(set_name), set_name, labels)

    def reuses_elements(self, item: ast.StateDecl, dom) -> bool:
        """Report (and say ``True``) an inline ``{...}`` domain made of another set's elements."""
        names = self.ctx.names
        taken = [e for e in getattr(dom, "items", None) or [] if isinstance(e, ast.Name) and names.kind(e.ident) == "element"]
        if not (isinstance(dom, ast.SetLiteral) and taken and len(taken) == len(dom.items)):
            return False
        owner = names.get(taken[0].ident)[1][0]
        if names.kind(owner) == "set":
            hint = f"use the set: 'state {item.name} : {owner}'"
        else:
            hint = (f"declare the set once, e.g. 'set modes = {self.ctx.snippet(dom.span)}', and write "
                    f"'state {owner} : modes' and 'state {item.name} : modes'")
        self.ctx.error("E201", f"'{taken[0].ident}' is already an element of '{owner}'; an inline {{...}} domain declares new elements",
                       taken[0].span, hint=hint)
        return True

    def init_digits(self, comp: ir.Component, init, scope: Scope) -> Optional[np.ndarray]:
        """The digits ``init`` allows for ``comp``, sorted; ``None`` (reported) if it does not fit the domain."""
        fs = self.exprs.set_expr(init, scope, what=f"the init of '{comp.name}'", allow_single=True)
        if fs is None:
            return None
        if fs.kind == "enum":
            if comp.kind != "enum" or comp.enum_set != fs.name:
                self.ctx.error("E300", f"init of '{comp.name}' is the set '{fs.name}', but its domain is {comp.domain_text()}", init.span)
                return None
            return np.arange(fs.size, dtype=np.int64)
        digits = []
        for v in fs.elements:
            d = self.init_digit(comp, fs, v, init.span)
            if d is None:
                return None
            digits.append(d)
        # sorted(set()) rather than np.unique, whose first call imports numpy.ma (start-up time)
        return np.array(sorted(set(digits)), dtype=np.int64)

    def init_digit(self, comp: ir.Component, fs: ir.FiniteSet, v, span) -> Optional[int]:
        error = self.ctx.error
        if comp.kind == "bool":
            if not isinstance(v, bool):
                error("E300", f"init value {format_value(v)} of '{comp.name}' is not a bool", span)
                return None
            return int(v)
        if comp.kind == "enum":
            ety = fs.elem_ty
            if fs.kind != "values" or ety is None or ety.kind != "enum" or ety.enum != comp.enum_set:
                error("E300", f"init value of '{comp.name}' must be an element of {comp.domain_text()}", span)
                return None
            return int(v)
        if isinstance(v, bool) or not float(v).is_integer():
            error("E300", f"init value {format_value(v)} of '{comp.name}' is not an integer", span)
            return None
        d = int(v) - comp.lo
        if not 0 <= d < comp.size:
            error("E400", f"init value {format_value(v)} of '{comp.name}' is outside its domain {comp.domain_text()}", span)
            return None
        return d

    def check_clock(self) -> None:
        """At most one component is the clock."""
        clocks = [c for c in self.ctx.components if c.is_clock]
        if len(clocks) > 1:
            self.ctx.error("E206", f"only one component can be the clock; '{clocks[0].name}' and '{clocks[1].name}' both are", clocks[1].span)
