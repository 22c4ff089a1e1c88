"""``mdpdsl fmt``: print a model's AST back as canonical ``.mdp`` text.

Comments are kept: a comment on a line of its own goes before the
declaration that follows it, a comment at the end of a line goes after the
declaration that line belongs to.  The output parses to the same AST.
"""

from __future__ import annotations

import re

from . import ast

__all__ = ["format_model", "format_expr", "find_comments"]

#: Lines longer than this are broken where the language allows it (between updates, before 'when'/'on').
WIDTH = 110

# Precedence levels, lowest first.
_LOWEST, _OR, _AND, _NOT, _CMP, _SUM, _PROD, _NEG, _POW, _ATOM = range(10)
_BINARY_PREC = {"or": _OR, "and": _AND, "+": _SUM, "-": _SUM, "*": _PROD, "/": _PROD, "//": _PROD, "%": _PROD}


def find_comments(text: str) -> list[tuple[int, bool, str]]:
    """``(line, own_line, text)`` for each comment (outside string literals)."""
    out = []
    for no, line in enumerate(text.splitlines(), start=1):
        in_str = False
        i = 0
        while i < len(line):
            ch = line[i]
            if ch == '"':
                in_str = not in_str
            elif not in_str and (ch == "#" or line.startswith("//", i)):
                out.append((no, line[:i].strip() == "", line[i:].rstrip()))
                break
            i += 1
    return out


def format_expr(e, prec: int = _LOWEST) -> str:
    """Render an expression, adding parentheses only where precedence needs them."""
    t = type(e)
    if t is ast.IntLit:
        return str(e.value)
    if t is ast.RealLit:
        return e.text
    if t is ast.BoolLit:
        return "true" if e.value else "false"
    if t is ast.Name:
        return e.ident
    if t is ast.ActionVar:
        return "action"
    if t is ast.Call:
        return f"{e.fn}({', '.join(format_expr(a) for a in e.args)})"
    if t is ast.Index:
        return f"{e.name}[{', '.join(format_expr(a) for a in e.args)}]"
    if t is ast.Tuple:
        return "(" + ", ".join(format_expr(i) for i in e.items) + ")"
    if t is ast.Unary:
        if e.op == "not":
            s, own = "not " + format_expr(e.operand, _NOT), _NOT
        else:
            s, own = "-" + format_expr(e.operand, _NEG), _NEG
        return _wrap(s, own, prec)
    if t is ast.Binary:
        if e.op == "^":
            s = format_expr(e.left, _ATOM) + "^" + format_expr(e.right, _NEG)
            return _wrap(s, _POW, prec)
        own = _BINARY_PREC[e.op]
        op = "div" if e.op == "//" else e.op
        s = f"{format_expr(e.left, own)} {op} {format_expr(e.right, own + 1)}"
        return _wrap(s, own, prec)
    if t is ast.Compare:
        s = f"{format_expr(e.left, _SUM)} {e.op} {format_expr(e.right, _SUM)}"
        return _wrap(s, _CMP, prec)
    if t is ast.Member:
        s = f"{format_expr(e.item, _SUM)} in {format_set(e.container)}"
        return _wrap(s, _CMP, prec)
    if t is ast.Cond:
        s = f"if {format_expr(e.test)} then {format_expr(e.then)} else {format_expr(e.orelse)}"
        return _wrap(s, _LOWEST, prec)
    if t is ast.Aggregate:
        s = f"{e.kind} {e.var} in {format_set(e.domain)}: {format_expr(e.body)}"
        return _wrap(s, _LOWEST, prec)
    raise TypeError(e)  # pragma: no cover


def _wrap(s: str, own: int, ctx: int) -> str:
    return f"({s})" if own < ctx else s


def format_set(s) -> str:
    if isinstance(s, ast.SetNamed):
        return format_expr(s.expr, _SUM)
    if isinstance(s, ast.SetRange):
        return f"{format_expr(s.lo, _SUM)}..{format_expr(s.hi, _SUM)}"
    return "{" + ", ".join(format_expr(i) for i in s.items) + "}"


def _binder(b) -> str:
    return f"[{b.var} in {format_set(b.domain)}]" if b is not None else ""


def _update(u) -> str:
    if isinstance(u, ast.Skip):
        return "skip"
    if isinstance(u, ast.ForUpdate):
        return f"(for {u.var} in {format_set(u.domain)}: {', '.join(_update(v) for v in u.updates)})"
    target = u.target + (f"[{', '.join(format_expr(a) for a in u.target_args)}]" if u.target_args else "")
    return f"{target}' = {format_expr(u.value)}"


def _updates(us) -> str:
    return ", ".join(_update(u) for u in us)


