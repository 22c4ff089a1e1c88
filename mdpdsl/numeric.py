"""The numeric rules: integers are 64-bit and checked, reals are finite 64-bit floats.

Every value a model computes is either a 64-bit integer or a finite real.
An arithmetic result beyond that is an error (``E407``), never a wrapped
integer or an infinity:

- constants are computed exactly, with Python integers, when the resolver
  folds them (:func:`exact_int`, :func:`constant_problem`);
- a state-dependent result is checked on the arrays the lowering evaluates
  (:func:`overflow_mask`), where a static analysis (:class:`Bounds`) cannot
  show that it stays in range.  Most expressions -- ``x + 1`` over a
  component's domain, a table lookup times a constant -- are shown safe
  from the ranges of their operands, so they cost nothing at run time.

The inputs are within these rules already: integer literals, parameters and
table entries beyond 64 bits and non-finite reals are refused where they
are read.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, Optional

import numpy as np

from . import ir

__all__ = ["INT_MIN", "INT_MAX", "REAL_LIMIT", "PROB_TOLERANCE", "int_fits", "exact_int", "constant_problem", "Bounds",
           "Unchecked",
           "ARITHMETIC_FUNCTIONS", "overflow_mask", "step_overflow_mask"]

INT_MIN, INT_MAX = -(2**63), 2**63 - 1
#: Statically, a real bounded by this in magnitude is far from overflowing (64-bit floats reach ~1.8e308).
REAL_LIMIT = 1e300
#: Probabilities are exact to this: outcome probabilities must sum to 1 within it, and one within it
#: below 0 or above 1 (rounding, as in 0.3 - 3 * 0.1) is taken as 0 or 1.
PROB_TOLERANCE = 1e-9
#: Builtins whose result may leave the numeric range (``floor(1e300)`` is no 64-bit integer).
ARITHMETIC_FUNCTIONS = frozenset({"abs", "floor", "ceil", "round"})

Interval = Optional[tuple]


def int_fits(value: int) -> bool:
    """Whether a Python integer is a 64-bit integer."""
    return INT_MIN <= value <= INT_MAX


# ---------------------------------------------------------------- constants


def exact_int(op: str, a: int, b: int) -> Optional[int]:
    """``a op b`` exactly on Python integers (``None`` for ``^`` results too large to compute: they overflow anyway).

    ``op`` is one of ``+ - * // % ^`` (``b`` non-zero for ``//`` and ``%``, non-negative for ``^``).
    """
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "//":
        return a // b
    if op == "%":
        return a % b
    if op == "^":
        if abs(a) >= 2 and b > 64:
            return None
        return a ** b
    raise ValueError(op)


def constant_problem(node: ir.Node) -> Optional[str]:
    """Why the integer value of ``node`` (whose operands are literals) is out of range, or ``None``.

    Recomputed exactly with Python integers, since numpy's result wraps
    around past 64 bits.
    """
    if node.ty.kind != "int":
        return None
    exact = _exact_constant(node)
    if exact is None or INT_MIN <= exact <= INT_MAX:
        return None
    if exact is _TOO_LARGE:
        return f"integer overflow: the value is beyond 64-bit integers (at most {INT_MAX})"
    return f"integer overflow: the value is {exact}, beyond 64-bit integers (at most {INT_MAX})"


#: The value of a power too large to compute (``2^100000``): certainly beyond 64 bits.
_TOO_LARGE = 2**64


def _exact_constant(node: ir.Node) -> Optional[int]:
    """The exact integer value of an int node whose operands are literals (``None``: not integer arithmetic)."""
    t = type(node)
    if t is ir.Bin:
        a, b = node.left, node.right
        if not (type(a) is ir.Lit and type(b) is ir.Lit and a.ty.kind == "int" and b.ty.kind == "int"):
            return None
        x, y, op = int(a.value), int(b.value), node.op
        if op == "+":  # the common cases first, inline (this runs for every folded integer)
            return x + y
        if op == "-":
            return x - y
        if op == "*":
            return x * y
        if op == "^" and abs(x) >= 2 and y > 64:
            return _TOO_LARGE
        return exact_int(op, x, y) if op != "/" else None
    if t is ir.Un:
        a = node.operand
        return -int(a.value) if node.op == "neg" and type(a) is ir.Lit and a.ty.kind == "int" else None
    if t is ir.Fn and node.name in ARITHMETIC_FUNCTIONS and type(node.args[0]) is ir.Lit:
        arg = node.args[0]
        if arg.ty.kind == "int":
            return abs(int(arg.value)) if node.name == "abs" else int(arg.value)
        v = float(arg.value)
        if node.name == "abs" or not math.isfinite(v):
            return None
        return {"floor": math.floor, "ceil": math.ceil, "round": round}[node.name](v)
    return None


# ---------------------------------------------------------------- static bounds


class Bounds:
    """Static value ranges of IR expressions, to skip run-time checks that cannot fail.

    ``of(node)`` is ``(lo, hi)`` (Python numbers) bounding every value the
    node takes, or ``None`` when it cannot be shown to stay within the
    numeric range (unknown operands, a divisor range containing 0, or a bound
    beyond it).  Memoised per node.

    Parameters
    ----------
    tables:
        The model's tables (their entries bound lookups).
    comp_range:
        ``cid -> (lo, hi)`` of a component's values, or ``None`` if unknown.
    """

    def __init__(self, tables: Mapping[str, ir.Table], comp_range: Optional[Callable[[int], Interval]] = None):
        self.tables = tables
        self.comp_range = comp_range
        self._memo: dict = {}
        self._table_range: dict = {}
        self._needs: dict = {}

    def needs_check(self, node: ir.Node) -> bool:
        """Whether ``node``'s own arithmetic may leave the numeric range (then it is checked on the evaluated arrays)."""
        got = self._needs.get(node)
        if got is None:
            got = is_arithmetic(node) and self.of(node) is None
            self._needs[node] = got
        return got

    def of(self, node: ir.Node) -> Interval:
        try:
            return self._memo[node]
        except KeyError:
            pass
        got = self._compute(node)
        if got is not None:
            lo, hi = got
            if node.ty.kind == "real":
                try:
                    lo, hi = float(lo), float(hi)
                except OverflowError:
                    got = None
                else:
                    got = (lo, hi) if -REAL_LIMIT <= lo and hi <= REAL_LIMIT else None
            elif not (int_fits(lo) and int_fits(hi)):
                got = None
        self._memo[node] = got
        return got

    def _compute(self, node: ir.Node) -> Interval:
        t = type(node)
        if t is ir.Lit:
            return (node.value, node.value) if node.ty.kind in ("int", "real") else None
        if t is ir.Comp:
            return self.comp_range(node.cid) if self.comp_range is not None else None
        if t is ir.FamilyVar:  # an outcome family's variable takes its set's values
            values = node.values
            if node.ty.kind in ("int", "real") and values and all(
                    isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
                    for v in values):
                return (min(values), max(values))
            return None
        if t is ir.Lookup:
            return self.table_range(node.table)
        if t is ir.Select:
            return _union([self.of(o) for o in node.options])
        if t is ir.If:
            return _union([self.of(node.then), self.of(node.orelse)])
        if t is ir.Cases:
            return _union([self.of(v) for v in node.values] + [self.of(node.default)])
        if t is ir.Un:
            a = self.of(node.operand)
            return None if a is None or node.op != "neg" else (-a[1], -a[0])
        if t is ir.Bin:
            return binary_bounds(node.op, self.of(node.left), self.of(node.right), node.ty, node.right)
        if t is ir.Sum or t is ir.Product:
            return self._chain(node)
        if t is ir.Fn:
            return function_bounds(node.name, [self.of(a) for a in node.args])
        return None

    def _chain(self, node) -> Interval:
        tys = node.step_types()
        acc = self.of(node.items[0])
        for op, item, ty in zip(node.ops, node.items[1:], tys[1:], strict=True):
            acc = _in_range(binary_bounds(op, acc, self.of(item), ty, item), ty)
            if acc is None:
                return None
        return acc

    def table_range(self, name: str) -> Interval:
        got = self._table_range.get(name, False)
        if got is False:
            table = self.tables.get(name)
            got = None
            if table is not None and table.ty.kind in ("int", "real") and table.array.size:
                lo, hi = table.array.min().item(), table.array.max().item()
                got = (lo, hi) if not (isinstance(lo, float) and not (math.isfinite(lo) and math.isfinite(hi))) else None
            self._table_range[name] = got
        return got


