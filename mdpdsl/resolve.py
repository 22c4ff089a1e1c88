"""Stage 2: AST -> checked :class:`mdpdsl.ir.ModelIR`.

Resolves names (with "did you mean" suggestions), applies parameter
overrides, evaluates sets, constant tables and data files, expands families,
``for`` updates and aggregates, inlines formulas, folds constants and checks
types.  Every problem found is collected, so a file's semantic errors are
reported together.
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path
from typing import Optional

import numpy as np

from . import ast
from . import ir
from .errors import Diagnostic, MdpdslError, Span, suggest
from .evaluate import Evaluator, eval_const
from .ir import BOOL, ERROR, INT, REAL, Ty
from .values import format_value as _fmt

__all__ = ["resolve", "parse_param_value"]

_BUILTINS = {"min", "max", "abs", "sqrt", "floor", "ceil", "round", "real"}
_TAGS = ("telemetry", "tracking")
_REWARD_TAGS = ("tgts", "obst")
_UNROLL_LIMIT = 2_000_000
_INT_MAX = 2**63 - 1
_RANGE_LIMIT = 10_000_000  # elements of one range (each is materialised)


class _Abort(Exception):
    """Stop resolving: the errors collected so far make going on pointless."""


def parse_param_value(text, ty: Ty):
    """Convert a command-line parameter value to a parameter's type; raises ValueError."""
    if isinstance(text, bool):
        if ty.kind == "bool":
            return text
        raise ValueError
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        if ty.kind == "int":
            if float(text).is_integer() and abs(int(text)) <= _INT_MAX:
                return int(text)
            raise ValueError
        if ty.kind == "real":
            return float(text)
        raise ValueError
    s = str(text).strip()
    if ty.kind == "bool":
        low = s.lower()
        if low in ("true", "1", "yes"):
            return True
        if low in ("false", "0", "no"):
            return False
        raise ValueError
    if ty.kind == "int":
        if re.fullmatch(r"[-+]?\d+", s) and abs(int(s)) <= _INT_MAX:
            return int(s)
        raise ValueError
    if ty.kind == "real":
        return float(s)
    raise ValueError


class _Scope:
    """Local names: binder variables and formula arguments (name -> IR node)."""

    def __init__(self, names: Optional[dict] = None, parent: Optional["_Scope"] = None):
        self.names = names or {}
        self.parent = parent

    def get(self, name):
        s = self
        while s is not None:
            if name in s.names:
                return s.names[name]
            s = s.parent
        return None

    def child(self, names: dict) -> "_Scope":
        return _Scope(names, self)


_EMPTY = _Scope()