def _head_and_updates(head: str, us) -> str:
    """``head : u1, u2`` on one line, or, when that is longer than :data:`WIDTH`, one update per line."""
    one = f"{head} : {_updates(us)}"
    if len(one) <= WIDTH or len(us) < 2:
        return one
    return f"{head} :\n    " + ",\n    ".join(_update(u) for u in us)


def _key(k) -> str:
    if isinstance(k, tuple):
        return "(" + ", ".join(_key(x) for x in k) + ")"
    return str(k)


def _array(a) -> str:
    return "[" + ", ".join(_array(x) if isinstance(x, ast.ArrayLit) else format_expr(x) for x in a.items) + "]"


def format_item(item, multiline: bool = False) -> str:
    """The canonical text of one declaration (``multiline``: a multi-outcome action one outcome per line)."""
    t = type(item)
    if t is ast.Discount:
        return f"discount {format_expr(item.expr)}"
    if t is ast.Param:
        return f"param {item.name} = {format_expr(item.expr)}"
    if t is ast.SetDecl:
        return f"set {item.name} = {format_set(item.value)}"
    if t is ast.ConstDecl:
        doms = ""
        if item.domains:
            doms = "[" + ", ".join((f"{v} in " if v else "") + format_set(d) for v, d in item.domains) + "]"
        v = item.value
        if isinstance(v, ast.Mapping):
            body = "{" + ", ".join(f"{_key(e.key)}: {format_expr(e.value)}" for e in v.entries) + "}"
        elif isinstance(v, ast.ArrayLit):
            body = _array(v)
        elif isinstance(v, ast.Load):
            body = f'load "{v.path}"' + (f" column {v.column}" if v.column else "") + (f" rows {format_set(v.rows)}" if v.rows is not None else "")
        else:
            body = format_expr(v)
        return f"const {item.name}{doms} = {body}"
    if t is ast.Formula:
        params = f"({', '.join(item.params)})" if item.params else ""
        return f"formula {item.name}{params} = {format_expr(item.body)}"
    if t is ast.StateDecl:
        dom = "bool" if isinstance(item.domain, ast.BoolDomain) else format_set(item.domain)
        s = f"state {item.name}{_binder(item.binder)} : {dom}"
        for tag, _span in item.tags:
            s += f" {tag}"
        if item.clock is not None:
            s += " clock"
        if item.init is not None:
            s += f" init {format_set(item.init)}"
        return s
    if t is ast.InitDecl:
        return f"init when {format_expr(item.expr)}"
    if t is ast.ActionDecl:
        head = f"action {item.name}{_binder(item.binder)}"
        if item.guard is not None:
            head += f" when {format_expr(item.guard)}"
        outs = []
        for o in item.outcomes:
            outs.append((f"{format_expr(o.prob)} : " if o.prob is not None else "") + _updates(o.updates))
        if len(outs) == 1:
            if item.outcomes[0].prob is None:
                return _head_and_updates(head, item.outcomes[0].updates)
            return f"{head} : {outs[0]}"
        one = f"{head} : " + " | ".join(outs)
        if len(one) <= WIDTH and not multiline:
            return one
        return head + " :\n      " + "\n    | ".join(outs)
    if t is ast.TerminalDecl:
        return f"terminal when {format_expr(item.expr)}"
    if t is ast.RewardDecl:
        parts = ["reward " + (f"{item.tag} " if item.tag else "") + item.name + _binder(item.binder) + " : "
                 + format_expr(item.value)]
        if item.guard is not None:
            parts.append(f"when {format_expr(item.guard)}")
        if item.on:
            refs = [r.name + (f"[{', '.join(format_expr(a) for a in r.args)}]" if r.args else "") for r in item.on]
            parts.append("on " + ", ".join(refs))
        one = " ".join(parts)
        return one if len(one) <= WIDTH else "\n    ".join(parts)
    if t is ast.GoalDecl:
        return f"goal{_binder(item.binder)} : {format_expr(item.expr)}"
    if t is ast.HeuristicDiscount:
        return f"heuristic discount {item.mode}"
    if t is ast.HeuristicReward:
        return f"heuristic reward : {format_expr(item.expr)}"
    if t is ast.HeuristicLeg:
        return _head_and_updates(f"heuristic leg{_binder(item.binder)}", item.updates)
    if t is ast.HeuristicFinish:
        return _head_and_updates("heuristic finish", item.updates)
    if t is ast.HeuristicArrive:
        return f"heuristic arrive{_binder(item.binder)} : {format_expr(item.expr)}"
    raise TypeError(item)  # pragma: no cover