class Unchecked(Bounds):
    """Bounds that check nothing: for callers that check results themselves (constant folding does, exactly)."""

    def __init__(self):
        super().__init__({})

    def needs_check(self, node: ir.Node) -> bool:
        return False


def is_arithmetic(node: ir.Node) -> bool:
    """Whether ``node`` computes a number that could leave the numeric range (arithmetic, ``abs``, ``floor``, ...)."""
    t = type(node)
    if t is ir.Bin or t is ir.Sum or t is ir.Product:
        return True
    if t is ir.Un:
        return node.op == "neg"
    return t is ir.Fn and node.name in ARITHMETIC_FUNCTIONS


def _in_range(iv: Interval, ty: ir.Ty) -> Interval:
    if iv is None:
        return None
    lo, hi = iv
    if ty.kind == "int":
        return iv if int_fits(lo) and int_fits(hi) else None
    try:
        lo, hi = float(lo), float(hi)
    except OverflowError:
        return None
    return (lo, hi) if -REAL_LIMIT <= lo and hi <= REAL_LIMIT else None


def _union(ivs: list) -> Interval:
    if not ivs or any(iv is None for iv in ivs):
        return None
    return min(iv[0] for iv in ivs), max(iv[1] for iv in ivs)


def _corners(f, a: tuple, b: tuple) -> tuple:
    vals = [f(x, y) for x in a for y in b]
    return min(vals), max(vals)


