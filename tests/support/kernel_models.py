"""Random small models for the kernel tests: hypothesis strategies that write ``.mdp`` text.

The models mix every construct the kernel generator translates — arithmetic
(``div``, ``%``, ``^``, ``/``), ``min``/``max``/``abs``/``sqrt``/``floor``/
``round``/``real``, ``if``, ``and``/``or``/``not``, comparisons, membership
in ranges and literal sets, table lookups, state-family members chosen by a
state-dependent index, enumerations, guards, state-dependent probabilities,
reward terms on some actions, ``action == NAME`` in rewards, terminal
conditions and an optional clock — and they are deliberately allowed to be
wrong: updates that leave their domain, divisions by zero, table indices out
of range, probabilities that do not sum to one, states without an action.
"""

from __future__ import annotations

from hypothesis import strategies as st

N = 3  # x, y in 0..N
H = 3  # the clock's last value


def _int_atoms(clocked: bool):
    names = ["x", "y", "0", "1", "2", "3", "N"] + (["t"] if clocked else [])
    return st.sampled_from(names)


def int_expr(clocked: bool, depth: int = 2):
    atoms = _int_atoms(clocked)
    if depth <= 0:
        return atoms
    sub = int_expr(clocked, depth - 1)
    return st.one_of(
        atoms,
        st.tuples(sub, st.sampled_from(["+", "-", "*"]), sub).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        st.tuples(sub, st.sampled_from(["div", "%"]), sub).map(lambda t: f"({t[0]} {t[1]} (1 + abs({t[2]})))"),
        st.tuples(sub, st.sampled_from(["div", "%"]), sub).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        st.tuples(st.sampled_from(["min", "max"]), sub, sub).map(lambda t: f"{t[0]}({t[1]}, {t[2]})"),
        sub.map(lambda a: f"abs({a} - 2)"),
        st.tuples(bool_expr(clocked, depth - 1), sub, sub).map(lambda t: f"(if {t[0]} then {t[1]} else {t[2]})"),
        sub.map(lambda a: f"tab[{a}]"),
        sub.map(lambda a: f"fam[{a}]"),
        st.tuples(sub, st.sampled_from(["0", "1", "2", "3"])).map(lambda t: f"({t[0]}) ^ {t[1]}"),
        real_expr(clocked, depth - 1).map(lambda r: f"floor({r})"),
        real_expr(clocked, depth - 1).map(lambda r: f"round({r})"),
    )


def real_expr(clocked: bool, depth: int = 1):
    ints = int_expr(clocked, depth) if depth > 0 else _int_atoms(clocked)
    return st.one_of(
        st.sampled_from(["0.5", "1.25", "-0.75", "2.0"]),
        ints.map(lambda a: f"real({a})"),
        st.tuples(ints, ints).map(lambda t: f"({t[0]} / {t[1]})"),
        ints.map(lambda a: f"sqrt({a})"),
        st.tuples(ints, ints).map(lambda t: f"(real({t[0]}) ^ ({t[1]} - 1))"),
        st.tuples(ints, st.sampled_from(["0.5", "1.5"])).map(lambda t: f"min(real({t[0]}), {t[1]})"),
    )


def bool_expr(clocked: bool, depth: int = 1):
    ints = int_expr(clocked, depth - 1) if depth > 0 else _int_atoms(clocked)
    atoms = st.one_of(
        st.sampled_from(["b", "not b", "e == p", "e != q", "x in {1, 3}", "(x, y) in {(0, 1), (2, 2), (3, 0)}",
                         "y in 1..2", "true", "false", "ok[e]"]),
        st.tuples(ints, st.sampled_from(["==", "!=", "<", "<=", ">", ">="]), ints).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
    )
    if depth <= 0:
        return atoms
    sub = bool_expr(clocked, depth - 1)
    return st.one_of(
        atoms,
        st.tuples(sub, st.sampled_from(["and", "or"]), sub).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        sub.map(lambda a: f"(not {a})"),
        st.tuples(ints, ints).map(lambda t: f"({t[0]} != 0 and {t[1]} div {t[0]} > 0)"),
    )