_GROUPS = {
    ast.Discount: 0, ast.Param: 1, ast.SetDecl: 2, ast.ConstDecl: 2, ast.Formula: 3, ast.StateDecl: 4,
    ast.InitDecl: 4, ast.ActionDecl: 5, ast.RewardDecl: 6, ast.TerminalDecl: 7, ast.GoalDecl: 8,
    ast.HeuristicDiscount: 9, ast.HeuristicReward: 9, ast.HeuristicLeg: 9, ast.HeuristicFinish: 9, ast.HeuristicArrive: 9,
}


def _place_inner_comments(item, body: str, inner: list, lines: list) -> str:
    """Put the comments found inside ``item``'s source lines into its formatted ``body``.

    A multi-outcome action keeps each comment with its outcome (own-line
    comments go on a line of their own before the outcome that follows them,
    end-of-line comments at the end of the outcome's line).  Any other item is
    printed on one line: its own-line comments go before it (appended to
    ``lines``), its end-of-line comments at its end.
    """
    body_lines = body.split("\n")
    outcome_lines = None
    if isinstance(item, ast.ActionDecl) and len(body_lines) == len(item.outcomes) + 1:
        outcome_lines = [o.span.line for o in item.outcomes]
    before: dict[int, list[str]] = {}
    after: dict[int, list[str]] = {}
    for line, own, text in inner:
        if outcome_lines is None:
            target = len(body_lines) - 1
            if own:
                lines.append(text)
                continue
        else:
            # body line 0 is the head, body line j + 1 is outcome j
            started = [j for j, first in enumerate(outcome_lines) if first <= line]
            target = started[-1] + 1 if started else 0
            if own:
                later = [j for j, first in enumerate(outcome_lines) if first > line]
                if later:
                    before.setdefault(later[0] + 1, []).append("    " + text)
                    continue
        after.setdefault(target, []).append(text)
    out = []
    for i, text in enumerate(body_lines):
        out.extend(before.get(i, []))
        out.append(text + "".join("  " + c for c in after.get(i, [])))
    return "\n".join(out)


def format_model(model: ast.Model) -> str:
    """Canonical text of a parsed model (declaration order is kept)."""
    comments = find_comments(model.text)
    lines: list[str] = []
    header_line = model.name_span.line
    ci = 0
    # Comments before the header.
    while ci < len(comments) and comments[ci][0] < header_line:
        lines.append(comments[ci][2])
        ci += 1
    head = f"mdp {model.name}"
    if ci < len(comments) and comments[ci][0] == header_line and not comments[ci][1]:
        head += "  " + comments[ci][2]
        ci += 1
    lines.append(head)
    prev_group = None
    prev_end = header_line
    for item in model.items:
        start, end = item.span.line, item.span.end_line
        group = _GROUPS.get(type(item))
        leading = []
        while ci < len(comments) and comments[ci][0] < start:
            leading.append(comments[ci])
            ci += 1
        blank_before = group != prev_group or (leading and leading[0][0] > prev_end + 1)
        if blank_before or (start > prev_end + 1 and not leading):
            lines.append("")
        for _line, _own, text in leading:
            lines.append(text)
        inner = []
        while ci < len(comments) and comments[ci][0] <= end:
            inner.append(comments[ci])
            ci += 1
        # Comments inside a multi-outcome action stay with their outcomes, one per line.
        body = format_item(item, multiline=bool(inner))
        if inner:
            body = _place_inner_comments(item, body, inner, lines)
        lines.append(body)
        prev_group, prev_end = group, end
    while ci < len(comments):
        lines.append(comments[ci][2])
        ci += 1
    text = "\n".join(lines).strip("\n") + "\n"
    return _align_trailing_comments(re.sub(r"\n{3,}", "\n\n", text))


def _align_trailing_comments(text: str) -> str:
    """Line up the end-of-line comments of a block of one-line declarations (one column per block).

    A block is a run of consecutive unindented, non-blank lines that are not
    comments themselves; its commented lines get their comments two spaces
    after the longest of their code.
    """
    lines = text.split("\n")
    code_of = {}
    for no, own, comment in find_comments(text):
        if not own:
            line = lines[no - 1]
            code_of[no - 1] = (line[: len(line) - len(comment)].rstrip(), comment)
    i = 0
    while i < len(lines):
        j = i
        while j < len(lines) and lines[j] and not lines[j][0].isspace() and not lines[j].lstrip().startswith(("//", "#")):
            j += 1
        commented = [k for k in range(i, j) if k in code_of]
        if len(commented) >= 2:
            col = max(len(code_of[k][0]) for k in commented) + 2
            for k in commented:
                code, comment = code_of[k]
                lines[k] = code.ljust(col) + comment
        i = max(j, i + 1)
    return "\n".join(lines)