def binary_bounds(op: str, a: Interval, b: Interval, ty: ir.Ty, right: Optional[ir.Node] = None) -> Interval:
    """Bounds of ``a op b`` for a result of type ``ty`` (``right``: the right operand, for a constant exponent)."""
    if a is None or b is None:
        return None
    real = ty.kind == "real"
    if real:
        a, b = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
    if op == "+":
        return a[0] + b[0], a[1] + b[1]
    if op == "-":
        return a[0] - b[1], a[1] - b[0]
    if op == "*":
        return _corners(lambda x, y: x * y, a, b)
    if op == "/":
        if b[0] <= 0 <= b[1]:
            return None
        return _corners(lambda x, y: x / y, a, b)
    if op == "//":
        if not real:  # |a // b| <= |a| for |b| >= 1; INT_MIN // -1 is the one overflow
            m = max(abs(a[0]), abs(a[1]))
            return -m, m
        if b[0] <= 0 <= b[1]:
            return None
        lo, hi = _corners(lambda x, y: x / y, a, b)
        return math.floor(lo), math.ceil(hi)
    if op == "%":  # the result has the divisor's sign and is smaller in magnitude
        m = max(abs(b[0]), abs(b[1]))
        return -m, m
    if op == "^":
        return _power_bounds(a, b, real, right)
    return None


def _power_bounds(a: tuple, b: tuple, real: bool, right: Optional[ir.Node]) -> Interval:
    if not real:
        if not (isinstance(right, ir.Lit) and right.ty.kind == "int" and right.value >= 0):
            return None
        k = int(right.value)
        if max(abs(a[0]), abs(a[1])) >= 2 and k > 64:
            return None
        vals = [a[0] ** k, a[1] ** k] + ([0] if a[0] <= 0 <= a[1] else [])
        return min(vals), max(vals)
    if a[0] <= 0:  # a negative base is a fault of its own, 0 ^ negative a division by zero
        return None
    try:
        return _corners(lambda x, y: x ** y, a, b)
    except OverflowError:
        return None