def _update(clocked: bool):
    ints = int_expr(clocked, 1)
    return st.one_of(
        ints.map(lambda a: f"x' = min(max({a}, 0), N)"),
        ints.map(lambda a: f"y' = {a}"),  # may leave the domain: E400
        bool_expr(clocked, 1).map(lambda c: f"b' = {c}"),
        st.sampled_from(["e' = q", "e' = if b then r else p", "fam[1]' = min(fam[1] + 1, 2)"]),
    )


def _prob(clocked: bool):
    return st.one_of(
        st.sampled_from([("0.25", "0.75"), ("0.5", "0.5"), ("1/3", "2/3")]),
        bool_expr(clocked, 1).map(lambda c: (f"(if {c} then 0.25 else 0.5)", f"1 - (if {c} then 0.25 else 0.5)")),
        st.sampled_from([("x / 4", "1 - x / 4"), ("0.5", "0.25"), ("y / 2", "0.5")]),  # may fail E401/E402
    )


@st.composite
def action(draw, name: str, clocked: bool):
    guard = draw(st.one_of(st.none(), bool_expr(clocked, 1)))
    tick = ["t' = t + 1"] if clocked else []
    head = f"action {name}" + (f" when {guard}" if guard else "")
    if draw(st.booleans()):
        ups = draw(st.lists(_update(clocked), min_size=1, max_size=2, unique_by=lambda u: u.split("'")[0]))
        return f"{head} : " + ", ".join(ups + tick)
    p, q = draw(_prob(clocked))
    a = draw(st.lists(_update(clocked), min_size=1, max_size=2, unique_by=lambda u: u.split("'")[0]))
    b = draw(st.lists(_update(clocked), min_size=0, max_size=1))
    second = ", ".join(b + tick) if (b or tick) else "skip"
    return f"{head} : {p} : " + ", ".join(a + tick) + f" | {q} : {second}"


@st.composite
def models(draw) -> str:
    """The text of a small random model (clocked or not)."""
    clocked = draw(st.booleans())
    lines = [
        "mdp generated", f"discount {draw(st.sampled_from(['0.9', '0.5', '0.95']))}", f"param N = {N}",
        "set E = {p, q, r}",
        "const tab[0..{}] = [{}]".format(*draw(st.sampled_from([(N, "1, 0, 2, 3"), (N + 2, "0, 2, 1, 3, 3, 1")]))),
        "const ok[E] = {p: true, q: false, r: true}",
        "state x : 0..N init 0..1", "state y : 0..N init 0", "state b : bool init false", "state e : E init p",
        "state fam[k in 1..2] : 0..2 init 0",
    ]
    if draw(st.booleans()):
        lines[-1] = "state fam[k in 0..3] : 0..2 init 0"  # then fam[x] and fam[y] never leave the family
    if clocked:
        lines.append(f"state t : 0..{H} clock init 0")
    names = ["go", "stay", "jump"][:draw(st.integers(1, 3))]
    for name in names:
        lines.append(draw(action(name, clocked)))
    if not clocked and draw(st.booleans()):
        lines.append("action rest : skip")
    lines.append(f"reward r1 : {draw(st.one_of(int_expr(clocked, 1), real_expr(clocked, 1)))}")
    lines.append(f"reward r2 : {draw(real_expr(clocked, 1))} when {draw(bool_expr(clocked, 1))} on {names[0]}")
    lines.append(f"reward r3 : (if action == {names[-1]} then 2 else 1) * x")
    term = draw(st.one_of(st.none(), bool_expr(clocked, 1)))
    if clocked:
        term = f"t == {H}" + (f" or {term}" if term else "")
    if term:
        lines.append(f"terminal when {term}")
    return "\n".join(lines) + "\n"