class Resolver:
    def __init__(self, model: ast.Model, overrides: Optional[dict], base_dir: Path):
        self.m = model
        self.path = model.path
        self.base_dir = base_dir
        self.overrides = dict(overrides or {})
        self.diags: list[Diagnostic] = []
        # global value namespace: name -> (kind, payload)
        self.names: dict[str, tuple] = {}
        self.decl_spans: dict[str, Span] = {}
        self.later: dict[str, Span] = {}  # every declared name, for "declared later" hints
        self.broken: set[str] = set()  # declarations that failed (already reported): no follow-on errors
        self.params: dict[str, object] = {}
        self.param_types: dict[str, Ty] = {}
        self.sets: dict[str, ir.FiniteSet] = {}
        self.tables: dict[str, ir.Table] = {}
        self.components: list[ir.Component] = []
        self.families: dict[str, list[int]] = {}
        self.family_sets: dict[str, Optional[str]] = {}
        self.action_names: dict[str, list[int]] = {}
        self.actions: list[ir.ActionIR] = []
        self.formula_stack: list[str] = []
        self.unrolled = 0
        self.allow_action = False

    # ---------------------------------------------------------------- diagnostics
    def error(self, code, message, span=None, hint=None, notes=()):
        if span is not None and any(d.code == code and d.span == span for d in self.diags):
            return  # the same problem seen again (e.g. once per member of a family)
        self.diags.append(Diagnostic(code, message, span, self.path, hint=hint, notes=tuple(notes)))

    def bad(self, span=None) -> ir.Node:
        return ir.Lit(0, ERROR, span)

    def unknown(self, name: str, span: Span, kinds: Optional[tuple] = None):
        if name in self.broken:
            return
        if name in self.later:
            line = self.later[name].line
            self.error("E200", f"'{name}' is used before its declaration (line {line})", span,
                       hint=f"move the declaration of '{name}' above its first use")
            return
        pool = [n for n, (k, _) in self.names.items() if kinds is None or k in kinds]
        if kinds is None or "formula" in kinds:
            pool += list(_BUILTINS)
        self.error("E200", f"unknown name '{name}'", span, hint=suggest(name, pool))

    # ---------------------------------------------------------------- entry point
    def run(self) -> ir.ModelIR:
        m = self.m
        self.prescan()
        discount = None
        discount_span = None
        staged = []
        try:
            for item in m.items:
                if isinstance(item, ast.Param):
                    self.param(item)
                elif isinstance(item, ast.SetDecl):
                    self.set_decl(item)
                elif isinstance(item, ast.ConstDecl):
                    self.const_decl(item)
                elif isinstance(item, ast.Formula):
                    pass  # registered in prescan, expanded at each use
                else:
                    staged.append(item)
            self.check_unknown_overrides()
            for item in staged:
                if isinstance(item, ast.StateDecl):
                    self.state_decl(item)
            self.check_clock()
            # Actions are registered before anything can refer to them (rewards' "on").
            for item in staged:
                if isinstance(item, ast.ActionDecl):
                    self.register_action(item)
            terminal, init_pred, rewards = None, None, []
            goals, goal_set, goal_span = {}, None, None
            heur = None
            spans = {}
            for item in staged:
                if isinstance(item, ast.Discount):
                    if discount_span is not None:
                        self.error("E201", "the discount is declared twice", item.span,
                                   notes=[f"first declared on line {discount_span.line}"])
                        continue
                    discount, discount_span = self.discount(item), item.span
                elif isinstance(item, ast.ActionDecl):
                    self.action_decl(item)
                elif isinstance(item, ast.TerminalDecl):
                    e = self.bool_expr(item.expr, _EMPTY, "a terminal condition")
                    terminal = e if terminal is None else self.fold(ir.Or((terminal, e), span=item.span))
                    spans.setdefault("terminal", item.span)
                elif isinstance(item, ast.InitDecl):
                    e = self.bool_expr(item.expr, _EMPTY, "an init condition")
                    init_pred = e if init_pred is None else self.fold(ir.And((init_pred, e), span=item.span))
                    spans.setdefault("init", item.span)
                elif isinstance(item, ast.RewardDecl):
                    rewards.extend(self.reward_decl(item))
                elif isinstance(item, ast.GoalDecl):
                    if goal_span is not None:
                        self.error("E201", "goals are declared twice", item.span,
                                   notes=[f"first declared on line {goal_span.line}"])
                        continue
                    goal_span = item.span
                    goal_set, goals = self.goal_decl(item)
                elif isinstance(item, (ast.HeuristicDiscount, ast.HeuristicReward, ast.HeuristicLeg,
                                       ast.HeuristicFinish, ast.HeuristicArrive)):
                    heur = heur or ir.HeuristicIR()
                    self.heuristic(item, heur)
            if discount_span is None:
                self.error("E409", "the model declares no discount", m.name_span,
                           hint="add a line such as 'discount 0.95' (0 < discount <= 1)")
            if not self.components and not self.diags:
                self.error("E206", "the model has no state components", m.name_span,
                           hint="declare at least one, e.g. 'state x : 1..10 telemetry'")
            if not self.actions and not self.diags:
                self.error("E206", "the model has no actions", m.name_span,
                           hint="declare at least one, e.g. 'action stay : skip'")
        except _Abort:
            pass
        if any(d.severity == "error" for d in self.diags):
            raise MdpdslError(self.diags, {self.path: m.text})
        if goal_span is not None:
            spans["goal"] = goal_span
        spans["discount"] = discount_span
        spans["model"] = m.name_span
        return ir.ModelIR(
            name=m.name,
            path=self.path,
            text=m.text,
            discount=float(discount),
            params=dict(self.params),
            sets=dict(self.sets),
            tables=dict(self.tables),
            components=self.components,
            actions=self.actions,
            rewards=rewards,
            terminal=terminal,
            init_predicate=init_pred,
            goals=goals,
            goal_set=goal_set,
            heuristic=heur,
            families=dict(self.families),
            spans=spans,
        )

    # ---------------------------------------------------------------- declarations
    def prescan(self):
        for item in self.m.items:
            name = getattr(item, "name", None)
            nspan = getattr(item, "name_span", None)
            if name is None or isinstance(item, (ast.ActionDecl, ast.RewardDecl)):
                continue
            if name in self.later:
                self.error("E201", f"'{name}' is declared twice", nspan,
                           notes=[f"first declared on line {self.later[name].line}"])
            else:
                self.later[name] = nspan
            if isinstance(item, ast.SetDecl) and isinstance(item.value, ast.SetLiteral):
                for el in item.value.items:
                    if isinstance(el, ast.Name) and el.ident not in self.later:
                        self.later[el.ident] = el.span
        for item in self.m.items:
            if isinstance(item, ast.Formula):
                self.declare(item.name, "formula", item, item.name_span)

    def declare(self, name: str, kind: str, payload, span: Span) -> bool:
        if name in self.names:
            # Clashes between named declarations were reported by prescan; a set
            # element clashing with anything is only visible here.
            if kind == "element" or self.names[name][0] == "element":
                first = self.decl_spans.get(name)
                self.error("E201", f"'{name}' is declared twice", span,
                           notes=[f"first declared on line {first.line}"] if first else (),
                           hint="set elements share one namespace with parameters, constants and state")
            return False
        self.names[name] = (kind, payload)
        self.decl_spans[name] = span
        self.later.pop(name, None)
        return True

    def param(self, item: ast.Param):
        node = self.const_expr(item.expr, _EMPTY, f"parameter '{item.name}'")
        if node.ty is ERROR:
            self.declare(item.name, "param", (0, ERROR), item.name_span)
            return
        if node.ty.kind not in ("int", "real", "bool"):
            self.error("E300", f"parameter '{item.name}' must be an int, real or bool, not {node.ty}", item.expr.span)
            self.broken.add(item.name)
            return
        value, ty = node.value, node.ty
        if item.name in self.overrides:
            raw = self.overrides.pop(item.name)
            try:
                value = parse_param_value(raw, ty)
            except (ValueError, OverflowError):
                self.error("E501", f"-p {item.name}={raw}: '{raw}' is not a valid {ty.kind} value for parameter '{item.name}'",
                           item.name_span, hint=f"the default is {_fmt(node.value)} ({ty.kind})")
                value = node.value
        self.params[item.name] = value
        self.param_types[item.name] = ty
        self.declare(item.name, "param", (value, ty), item.name_span)

    def check_unknown_overrides(self):
        for name, raw in self.overrides.items():
            known = list(self.params)
            hint = suggest(name, known)
            notes = [f"parameters of this model: {', '.join(known)}" if known else "this model declares no parameters"]
            self.error("E500", f"unknown parameter '{name}' (-p {name}={raw})", self.m.name_span, hint=hint, notes=notes)
        self.overrides.clear()

    def set_decl(self, item: ast.SetDecl):
        value = item.value
        if isinstance(value, ast.SetLiteral) and all(isinstance(e, ast.Name) and self.names.get(e.ident, ("",))[0] not in ("param", "element", "table", "scalar") for e in value.items):
            labels = [e.ident for e in value.items]
            dup = {l for l in labels if labels.count(l) > 1}
            for d in sorted(dup):
                self.error("E201", f"element '{d}' appears twice in set '{item.name}'", value.span)
            fs = ir.FiniteSet(item.name, "enum", list(dict.fromkeys(labels)), span=item.span)
            if not self.declare(item.name, "set", fs, item.name_span):
                return
            self.sets[item.name] = fs
            for i, e in enumerate(value.items):
                if e.ident in dup and labels.index(e.ident) != i:
                    continue
                self.declare(e.ident, "element", (item.name, labels.index(e.ident)), e.span)
            return
        fs = self.set_expr(value, _EMPTY, what=f"set '{item.name}'")
        if fs is None:
            self.broken.add(item.name)
            return
        elem_ty = getattr(fs, "elem_ty", None)
        fs = ir.FiniteSet(item.name, fs.kind, fs.elements, fs.lo, span=item.span)
        if elem_ty is not None:
            fs.elem_ty = elem_ty  # type: ignore[attr-defined]
        if self.declare(item.name, "set", fs, item.name_span):
            self.sets[item.name] = fs

    def discount(self, item: ast.Discount):
        node = self.const_expr(item.expr, _EMPTY, "the discount")
        if node.ty is ERROR:
            return 1.0
        if not node.ty.numeric:
            self.error("E409", f"the discount must be a number, not {node.ty}", item.expr.span)
            return 1.0
        g = float(node.value)
        if not (0.0 < g <= 1.0) or math.isnan(g):
            self.error("E409", f"discount {_fmt(node.value)} is outside (0, 1]", item.expr.span,
                       hint="use a discount factor 0 < γ <= 1, e.g. 0.95")
        return g

    # ---------------------------------------------------------------- constants and tables
    def const_decl(self, item: ast.ConstDecl):
        if not item.domains:
            if isinstance(item.value, (ast.Mapping, ast.ArrayLit, ast.Load)):
                self.error("E503", f"constant '{item.name}' has a table value but no index domain", item.span,
                           hint=f"declare its index sets, e.g. const {item.name}[targets] = ...")
                self.broken.add(item.name)
                return
            node = self.const_expr(item.value, _EMPTY, f"constant '{item.name}'")
            if node.ty is ERROR:
                self.declare(item.name, "scalar", (0, ERROR), item.name_span)
                return
            self.declare(item.name, "scalar", (node.value, node.ty), item.name_span)
            return
        domains, binders = [], []
        for var, dom in item.domains:
            fs = self.set_expr(dom, _EMPTY, what=f"an index domain of '{item.name}'")
            if fs is None:
                self.broken.add(item.name)
                return
            if fs.kind == "values":
                self.error("E204", "table index domains must be named sets or integer ranges", dom.span)
                self.broken.add(item.name)
                return
            domains.append(fs)
            binders.append(var)
        shape = tuple(d.size for d in domains)
        value = item.value
        array, ty = None, None
        if isinstance(value, ast.Mapping):
            array, ty = self.table_from_mapping(item, domains, value)
        elif isinstance(value, ast.ArrayLit):
            array, ty = self.table_from_array(item, shape, value)
        elif isinstance(value, ast.Load):
            array, ty = self.table_from_file(item, shape, value)
        else:
            array, ty = self.table_from_expr(item, domains, binders, value)
        if array is None:
            self.declare(item.name, "table", None, item.name_span)
            return
        table = ir.Table(item.name, domains, array, ty, item.span)
        if self.declare(item.name, "table", table, item.name_span):
            self.tables[item.name] = table

    def _key_of(self, key, dom: ir.FiniteSet, span):
        if dom.kind == "enum":
            if not isinstance(key, str) or key not in dom.elements:
                self.error("E504", f"'{_fmt(key)}' is not an element of '{dom.name}'", span,
                           hint=suggest(str(key), dom.elements) if isinstance(key, str) else None)
                return None
            return dom.elements.index(key)
        if isinstance(key, str):
            kind, payload = self.names.get(key, (None, None))
            if kind in ("param", "scalar") and isinstance(payload[0], int):
                key = payload[0]
            else:
                self.error("E504", f"key '{key}' is not an integer of {dom.lo}..{dom.lo + dom.size - 1}", span)
                return None
        pos = int(key) - dom.lo
        if not 0 <= pos < dom.size:
            self.error("E504", f"key {key} is outside {dom.lo}..{dom.lo + dom.size - 1}", span)
            return None
        return pos

    def table_from_mapping(self, item, domains, mapping: ast.Mapping):
        shape = tuple(d.size for d in domains)
        values, seen = {}, set()
        ty = None
        ok = True
        for entry in mapping.entries:
            key = entry.key if isinstance(entry.key, tuple) else (entry.key,)
            if len(key) != len(domains):
                self.error("E504", f"key {entry.key!r} has {len(key)} part(s); '{item.name}' has {len(domains)} index domain(s)", entry.span)
                ok = False
                continue
            pos = tuple(self._key_of(k, d, entry.span) for k, d in zip(key, domains))
            if any(p is None for p in pos):
                ok = False
                continue
            if pos in seen:
                self.error("E504", f"duplicate entry for {_fmt(entry.key)} in '{item.name}'", entry.span)
                ok = False
                continue
            seen.add(pos)
            node = self.const_expr(entry.value, _EMPTY, f"an entry of '{item.name}'")
            if node.ty is ERROR:
                ok = False
                continue
            ty = self.join_types(ty, node.ty, entry.value.span) if ty is not None else node.ty
            values[pos] = node.value
        if not ok or ty is None or ty is ERROR:
            return None, None
        missing = [p for p in np.ndindex(*shape) if p not in values]
        if missing:
            labels = [", ".join(d.label(d.values()[i]) for d, i in zip(domains, p)) for p in missing[:5]]
            more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
            self.error("E504", f"'{item.name}' has no entry for {'; '.join(labels)}{more}", mapping.span,
                       hint="every element of the index domain needs a value")
            return None, None
        array = np.empty(shape, dtype=_dtype(ty))
        for p, v in values.items():
            array[p] = v
        return array, ty

    def table_from_array(self, item, shape, arr: ast.ArrayLit):
        flat, dims = [], []

        def walk(node, depth):
            if isinstance(node, ast.ArrayLit):
                if len(dims) <= depth:
                    dims.append(len(node.items))
                elif dims[depth] != len(node.items):
                    self.error("E503", f"ragged array literal for '{item.name}'", node.span)
                    raise _Abort
                for x in node.items:
                    walk(x, depth + 1)
            else:
                flat.append(node)

        try:
            walk(arr, 0)
        except _Abort:
            return None, None
        if tuple(dims) != shape:
            self.error("E503", f"array literal for '{item.name}' has shape {tuple(dims)}, its index domains give {shape}", arr.span)
            return None, None
        ty, vals = None, []
        for node in flat:
            n = self.const_expr(node, _EMPTY, f"an element of '{item.name}'")
            if n.ty is ERROR:
                return None, None
            ty = self.join_types(ty, n.ty, node.span) if ty is not None else n.ty
            vals.append(n.value)
        if ty is ERROR:
            return None, None
        return np.array(vals, dtype=_dtype(ty)).reshape(shape), ty

    def table_from_file(self, item, shape, load: ast.Load):
        raw = load.path

        def interp(mo):
            name = mo.group(1)
            if name in self.params:
                return _fmt(self.params[name])
            self.error("E502", f"'{{{name}}}' in the path of '{item.name}' is not a parameter", load.span,
                       hint=suggest(name, self.params))
            return mo.group(0)

        rel = re.sub(r"\{([A-Za-z_][A-Za-z0-9_]*)\}", interp, raw)
        path = (self.base_dir / rel) if not Path(rel).is_absolute() else Path(rel)
        if not path.is_file():
            notes = [f"the path is '{raw}' with its parameters filled in"] if rel != raw else []
            if _shown_path(path) != rel:
                notes.append(f"looked for {_shown_path(path)}")
            what = "is a directory, not a data file" if path.is_dir() else "not found"
            self.error("E502", f"data file {what}: {rel}", load.span,
                       notes=notes, hint="paths are relative to the directory of the .mdp file")
            return None, None
        try:
            if path.suffix.lower() == ".npy":
                array = np.load(path, allow_pickle=False)
                if load.column is not None:
                    self.error("E503", "'column' only applies to .csv files", load.span)
                    return None, None
            elif path.suffix.lower() in (".csv", ".txt"):
                array = self._read_csv(path, load, item)
                if array is None:
                    return None, None
            else:
                self.error("E503", f"unsupported data file type '{path.suffix}' (use .csv or .npy)", load.span)
                return None, None
        except (OSError, ValueError, EOFError) as exc:  # EOFError: a truncated or empty .npy file
            self.error("E503", f"cannot read {rel}: {exc or type(exc).__name__}", load.span)
            return None, None
        if load.rows is not None:
            fs = self.set_expr(load.rows, _EMPTY, what="the rows to load")
            if fs is None:
                return None, None
            if fs.kind != "range":
                self.error("E503", "'rows' takes a range of row numbers, e.g. rows 1..K", load.rows.span)
                return None, None
            first, last = fs.lo, fs.lo + fs.size - 1
            if first < 1 or last > array.shape[0]:
                self.error("E503", f"rows {first}..{last} requested, but {rel} has {array.shape[0]} data row(s)", load.rows.span)
                return None, None
            array = array[first - 1:last]
        if array.dtype == np.bool_:
            ty = BOOL
        elif np.issubdtype(array.dtype, np.integer):
            ty, array = INT, array.astype(np.int64)
        elif np.issubdtype(array.dtype, np.floating):
            if np.all(np.isfinite(array)) and np.all(array == np.round(array)):
                ty, array = INT, array.astype(np.int64)
            else:
                ty, array = REAL, array.astype(np.float64)
        else:
            self.error("E503", f"{rel} holds {array.dtype} values; tables must be numbers or bools", load.span)
            return None, None
        if len(shape) == 1 and array.ndim == 2 and 1 in array.shape:
            array = array.reshape(-1)
        if len(shape) == 1 and array.ndim == 1 and array.shape[0] != shape[0]:
            n, want = array.shape[0], shape[0]
            self.error("E503", f"{rel} gives {n} value(s), but '{item.name}' needs {want}, one per element of its index set",
                       load.span, hint=f"take the first {want} rows with 'rows 1..{want}'" if n > want
                       else "add rows to the file, or make the index set smaller")
            return None, None
        if tuple(array.shape) != tuple(shape):
            self.error("E503", f"{rel} has shape {tuple(array.shape)}; the index domains of '{item.name}' give {tuple(shape)}",
                       load.span, hint="one row per element of the first index set, one column per element of the second")
            return None, None
        return array, ty

    def _read_csv(self, path: Path, load: ast.Load, item):
        text = path.read_text(encoding="utf-8-sig")
        rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        if not rows:
            self.error("E503", f"{path.name} is empty", load.span)
            return None
        header = None

        def numeric(c):
            try:
                float(c)
                return True
            except ValueError:
                return c.strip().lower() in ("true", "false")

        if not all(numeric(c) for c in rows[0]):
            header, rows = [c.strip() for c in rows[0]], rows[1:]
        width = {len(r) for r in rows}
        if len(width) > 1:
            self.error("E503", f"{path.name}: rows have different numbers of columns ({sorted(width)})", load.span)
            return None
        cells = []
        for i, r in enumerate(rows):
            row = []
            for c in r:
                c = c.strip()
                if c.lower() in ("true", "false"):
                    row.append(1.0 if c.lower() == "true" else 0.0)
                    continue
                try:
                    row.append(float(c))
                except ValueError:
                    self.error("E503", f"{path.name}, row {i + 1 + (header is not None)}: '{c}' is not a number", load.span)
                    return None
            cells.append(row)
        array = np.array(cells, dtype=np.float64)
        if load.column is not None:
            if header is None:
                self.error("E503", f"{path.name} has no header row, so 'column {load.column}' cannot be found", load.span)
                return None
            if load.column not in header:
                self.error("E503", f"{path.name} has no column '{load.column}'", load.span,
                           hint=suggest(load.column, header) or f"its columns are: {', '.join(header)}")
                return None
            array = array[:, header.index(load.column)]
        return array

    def table_from_expr(self, item, domains, binders, value):
        scope_names, axis_values = {}, []
        for axis, (var, dom) in enumerate(zip(binders, domains)):
            if var is not None:
                scope_names[var] = ir.Comp(-(axis + 1), dom.ty if dom.kind == "enum" else INT)
        node = self.expr(value, _Scope(scope_names), allow_state=False, table_axes=True)
        if node.ty is ERROR:
            return None, None
        if node.ty.kind not in ("int", "real", "bool"):
            self.error("E300", f"table '{item.name}' must hold numbers or bools, not {node.ty}", value.span)
            return None, None
        shape = tuple(d.size for d in domains)
        nd = len(domains)

        def comp_value(cid):
            axis = -cid - 1
            dom = domains[axis]
            vals = np.asarray(dom.values(), dtype=np.int64)
            sh = [1] * nd
            sh[axis] = dom.size
            return vals.reshape(sh)

        ev = Evaluator(self.tables, comp_value)
        fault = ev.find_fault(node, True)
        if fault is not None:
            self.error(fault.code, f"{fault.message} while computing table '{item.name}'", fault.node.span or value.span)
            return None, None
        out = np.broadcast_to(ev.value(node), shape).astype(_dtype(node.ty))
        return np.ascontiguousarray(out), node.ty

    # ---------------------------------------------------------------- sets
    def set_expr(self, s, scope: _Scope, what: str, allow_single=False) -> Optional[ir.FiniteSet]:
        if isinstance(s, ast.SetNamed):
            e = s.expr
            if isinstance(e, ast.Name) and scope.get(e.ident) is None and e.ident in self.names and self.names[e.ident][0] == "set":
                return self.names[e.ident][1]
            if not allow_single:
                if isinstance(e, ast.Name) and e.ident not in self.names and scope.get(e.ident) is None:
                    self.unknown(e.ident, e.span, kinds=("set",))
                else:
                    self.error("E204", f"{what} must be a set (a set's name, lo..hi, or {{...}})", s.span)
                return None
            node = self.const_expr(e, scope, what)
            if node.ty is ERROR:
                return None
            fs = ir.FiniteSet("", "values", [node.value], span=s.span)
            fs.elem_ty = node.ty  # type: ignore[attr-defined]
            return fs
        if isinstance(s, ast.SetRange):
            lo = self.const_expr(s.lo, scope, "the lower end of a range")
            hi = self.const_expr(s.hi, scope, "the upper end of a range")
            if lo.ty is ERROR or hi.ty is ERROR:
                return None
            if lo.ty.kind != "int" or hi.ty.kind != "int":
                self.error("E300", f"range bounds must be integers, not {lo.ty} .. {hi.ty}", s.span)
                return None
            a, b = int(lo.value), int(hi.value)
            if b < a:
                self.error("E411", f"empty range {a}..{b}", s.span, hint="the upper end must be at least the lower end")
                return None
            if b - a + 1 > _RANGE_LIMIT:
                self.error("E600", f"range {a}..{b} is too large ({b - a + 1:,} elements; at most {_RANGE_LIMIT:,})", s.span)
                return None
            return ir.FiniteSet("", "range", list(range(a, b + 1)), lo=a, span=s.span)
        items = []
        for e in s.items:
            node = self.const_expr(e, scope, "an element of a set literal")
            if node.ty is ERROR:
                return None
            items.append((node.value, node.ty))
        tys = {t for _, t in items}
        if len(tys) > 1 and not all(t.numeric for t in tys):
            self.error("E300", "set literal mixes elements of different types", s.span)
            return None
        vals = list(dict.fromkeys(v for v, _ in items))
        fs = ir.FiniteSet("", "values", vals, span=s.span)
        fs.elem_ty = items[0][1] if items else INT  # type: ignore[attr-defined]
        return fs

    def binder_elements(self, binder: ast.Binder, scope: _Scope):
        """[(label, IR literal)] for the elements a binder ranges over."""
        fs = self.set_expr(binder.domain, scope, what=f"the domain of '{binder.var}'")
        if fs is None:
            return None, None
        if fs.size > _UNROLL_LIMIT:
            self.error("E600", f"'{binder.var}' ranges over {fs.size:,} elements; families, 'for' and aggregates are expanded, so at most {_UNROLL_LIMIT:,}", binder.domain.span)
            return None, None
        return fs, self.set_members(fs, binder.span)

    def set_members(self, fs: ir.FiniteSet, span):
        out = []
        if fs.kind == "enum":
            for i, label in enumerate(fs.elements):
                out.append((label, ir.Lit(i, ir.enum_ty(fs.name), span)))
        elif fs.kind == "range":
            for v in fs.elements:
                out.append((str(v), ir.Lit(int(v), INT, span)))
        else:
            ty = getattr(fs, "elem_ty", INT)
            for v in fs.elements:
                if ty.kind == "enum":
                    label = self.sets[ty.enum].elements[v]
                else:
                    label = _fmt(v)
                out.append((label, ir.Lit(v, ty, span)))
        return out

    # ---------------------------------------------------------------- state
    def state_decl(self, item: ast.StateDecl):
        tag = None
        for name, span in item.tags:
            if name not in _TAGS:
                self.error("E205", f"unknown tag '{name}' on state '{item.name}'", span,
                           hint=suggest(name, _TAGS) or "state tags are 'telemetry' and 'tracking'")
            elif tag is not None:
                self.error("E205", f"state '{item.name}' has two tags", span, hint="a component is either telemetry or tracking")
            else:
                tag = name
        if item.binder is not None:
            fs, members = self.binder_elements(item.binder, _EMPTY)
            if fs is None:
                self.broken.add(item.name)
                return
            if item.clock is not None:
                self.error("E206", "a state family cannot be the clock", item.clock)
            index_set = fs.name or None
            cids = []
            for label, lit in members:
                scope = _Scope({item.binder.var: lit})
                c = self.make_component(item, f"{item.name}[{label}]", (label,), (lit.value,), index_set, tag, scope)
                if c is not None:
                    cids.append(c.cid)
            if len(cids) != len(members):  # a member failed (reported): the family is unusable
                self.broken.add(item.name)
                return
            if self.declare(item.name, "family", (cids, fs, lit.ty if members else INT), item.name_span):
                self.families[item.name] = cids
                self.family_sets[item.name] = index_set
            return
        c = self.make_component(item, item.name, (), (), None, tag, _EMPTY)
        if c is None:
            self.broken.add(item.name)
        if c is not None and self.declare(item.name, "state", c.cid, item.name_span):
            self.families[item.name] = [c.cid]
            self.family_sets[item.name] = None

    def make_component(self, item: ast.StateDecl, name, index, index_value, index_set, tag, scope):
        dom = item.domain
        labels, enum_set = None, None
        if isinstance(dom, ast.BoolDomain):
            kind, lo, size, ty = "bool", 0, 2, BOOL
        elif isinstance(dom, ast.SetLiteral) and dom.items and all(isinstance(e, ast.Name) for e in dom.items) and (
            all(e.ident not in self.names for e in dom.items)
            # the next member of a family with an inline enumeration: its set exists already
            or (item.name in self.sets and [e.ident for e in dom.items] == self.sets[item.name].elements)
        ):
            labels = [e.ident for e in dom.items]
            set_name = item.name
            if set_name not in self.sets:
                fs = ir.FiniteSet(set_name, "enum", labels, span=dom.span)
                self.sets[set_name] = fs
                for i, e in enumerate(dom.items):
                    self.declare(e.ident, "element", (set_name, i), e.span)
            kind, lo, size, enum_set, ty = "enum", 0, len(labels), set_name, ir.enum_ty(set_name)
        else:
            taken = [e for e in getattr(dom, "items", None) or [] if isinstance(e, ast.Name)
                     and self.names.get(e.ident, ("",))[0] == "element"]
            if isinstance(dom, ast.SetLiteral) and taken and len(taken) == len(dom.items):
                owner = self.names[taken[0].ident][1][0]
                self.error("E201", f"'{taken[0].ident}' is already an element of '{owner}'; an inline {{...}} domain declares new elements",
                           taken[0].span, hint=f"use the set: 'state {item.name} : {owner}'"
                           if self.names.get(owner, ("",))[0] == "set"
                           else f"declare the set once, e.g. 'set modes = {_src(self.m.text, dom.span)}', and write "
                                f"'state {owner} : modes' and 'state {item.name} : modes'")
                return None
            fs = self.set_expr(dom, scope, what=f"the domain of '{name}'")
            if fs is None:
                return None
            if fs.kind == "enum":
                kind, lo, size, enum_set, labels, ty = "enum", 0, fs.size, fs.name, list(fs.elements), ir.enum_ty(fs.name)
            elif fs.kind == "range":
                kind, lo, size, ty = "range", fs.lo, fs.size, INT
            else:
                self.error("E411", f"the domain of '{name}' must be bool, lo..hi, or a set of names", dom.span)
                return None
        if item.clock is not None and kind != "range":
            self.error("E206", f"the clock '{name}' must have an integer range domain", item.clock)
        comp = ir.Component(
            cid=len(self.components), name=name, family=item.name, index=index, index_value=index_value,
            index_set=index_set, kind=kind, lo=lo, size=size, enum_set=enum_set, labels=labels, tag=tag,
            is_clock=item.clock is not None, init=None, span=item.name_span, ty=ty,
        )
        if item.init is not None:
            comp.init = self.init_digits(comp, item.init, scope)
        self.components.append(comp)
        return comp

    def init_digits(self, comp: ir.Component, init, scope):
        fs = self.set_expr(init, scope, what=f"the init of '{comp.name}'", allow_single=True)
        if fs is None:
            return None
        if fs.kind == "enum":
            if comp.kind != "enum" or comp.enum_set != fs.name:
                self.error("E300", f"init of '{comp.name}' is the set '{fs.name}', but its domain is {comp.domain_text()}", init.span)
                return None
            return np.arange(fs.size, dtype=np.int64)
        digits = []
        for v in fs.elements:
            if comp.kind == "bool":
                if not isinstance(v, bool):
                    self.error("E300", f"init value {_fmt(v)} of '{comp.name}' is not a bool", init.span)
                    return None
                digits.append(int(v))
            elif comp.kind == "enum":
                ety = getattr(fs, "elem_ty", None)
                if fs.kind != "values" or ety is None or ety.kind != "enum" or ety.enum != comp.enum_set:
                    self.error("E300", f"init value of '{comp.name}' must be an element of {comp.domain_text()}", init.span)
                    return None
                digits.append(int(v))
            else:
                if isinstance(v, bool) or not float(v).is_integer():
                    self.error("E300", f"init value {_fmt(v)} of '{comp.name}' is not an integer", init.span)
                    return None
                d = int(v) - comp.lo
                if not 0 <= d < comp.size:
                    self.error("E400", f"init value {_fmt(v)} of '{comp.name}' is outside its domain {comp.domain_text()}", init.span)
                    return None
                digits.append(d)
        return np.unique(np.asarray(digits, dtype=np.int64))

    def check_clock(self):
        clocks = [c for c in self.components if c.is_clock]
        if len(clocks) > 1:
            self.error("E206", f"only one component can be the clock; '{clocks[0].name}' and '{clocks[1].name}' both are", clocks[1].span)

    # ---------------------------------------------------------------- actions
    def register_action(self, item: ast.ActionDecl):
        if item.name in self.action_names:
            first = self.actions[self.action_names[item.name][0]].span if self.action_names[item.name] else None
            self.error("E201", f"action '{item.name}' is declared twice", item.name_span,
                       notes=[f"first declared on line {first.line}"] if first else ())
            return
        aids = []
        if item.binder is None:
            members = [((), (), None, _EMPTY)]
            index_set = None
        else:
            fs, mem = self.binder_elements(item.binder, _EMPTY)
            if fs is None:
                self.action_names[item.name] = []
                return
            index_set = fs.name or None
            members = [((label,), (lit.value,), lit, _Scope({item.binder.var: lit})) for label, lit in mem]
        for index, index_value, _lit, _scope in members:
            name = item.name if not index else f"{item.name}[{index[0]}]"
            a = ir.ActionIR(len(self.actions), name, item.name, index, index_value, index_set, None, [], item.name_span,
                            guard_span=item.guard.span if item.guard is not None else None)
            self.actions.append(a)
            aids.append(a.aid)
        self.action_names[item.name] = aids
        item._members = members  # type: ignore[attr-defined]

    def action_decl(self, item: ast.ActionDecl):
        members = getattr(item, "_members", None)
        if members is None:
            return
        aids = self.action_names.get(item.name, [])
        for aid, (_index, _iv, _lit, scope) in zip(aids, members):
            a = self.actions[aid]
            if item.guard is not None:
                a.guard = self.bool_expr(item.guard, scope, f"the guard of action '{a.name}'")
                if isinstance(a.guard, ir.Lit) and a.guard.value is True:
                    a.guard = None
            outcomes = []
            for oc in item.outcomes:
                if oc.prob is None:
                    if len(item.outcomes) > 1:
                        self.error("E401", f"action '{a.name}' has several outcomes, so each needs a probability", oc.span,
                                   hint="write 'p : updates | q : updates' with p + q = 1")
                    prob = ir.Lit(1.0, REAL, oc.span)
                else:
                    prob = self.expr(oc.prob, scope)
                    if prob.ty is not ERROR and not prob.ty.numeric:
                        self.error("E300", f"a probability must be a number, not {prob.ty}", oc.prob.span)
                        prob = self.bad(oc.prob.span)
                    elif isinstance(prob, ir.Lit) and prob.ty is not ERROR:
                        p = float(prob.value)
                        if not (0.0 <= p <= 1.0):
                            self.error("E402", f"probability {_fmt(prob.value)} of action '{a.name}' is outside [0, 1]", oc.prob.span,
                                       notes=[f"it is a constant: the same in every state where '{a.name}' is available"])
                updates = self.updates(oc.updates, scope, f"action '{a.name}'")
                outcomes.append(ir.OutcomeIR(prob, updates, oc.span))
            a.outcomes = outcomes
            consts = [o.prob for o in outcomes if isinstance(o.prob, ir.Lit) and o.prob.ty is not ERROR]
            if len(consts) == len(outcomes) and outcomes:
                total = sum(float(p.value) for p in consts)
                if abs(total - 1.0) > 1e-9:
                    self.error("E401", f"the probabilities of action '{a.name}' sum to {total:.12g}, not 1", item.outcomes[0].span.merge(item.outcomes[-1].span),
                               notes=[f"they are constants: the same in every state where '{a.name}' is available"],
                               hint="the outcome probabilities of an action must add up to 1 (tolerance 1e-09)")

    def updates(self, items, scope, owner) -> dict:
        out: dict[int, ir.Node] = {}
        spans: dict[int, Span] = {}

        def add(u, sc):
            if isinstance(u, ast.Skip):
                return
            if isinstance(u, ast.ForUpdate):
                _fs, members = self.binder_elements(ast.Binder(u.var, u.domain, u.span), sc)
                if members is None:
                    return
                for _label, lit in members:
                    inner = sc.child({u.var: lit})
                    for v in u.updates:
                        add(v, inner)
                return
            cid = self.update_target(u, sc)
            value = self.expr(u.value, sc)
            if cid is None or value.ty is ERROR:
                return
            comp = self.components[cid]
            if not self.assignable(comp, value.ty):
                self.error("E300", f"cannot assign {value.ty} to '{comp.name}' (domain {comp.domain_text()})", u.value.span,
                           hint="use floor(...), round(...) or ceil(...) to turn a real into an integer" if value.ty.kind == "real" and comp.kind == "range" else None)
                return
            if cid in out:
                self.error("E410", f"'{comp.name}' is assigned twice in one outcome of {owner}", u.span,
                           notes=[f"first assigned at line {spans[cid].line}, column {spans[cid].column}"])
                return
            out[cid] = value
            spans[cid] = u.span

        for u in items:
            add(u, scope)
        return out

    def update_target(self, u: ast.Assign, scope) -> Optional[int]:
        entry = self.names.get(u.target)
        if entry is None or entry[0] not in ("state", "family"):
            if entry is None and u.target in self.broken:
                return None
            if entry is None:
                pool = [n for n, (k, _) in self.names.items() if k in ("state", "family")]
                self.error("E200", f"unknown state component '{u.target}'", u.target_span, hint=suggest(u.target, pool))
            else:
                self.error("E206", f"'{u.target}' is a {_kind_name(entry[0])}, not a state component; only state can be updated", u.target_span)
            return None
        kind, payload = entry
        if kind == "state":
            if u.target_args:
                self.error("E202", f"'{u.target}' is not a family; it takes no index", u.target_span)
                return None
            return payload
        cids, fs, _ty = payload
        if len(u.target_args) != 1:
            self.error("E202", f"state family '{u.target}' needs exactly one index", u.target_span)
            return None
        idx = self.expr(u.target_args[0], scope)
        if idx.ty is ERROR:
            return None
        if not isinstance(idx, ir.Lit):
            self.error("E300", f"the member of '{u.target}' to update must be known when compiling", u.target_args[0].span,
                       hint=f"use (for k in {fs.name or 'S'}: {u.target}[k]' = ...) to update every member")
            return None
        pos = self.family_position(u.target, fs, idx, u.target_args[0].span)
        return None if pos is None else cids[pos]

    def family_position(self, fam, fs: ir.FiniteSet, idx: ir.Lit, span) -> Optional[int]:
        if fs.kind == "enum":
            if idx.ty.kind != "enum" or idx.ty.enum != fs.name:
                self.error("E300", f"'{fam}' is indexed by elements of '{fs.name}', not {idx.ty}", span)
                return None
            return int(idx.value)
        vals = fs.values()
        if idx.value not in vals or isinstance(idx.value, bool):
            self.error("E406", f"index {_fmt(idx.value)} is outside the members of '{fam}'", span)
            return None
        return vals.index(idx.value)

    @staticmethod
    def assignable(comp: ir.Component, ty: Ty) -> bool:
        if comp.kind == "bool":
            return ty.kind == "bool"
        if comp.kind == "enum":
            return ty.kind == "enum" and ty.enum == comp.enum_set
        return ty.kind == "int"

    # ---------------------------------------------------------------- rewards, goals, heuristics
    def reward_decl(self, item: ast.RewardDecl) -> list[ir.RewardTerm]:
        if item.tag is not None and item.tag not in _REWARD_TAGS:
            self.error("E205", f"unknown reward tag '{item.tag}'", item.tag_span,
                       hint=suggest(item.tag, _REWARD_TAGS) or "reward tags are 'tgts' and 'obst'")
        if item.binder is None:
            members = [((), (), None, _EMPTY)]
            index_set = None
        else:
            fs, mem = self.binder_elements(item.binder, _EMPTY)
            if fs is None:
                return []
            index_set = fs.name or None
            members = [((label,), (lit.value,), lit, _Scope({item.binder.var: lit})) for label, lit in mem]
        terms = []
        for index, index_value, _lit, scope in members:
            name = item.name if not index else f"{item.name}[{index[0]}]"
            self.allow_action = True
            try:
                value = self.expr(item.value, scope)
                guard = self.bool_expr(item.guard, scope, f"the condition of reward '{name}'") if item.guard is not None else None
            finally:
                self.allow_action = False
            if value.ty is not ERROR and not value.ty.numeric:
                self.error("E300", f"reward '{name}' must be a number, not {value.ty}", item.value.span,
                           hint="put conditions after 'when': reward NAME : 5 when cond" if value.ty.kind == "bool" else None)
                continue
            if value.ty is ERROR or (guard is not None and guard.ty is ERROR):
                continue
            actions = None
            if item.on:
                actions = set()
                for ref in item.on:
                    got = self.action_ref(ref, scope)
                    if got is not None:
                        actions |= got
                actions = frozenset(actions)
            if guard is not None:
                zero = ir.Lit(0.0 if value.ty.kind == "real" else 0, value.ty)
                value = self.fold(ir.If(guard, value, zero, value.ty, span=item.span))
            terms.append(ir.RewardTerm(name, item.tag, item.name, index, index_value, index_set, value, actions, item.span))
        return terms

    def action_ref(self, ref: ast.ActionRef, scope) -> Optional[set]:
        aids = self.action_names.get(ref.name)
        if aids is None:
            self.error("E200", f"unknown action '{ref.name}'", ref.span, hint=suggest(ref.name, self.action_names))
            return None
        if not ref.args:
            return set(aids)
        if len(ref.args) != 1:
            self.error("E202", f"action family '{ref.name}' takes one index", ref.span)
            return None
        idx = self.expr(ref.args[0], scope)
        if idx.ty is ERROR:
            return None
        if not isinstance(idx, ir.Lit):
            self.error("E300", "the action must be known when compiling", ref.args[0].span)
            return None
        for aid in aids:
            if self.actions[aid].index_value and self.actions[aid].index_value[0] == idx.value:
                return {aid}
        self.error("E406", f"'{ref.name}' has no member {_fmt(idx.value)}", ref.span)
        return None

    def goal_decl(self, item: ast.GoalDecl):
        fs, members = self.binder_elements(item.binder, _EMPTY)
        if fs is None:
            return None, {}
        goals = {}
        for label, lit in members:
            goals[lit.value] = self.bool_expr(item.expr, _Scope({item.binder.var: lit}), f"goal[{label}]")
        return fs.name or None, goals

    def heuristic(self, item, heur: ir.HeuristicIR):
        if isinstance(item, ast.HeuristicDiscount):
            if item.mode not in ("per_leg", "per_step"):
                self.error("E205", f"unknown heuristic discount '{item.mode}'", item.mode_span,
                           hint=suggest(item.mode, ("per_leg", "per_step")) or "use per_leg (one γ per leg) or per_step (γ^duration)")
            heur.discount_mode = item.mode
            return
        if isinstance(item, ast.HeuristicReward):
            heur.reward = self.expr(item.expr, _EMPTY)
            if heur.reward.ty is not ERROR and not heur.reward.ty.numeric:
                self.error("E300", f"the heuristic reward must be a number, not {heur.reward.ty}", item.expr.span)
            heur.spans["reward"] = item.span
            return
        if isinstance(item, ast.HeuristicFinish):
            heur.finish = self.updates(item.updates, _EMPTY, "the heuristic finish leg")
            heur.spans["finish"] = item.span
            return
        fs, members = self.binder_elements(item.binder, _EMPTY)
        if fs is None:
            return
        if heur.target_set is not None and fs.name and fs.name != heur.target_set:
            self.error("E300", f"heuristics range over '{heur.target_set}' elsewhere, here over '{fs.name}'", item.binder.span)
        heur.target_set = fs.name or heur.target_set
        for label, lit in members:
            scope = _Scope({item.binder.var: lit})
            if isinstance(item, ast.HeuristicLeg):
                heur.legs[lit.value] = self.updates(item.updates, scope, f"heuristic leg[{label}]")
                heur.spans["leg"] = item.span
            else:
                heur.arrive[lit.value] = self.bool_expr(item.expr, scope, f"heuristic arrive[{label}]")
                heur.spans["arrive"] = item.span

    # ---------------------------------------------------------------- expressions
    def const_expr(self, e, scope, what) -> ir.Node:
        node = self.expr(e, scope, allow_state=False)
        if node.ty is ERROR:
            return node
        if not isinstance(node, ir.Lit):
            self.error("E300", f"{what} must be known when compiling (it may not depend on the state)", e.span)
            return self.bad(e.span)
        return node

    def bool_expr(self, e, scope, what) -> ir.Node:
        node = self.expr(e, scope)
        if node.ty is not ERROR and node.ty.kind != "bool":
            self.error("E300", f"{what} must be a bool, not {node.ty}", e.span)
            return self.bad(e.span)
        return node

    def expr(self, e, scope: _Scope, allow_state=True, table_axes=False) -> ir.Node:
        saved = getattr(self, "_allow_state", True), getattr(self, "_table_axes", False)
        self._allow_state, self._table_axes = allow_state, table_axes
        try:
            return self._expr(e, scope)
        finally:
            self._allow_state, self._table_axes = saved

    def fold(self, node: ir.Node) -> ir.Node:
        if node.ty is ERROR:
            return node
        kids = node.children()
        if isinstance(node, (ir.Lit, ir.Comp, ir.ActionIs)):
            return node
        if isinstance(node, (ir.And, ir.Or)):
            # True is And's identity and Or's absorbing element; False the other way round.
            absorbing = isinstance(node, ir.Or)
            items = [i for i in node.items if not (isinstance(i, ir.Lit) and i.value is (not absorbing))]
            if any(isinstance(i, ir.Lit) and i.value is absorbing for i in items):
                return ir.Lit(absorbing, BOOL, node.span)
            if not items:
                return ir.Lit(not absorbing, BOOL, node.span)
            if len(items) == 1:
                return items[0]
            node = type(node)(tuple(items), span=node.span)
            kids = node.items
        elif isinstance(node, ir.If) and isinstance(node.test, ir.Lit):
            return node.then if node.test.value else node.orelse
        if kids and all(isinstance(k, ir.Lit) for k in kids):
            value, fault = eval_const(node, self.tables)
            if fault is not None:
                self.error(fault.code, fault.message, node.span)
                return self.bad(node.span)
            if node.ty.kind == "real":
                value = float(value)
            elif node.ty.kind == "int" or node.ty.kind == "enum":
                value = int(value)
            elif node.ty.kind == "bool":
                value = bool(value)
            return ir.Lit(value, node.ty, node.span)
        return node

    def _count(self, span=None):
        self.unrolled += 1
        if self.unrolled > _UNROLL_LIMIT:
            self.error("E600", f"expressions are too large after expanding aggregates and formulas (more than {_UNROLL_LIMIT:,} nodes)",
                       span, hint="nested aggregates and formulas multiply; compute parts once in a const table")
            raise _Abort

    def _expr(self, e, scope: _Scope) -> ir.Node:
        self._count(getattr(e, "span", None))
        t = type(e)
        if t is ast.IntLit:
            if e.value > _INT_MAX:
                self.error("E407", f"integer {e.value} is too large (integers are 64-bit: at most {_INT_MAX})", e.span)
                return self.bad(e.span)
            return ir.Lit(e.value, INT, e.span)
        if t is ast.RealLit:
            return ir.Lit(e.value, REAL, e.span)
        if t is ast.BoolLit:
            return ir.Lit(e.value, BOOL, e.span)
        if t is ast.Name:
            return self.name(e, scope)
        if t is ast.Index:
            return self.index(e, scope)
        if t is ast.Call:
            return self.call(e, scope)
        if t is ast.Unary:
            x = self._expr(e.operand, scope)
            if x.ty is ERROR:
                return x
            if e.op == "not":
                if x.ty.kind != "bool":
                    self.error("E300", f"'not' needs a bool, not {x.ty}", e.operand.span)
                    return self.bad(e.span)
                return self.fold(ir.Un("not", x, BOOL, e.span))
            if not x.ty.numeric:
                self.error("E300", f"cannot negate {x.ty}", e.operand.span)
                return self.bad(e.span)
            return self.fold(ir.Un("neg", x, x.ty, e.span))
        if t is ast.Binary:
            return self.binary(e, scope)
        if t is ast.Compare:
            return self.compare(e, scope)
        if t is ast.Member:
            return self.member(e, scope)
        if t is ast.Cond:
            c = self._expr(e.test, scope)
            a = self._expr(e.then, scope)
            b = self._expr(e.orelse, scope)
            if ERROR in (c.ty, a.ty, b.ty):
                return self.bad(e.span)
            if c.ty.kind != "bool":
                self.error("E300", f"the condition of 'if' must be a bool, not {c.ty}", e.test.span)
                return self.bad(e.span)
            ty = self.join_types(a.ty, b.ty, e.span)
            if ty is ERROR:
                return self.bad(e.span)
            return self.fold(ir.If(c, a, b, ty, e.span))
        if t is ast.Aggregate:
            return self.aggregate(e, scope)
        if t is ast.Tuple:
            self.error("E300", "a tuple can only appear on the left of 'in', as in (x, y) in {(1, 2)}", e.span)
            return self.bad(e.span)
        if t is ast.ActionVar:
            self.error("E206", "'action' can only be compared with an action name (action == NAME), inside a reward", e.span)
            return self.bad(e.span)
        raise TypeError(e)  # pragma: no cover

    def join_types(self, a: Ty, b: Ty, span) -> Ty:
        if a is ERROR or b is ERROR:
            return ERROR
        if a == b:
            return a
        if a.numeric and b.numeric:
            return REAL
        self.error("E300", f"mismatched types {a} and {b} (both must be numbers, or of the same type)", span)
        return ERROR

    def name(self, e: ast.Name, scope) -> ir.Node:
        local = scope.get(e.ident)
        if local is not None:
            if isinstance(local, ir.Comp) and local.cid < 0 and not self._table_axes:
                pass
            return local
        entry = self.names.get(e.ident)
        if entry is None:
            self.unknown(e.ident, e.span)
            return self.bad(e.span)
        kind, payload = entry
        if kind == "param" or kind == "scalar":
            value, ty = payload
            if ty is ERROR:
                return self.bad(e.span)
            return ir.Lit(value, ty, e.span)
        if kind == "element":
            set_name, ordinal = payload
            return ir.Lit(ordinal, ir.enum_ty(set_name), e.span)
        if kind == "state":
            if not self._allow_state:
                self.error("E300", f"'{e.ident}' is a state component; this value must be known when compiling", e.span)
                return self.bad(e.span)
            comp = self.components[payload]
            return ir.Comp(comp.cid, comp.ty, e.span)
        if kind == "formula":
            return self.expand_formula(payload, [], e.span, scope)
        if kind == "family":
            self.error("E202", f"'{e.ident}' is a state family; index it, as in {e.ident}[k]", e.span)
            return self.bad(e.span)
        if kind == "table":
            self.error("E202", f"'{e.ident}' is a table; index it, as in {e.ident}[...]", e.span)
            return self.bad(e.span)
        if kind == "set":
            self.error("E300", f"'{e.ident}' is a set, not a value", e.span,
                       hint=f"write 'k in {e.ident}' for membership, or 'sum k in {e.ident}: ...'")
            return self.bad(e.span)
        raise TypeError(kind)  # pragma: no cover

    def index(self, e: ast.Index, scope) -> ir.Node:
        entry = self.names.get(e.name)
        if entry is None:
            self.unknown(e.name, e.name_span)
            return self.bad(e.span)
        kind, payload = entry
        args = [self._expr(a, scope) for a in e.args]
        if any(a.ty is ERROR for a in args):
            return self.bad(e.span)
        if kind == "table":
            if payload is None:
                return self.bad(e.span)
            table: ir.Table = payload
            if len(args) != len(table.domains):
                self.error("E202", f"table '{e.name}' takes {len(table.domains)} index(es), got {len(args)}", e.span)
                return self.bad(e.span)
            for a, dom, src in zip(args, table.domains, e.args):
                if dom.kind == "enum" and not (a.ty.kind == "enum" and a.ty.enum == dom.name):
                    self.error("E300", f"table '{e.name}' is indexed by elements of '{dom.name}', not {a.ty}", src.span)
                    return self.bad(e.span)
                if dom.kind == "range" and a.ty.kind != "int":
                    self.error("E300", f"table '{e.name}' is indexed by integers here, not {a.ty}", src.span)
                    return self.bad(e.span)
            if all(isinstance(a, ir.Lit) for a in args):
                pos = []
                for a, dom, src in zip(args, table.domains, e.args):
                    p = dom.position(a.value)
                    if not 0 <= p < dom.size:
                        self.error("E406", f"index {_fmt(a.value)} is out of range for table '{e.name}' ({dom.lo}..{dom.lo + dom.size - 1})", src.span)
                        return self.bad(e.span)
                    pos.append(p)
                v = table.array[tuple(pos)].item()
                return ir.Lit(v, table.ty, e.span)
            return ir.Lookup(e.name, tuple(args), table.ty, e.span)
        if kind == "family":
            cids, fs, _ty = payload
            if len(args) != 1:
                self.error("E202", f"state family '{e.name}' takes one index, got {len(args)}", e.span)
                return self.bad(e.span)
            if not self._allow_state:
                self.error("E300", f"'{e.name}' is a state family; this value must be known when compiling", e.span)
                return self.bad(e.span)
            a = args[0]
            if isinstance(a, ir.Lit):
                pos = self.family_position(e.name, fs, a, e.args[0].span)
                if pos is None:
                    return self.bad(e.span)
                comp = self.components[cids[pos]]
                return ir.Comp(comp.cid, comp.ty, e.span)
            if fs.kind == "enum" and not (a.ty.kind == "enum" and a.ty.enum == fs.name):
                self.error("E300", f"'{e.name}' is indexed by elements of '{fs.name}', not {a.ty}", e.args[0].span)
                return self.bad(e.span)
            options = tuple(ir.Comp(c, self.components[c].ty) for c in cids)
            return ir.Select(options, tuple(fs.values()), a, options[0].ty, e.span)
        if kind == "formula":
            self.error("E202", f"formula '{e.name}' is called with (...), not [...]", e.span)
            return self.bad(e.span)
        self.error("E202", f"'{e.name}' is a {_kind_name(kind)}, it cannot be indexed", e.span)
        return self.bad(e.span)

    def call(self, e: ast.Call, scope) -> ir.Node:
        if e.fn in _BUILTINS and (e.fn not in self.names or self.names[e.fn][0] != "formula"):
            args = [self._expr(a, scope) for a in e.args]
            if any(a.ty is ERROR for a in args):
                return self.bad(e.span)
            return self.builtin(e, args)
        entry = self.names.get(e.fn)
        if entry is None:
            self.unknown(e.fn, e.fn_span, kinds=("formula",))
            return self.bad(e.span)
        kind, payload = entry
        if kind != "formula":
            self.error("E202", f"'{e.fn}' is a {_kind_name(kind)}, not a formula; it cannot be called",
                       e.fn_span, hint=f"write {e.fn}[...] to index it" if kind in ("table", "family") else None)
            return self.bad(e.span)
        args = [self._expr(a, scope) for a in e.args]
        if any(a.ty is ERROR for a in args):
            return self.bad(e.span)
        return self.expand_formula(payload, args, e.span, scope)

    def expand_formula(self, f: ast.Formula, args, span, caller_scope) -> ir.Node:
        if len(args) != len(f.params):
            self.error("E202", f"formula '{f.name}' takes {len(f.params)} argument(s), got {len(args)}", span,
                       notes=[f"declared on line {f.span.line}: formula {f.name}({', '.join(f.params)})"])
            return self.bad(span)
        if f.name in self.formula_stack:
            chain = " -> ".join(self.formula_stack[self.formula_stack.index(f.name):] + [f.name])
            self.error("E203", f"formula '{f.name}' refers to itself ({chain})", f.name_span)
            raise _Abort
        self.formula_stack.append(f.name)
        try:
            return self._expr(f.body, _Scope(dict(zip(f.params, args))))
        finally:
            self.formula_stack.pop()

    def builtin(self, e: ast.Call, args) -> ir.Node:
        fn = e.fn
        if fn in ("min", "max"):
            if not args:
                self.error("E202", f"{fn}() needs at least one argument", e.span)
                return self.bad(e.span)
            ty = args[0].ty
            for a, src in zip(args, e.args):
                if not a.ty.numeric:
                    self.error("E300", f"{fn}() takes numbers, not {a.ty}", src.span)
                    return self.bad(e.span)
                ty = REAL if (ty.kind == "real" or a.ty.kind == "real") else INT
            return self.fold(ir.Fn(fn, tuple(args), ty, e.span))
        if len(args) != 1:
            self.error("E202", f"{fn}() takes one argument, got {len(args)}", e.span)
            return self.bad(e.span)
        a = args[0]
        if not a.ty.numeric:
            self.error("E300", f"{fn}() takes a number, not {a.ty}", e.args[0].span)
            return self.bad(e.span)
        ty = {"abs": a.ty, "sqrt": REAL, "floor": INT, "ceil": INT, "round": INT, "real": REAL}[fn]
        return self.fold(ir.Fn(fn, (a,), ty, e.span))

    def binary(self, e: ast.Binary, scope) -> ir.Node:
        op = e.op
        if op in ("and", "or"):
            items = []
            for side in self._flatten(e, op):
                x = self._expr(side, scope)
                if x.ty is ERROR:
                    return self.bad(e.span)
                if x.ty.kind != "bool":
                    self.error("E300", f"'{op}' needs bools, not {x.ty}", side.span,
                           hint="compare it with something, e.g. x > 0" if x.ty.numeric else None)
                    return self.bad(e.span)
                items.append(x)
            cls = ir.And if op == "and" else ir.Or
            return self.fold(cls(tuple(items), span=e.span))
        a = self._expr(e.left, scope)
        b = self._expr(e.right, scope)
        if a.ty is ERROR or b.ty is ERROR:
            return self.bad(e.span)
        for x, src in ((a, e.left), (b, e.right)):
            if not x.ty.numeric:
                hint = "use 'if c then 1 else 0' or 'count k in S: ...' to count bools" if x.ty.kind == "bool" else None
                self.error("E300", f"'{op}' needs numbers, not {x.ty}", src.span, hint=hint)
                return self.bad(e.span)
        if op == "/":
            ty = REAL
        elif op == "^":
            ty = INT if (a.ty.kind == "int" and b.ty.kind == "int" and isinstance(b, ir.Lit) and b.value >= 0) else REAL
        else:
            ty = INT if (a.ty.kind == "int" and b.ty.kind == "int") else REAL
        return self.fold(ir.Bin(op, a, b, ty, e.span))

    @staticmethod
    def _flatten(e, op):
        out, stack = [], [e]
        while stack:
            x = stack.pop()
            if isinstance(x, ast.Binary) and x.op == op:
                stack.append(x.right)
                stack.append(x.left)
            else:
                out.append(x)
        return out

    def compare(self, e: ast.Compare, scope) -> ir.Node:
        if isinstance(e.left, ast.Compare) or isinstance(e.right, ast.Compare):
            self.error("E301", "comparisons cannot be chained", e.span, hint="write 'a < b and b < c'")
            return self.bad(e.span)
        if isinstance(e.left, ast.ActionVar) or isinstance(e.right, ast.ActionVar):
            return self.action_compare(e, scope)
        a = self._expr(e.left, scope)
        b = self._expr(e.right, scope)
        if a.ty is ERROR or b.ty is ERROR:
            return self.bad(e.span)
        if e.op in ("==", "!="):
            ok = (a.ty.numeric and b.ty.numeric) or a.ty == b.ty
        else:
            ok = a.ty.numeric and b.ty.numeric
        if not ok:
            self.error("E300", f"cannot compare {a.ty} {e.op} {b.ty}", e.span)
            return self.bad(e.span)
        return self.fold(ir.Cmp(e.op, a, b, span=e.span))

    def action_compare(self, e: ast.Compare, scope) -> ir.Node:
        other = e.right if isinstance(e.left, ast.ActionVar) else e.left
        if not self.allow_action:
            self.error("E206", "'action' can only be used inside a reward", e.span)
            return self.bad(e.span)
        if e.op not in ("==", "!="):
            self.error("E300", f"actions can only be compared with == or !=, not {e.op}", e.span)
            return self.bad(e.span)
        if isinstance(other, ast.Name):
            ref = ast.ActionRef(other.ident, [], other.span)
        elif isinstance(other, ast.Index):
            ref = ast.ActionRef(other.name, other.args, other.span)
        else:
            self.error("E300", "compare 'action' with an action name", other.span)
            return self.bad(e.span)
        aids = self.action_ref(ref, scope)
        if aids is None:
            return self.bad(e.span)
        node = ir.ActionIs(frozenset(aids), span=e.span)
        return node if e.op == "==" else ir.Un("not", node, BOOL, e.span)

    def member(self, e: ast.Member, scope) -> ir.Node:
        c = e.container
        items_ast = e.item.items if isinstance(e.item, ast.Tuple) else [e.item]
        items = [self._expr(i, scope) for i in items_ast]
        if any(i.ty is ERROR for i in items):
            return self.bad(e.span)
        if isinstance(c, ast.SetLiteral):
            elems = []
            for el in c.items:
                parts_ast = el.items if isinstance(el, ast.Tuple) else [el]
                if len(parts_ast) != len(items):
                    self.error("E300", f"'{_src(self.m.text, el.span)}' has {len(parts_ast)} part(s); the left of 'in' has {len(items)}", el.span)
                    return self.bad(e.span)
                parts = [self._expr(p, scope) for p in parts_ast]
                if any(p.ty is ERROR for p in parts):
                    return self.bad(e.span)
                for p, it, src in zip(parts, items, parts_ast):
                    if not ((p.ty.numeric and it.ty.numeric) or p.ty == it.ty):
                        self.error("E300", f"cannot compare {it.ty} with {p.ty}", src.span)
                        return self.bad(e.span)
                elems.append(parts)
            if all(isinstance(p, ir.Lit) for parts in elems for p in parts):
                members = frozenset(tuple(p.value for p in parts) for parts in elems)
                return self.fold(ir.InValues(tuple(items), members, span=e.span))
            ors = []
            for parts in elems:
                eqs = [self.fold(ir.Cmp("==", it, p, span=e.span)) for it, p in zip(items, parts)]
                ors.append(self.fold(ir.And(tuple(eqs), span=e.span)) if len(eqs) > 1 else eqs[0])
            return self.fold(ir.Or(tuple(ors), span=e.span)) if ors else ir.Lit(False, BOOL, e.span)
        fs = self.set_expr(c, scope, what="the right of 'in'")
        if fs is None:
            return self.bad(e.span)
        if len(items) != 1:
            self.error("E300", "a tuple can only be tested against a literal set of tuples", e.span)
            return self.bad(e.span)
        x = items[0]
        if fs.kind == "enum":
            if not (x.ty.kind == "enum" and x.ty.enum == fs.name):
                self.error("E300", f"{x.ty} is never an element of '{fs.name}'", e.span)
                return self.bad(e.span)
            return ir.Lit(True, BOOL, e.span)
        if fs.kind == "range":
            if not x.ty.numeric:
                self.error("E300", f"cannot test {x.ty} against an integer range", e.span)
                return self.bad(e.span)
            return self.fold(ir.InRange(x, fs.lo, fs.lo + fs.size - 1, span=e.span))
        return self.fold(ir.InValues((x,), frozenset((v,) for v in fs.elements), span=e.span))

    def aggregate(self, e: ast.Aggregate, scope) -> ir.Node:
        fs, members = self.binder_elements(ast.Binder(e.var, e.domain, e.domain.span), scope)
        if fs is None:
            return self.bad(e.span)
        bodies = []
        for _label, lit in members:
            b = self._expr(e.body, scope.child({e.var: lit}))
            if b.ty is ERROR:
                return self.bad(e.span)
            bodies.append(b)
        kind = e.kind
        if kind in ("exists", "forall", "count"):
            for b in bodies:
                if b.ty.kind != "bool":
                    self.error("E300", f"the body of '{kind}' must be a bool, not {b.ty}", e.body.span)
                    return self.bad(e.span)
            if kind == "exists":
                return self.fold(ir.Or(tuple(bodies), span=e.span))
            if kind == "forall":
                return self.fold(ir.And(tuple(bodies), span=e.span))
            terms = [self.fold(ir.If(b, ir.Lit(1, INT), ir.Lit(0, INT), INT, e.span)) for b in bodies]
            return self._sum(terms, INT, e.span)
        for b in bodies:
            if not b.ty.numeric:
                self.error("E300", f"the body of '{kind}' must be a number, not {b.ty}", e.body.span)
                return self.bad(e.span)
        ty = REAL if any(b.ty.kind == "real" for b in bodies) else INT
        if kind == "sum":
            return self._sum(bodies, ty, e.span)
        if not bodies:
            self.error("E411", f"'{kind}' over an empty set", e.span)
            return self.bad(e.span)
        return self.fold(ir.Fn(kind, tuple(bodies), ty, e.span))

    def _sum(self, terms, ty, span):
        consts = [t for t in terms if isinstance(t, ir.Lit)]
        rest = [t for t in terms if not isinstance(t, ir.Lit)]
        total = sum(t.value for t in consts) if consts else 0
        acc = None
        for t in rest:
            acc = t if acc is None else ir.Bin("+", acc, t, ty, span)
        if acc is None:
            return ir.Lit(float(total) if ty.kind == "real" else int(total), ty, span)
        if total != 0:
            acc = ir.Bin("+", acc, ir.Lit(float(total) if ty.kind == "real" else int(total), ty), ty, span)
        return acc