def function_bounds(name: str, args: list) -> Interval:
    """Bounds of a builtin's result from its arguments' bounds."""
    if any(a is None for a in args) or not args:
        return None
    a = args[0]
    if name == "min":
        return min(x[0] for x in args), min(x[1] for x in args)
    if name == "max":
        return max(x[0] for x in args), max(x[1] for x in args)
    if name == "abs":
        lo = 0 if a[0] <= 0 <= a[1] else min(abs(a[0]), abs(a[1]))
        return lo, max(abs(a[0]), abs(a[1]))
    if name == "sqrt":
        return math.sqrt(max(a[0], 0)), math.sqrt(max(a[1], 0))
    if name in ("floor", "ceil", "round"):
        return math.floor(a[0]), math.ceil(a[1])
    if name == "real":
        return float(a[0]), float(a[1])
    return None


# ---------------------------------------------------------------- run-time checks


def overflow_mask(node: ir.Node, operands: list, result) -> np.ndarray:
    """Where ``node``'s result (given its operands' values) leaves the numeric range (a boolean array).

    For integers: wrapped sums, differences, products, powers, negations and
    ``abs`` of the smallest integer, ``INT_MIN div -1``, and ``floor``/``ceil``/
    ``round`` of a real beyond 64 bits (or not finite); for reals: a result
    that is not finite.
    """
    t = type(node)
    with np.errstate(all="ignore"):
        if node.ty.kind == "real":
            return ~np.isfinite(np.asarray(result, dtype=np.float64))
        if t is ir.Un or (t is ir.Fn and node.name == "abs"):
            return np.asarray(operands[0]) == INT_MIN
        if t is ir.Fn:  # floor, ceil, round: a real argument must land within 64 bits
            arg = np.asarray(operands[0])
            if arg.dtype.kind != "f":
                return np.zeros(arg.shape, dtype=np.bool_)
            f = {"floor": np.floor, "ceil": np.ceil, "round": np.round}[node.name](arg)
            return ~np.isfinite(f) | (f >= 2.0**63) | (f < -(2.0**63))
        return step_overflow_mask(node.op, operands[0], operands[1], result, node.ty)


def step_overflow_mask(op: str, a, b, result, ty: ir.Ty) -> np.ndarray:
    """Where ``result = a op b`` (computed in int64, or as a real of type ``ty``) is out of range."""
    with np.errstate(all="ignore"):
        if ty.kind == "real":
            return ~np.isfinite(np.asarray(result, dtype=np.float64))
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        r = np.asarray(result, dtype=np.int64)
        if op == "+":
            return ((a ^ r) & (b ^ r)) < 0
        if op == "-":
            return ((a ^ b) & (a ^ r)) < 0
        if op == "*":
            # Exact: with no overflow r // a == b; a wrapped product never passes (|a| < 2**64).
            nonzero = a != 0
            q = r // np.where(nonzero, a, 1)
            return nonzero & ((q != b) | ((a == -1) & (b == INT_MIN)))
        if op == "//":
            return (a == INT_MIN) & (b == -1)
        if op == "^":
            return _power_overflow(a, b)
        return np.zeros(np.broadcast(a, b).shape, dtype=np.bool_)


def _power_overflow(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where ``a ** b`` (``b >= 0``) is beyond 64 bits: a float estimate, exact Python arithmetic where it is close."""
    est = np.power(np.abs(a).astype(np.float64), b.astype(np.float64))
    sure = est >= 2.0**64
    close = (est >= 2.0**62) & ~sure
    if close.any():
        aa, bb, cl = np.broadcast_arrays(a, b, close)
        out = np.array(np.broadcast_to(sure, cl.shape))
        for i in np.flatnonzero(cl.reshape(-1)):
            out.reshape(-1)[i] = not int_fits(int(aa.reshape(-1)[i]) ** int(bb.reshape(-1)[i]))
        return out
    return sure