def _kind_name(kind: str) -> str:
    return {"param": "parameter", "scalar": "constant", "table": "table", "set": "set", "element": "set element",
            "state": "state component", "family": "state family", "formula": "formula"}.get(kind, kind)


def _shown_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (shorter, and stable across checkouts)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(path)


def _src(text: str, span: Span) -> str:
    lines = text.splitlines()
    if span.line == span.end_line and 1 <= span.line <= len(lines):
        return lines[span.line - 1][span.column - 1: span.end_column - 1]
    return "this"


def _dtype(ty: Ty):
    if ty.kind == "bool":
        return np.bool_
    if ty.kind == "real":
        return np.float64
    return np.int64


def resolve(model: ast.Model, params: Optional[dict] = None, base_dir: Optional[Path] = None) -> ir.ModelIR:
    """Check a parsed model and turn it into IR.

    Parameters
    ----------
    model:
        The AST from :func:`mdpdsl.parse.parse`.
    params:
        Parameter overrides, name -> value (strings are parsed by the
        parameter's declared type, as on the command line).
    base_dir:
        Directory for relative data-file paths (default: the model file's).

    Raises
    ------
    MdpdslError
        Listing every semantic error found.
    """
    if base_dir is None:
        base_dir = Path(model.path).resolve().parent if model.path not in ("<string>", "") else Path.cwd()
    return Resolver(model, params, base_dir).run()
