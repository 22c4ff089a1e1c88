"""Digests of everything the compiler builds and reports (not a test, not timed).

    python bench/build_fingerprint.py > fingerprint.txt

For the shipped examples (small parameters) it prints one SHA-256 per build:
full, reachable-only, clock layers (``iter_layers``), fixed-width layers
(``Lowering.dense_layer``), ``clock_successors`` and the initial codes; every
array with its dtype and shape.  For every golden error case and a set of
model errors below it prints the rendered diagnostics of a full build, a
reachable build, ``validate`` and a layer-by-layer build.  Run it in two
checkouts and ``diff`` the outputs: a refactoring of the lowering must leave
every line unchanged.
"""

from __future__ import annotations

import hashlib
import re
import shlex
import sys
from pathlib import Path

import numpy as np

import mdpdsl
from mdpdsl.errors import MdpdslError, render
from mdpdsl.lower import DEFAULT_MAX_STATES, Lowering, compile_ir, iter_layers, validate

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
GOLDEN = ROOT / "tests" / "golden"

MODELS = [
    ("rover_visit.mdp", {}),
    ("rover_visit.mdp", {"N": 6, "T": 9, "K": 2}),
    ("rover_measure.mdp", {}),
    ("rover_measure_drill.mdp", {"N": 6, "T": 8}),
    ("rover_targets.mdp", {"N": 8, "TARGETS": 3}),
    ("slippery_grid.mdp", {}),
    ("forest.mdp", {}),
    ("puterman.mdp", {}),
]

_HEAD = "mdp m\ndiscount 0.9\n"
ERRORS = {
    "update_range": _HEAD + "state x : 0..3\naction go : x' = x + 1\n",
    "update_enum": _HEAD + "state m : {a, b}\nstate x : 0..2\naction go : x' = x + 1, m' = if x == 1 then b else a\n",
    "update_bool_clock": _HEAD + "state t : 0..3 clock\nstate f : bool\nterminal when t == 3\naction go : t' = t, f' = not f\n",
    "clock_not_increasing": _HEAD + "state t : 0..3 clock\nstate x : 0..1\nterminal when t == 3\n"
                            "action go : t' = t + 1 - x\n",
    "prob_range": _HEAD + "state x : 0..3\nterminal when x == 3\naction go : 1.5 - x / 2.0 : x' = x + 1 | x / 2.0 - 0.5 : skip\n",
    "prob_sum": _HEAD + "state x : 0..3\nterminal when x == 3\naction go : 0.5 : x' = x + 1 | 0.4 + x / 10.0 : skip\n",
    "prob_fault": _HEAD + "state x : 0..3\nterminal when x == 3\naction go : 1 / (x + 1) : x' = x + 1 | 1 - 1 / (x - 1) : skip\n",
    "update_fault": _HEAD + "state x : 0..3\nterminal when x == 3\naction go : x' = min(3, floor(6 / x))\n",
    "terminal_fault": _HEAD + "state x : 0..3\nterminal when 1 / (x - 2) > 0\naction go : x' = min(3, x + 1)\n",
    "init_fault": _HEAD + "state x : 0..3\ninit when 1 / (x - 1) > 0\naction go : x' = min(3, x + 1)\n",
    "enum_example": _HEAD + "state m : {a, b} init b\nstate f : bool init true\nstate x : 0..3\n"
                    "action go when m == b and f : x' = x + 1\n",
    "stuck": _HEAD + "state x : 0..3\nterminal when x == 0\naction go when x < 2 : x' = x - 1\n",
    "division": _HEAD + "state x : -2..2\nterminal when x == 2\naction go : x' = min(2, x + 1)\nreward r : 1 / x\n",
    "table_index": _HEAD + "const c[0..2] = [1, 2, 3]\nstate x : 0..4\nterminal when x == 4\n"
                   "action go when c[x] > 0 : x' = x + 1\n",
    "init_empty": _HEAD + "state x : 0..3 init 1\ninit when x == 2\naction go : x' = x\n",
    "discount_one": "mdp m\ndiscount 1\nstate x : 0..3\nterminal when x == 3\naction go : x' = min(3, x + 1)\n"
                    "action stay : x' = x\n",
    "guard_fault": _HEAD + "state x : 0..3\nterminal when x == 3\naction go when 4 / (x - 1) > 0 : x' = x + 1\n"
                   "action back : x' = 3\n",
}


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"None")
            continue
        a = np.asarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def model_digest(m) -> str:
    parts = [m.P.indptr, m.P.indices, m.P.data, np.asarray(m.P.shape), m.R, m.mask, m.terminal, m.init_index,
             m.init_prob, m.layers, m.codec.codes]
    parts += [m.reward_parts[n] for n in m.reward_parts.names]
    return digest(*parts)


def fingerprint_model(name: str, params: dict) -> list[str]:
    mir = mdpdsl.check_file(EXAMPLES / name, params)
    label = f"{name} {params}"
    out = [f"{label} full {model_digest(compile_ir(mir, max_states=None))}",
           f"{label} reachable {model_digest(compile_ir(mir, reachable=True, max_states=None))}"]
    low = Lowering(mir)
    out.append(f"{label} initial {digest(low.initial_codes())}")
    if mir.clock is None:
        return out
    layers = [digest(lay.P.indptr, lay.P.indices, lay.P.data, lay.R, lay.mask, lay.terminal,
                     *[np.asarray(x) for per in lay.parts.values() for x in per if x is not None])
              for lay in iter_layers(mir)]
    out.append(f"{label} layers {digest(np.frombuffer(''.join(layers).encode(), dtype=np.uint8))}")
    dense = [digest(d.cols, d.probs, d.entries, d.R, d.mask, d.terminal)
             for d in (low.dense_layer(lo, hi) for lo, hi in low.block_ranges())]
    out.append(f"{label} dense {digest(np.frombuffer(''.join(dense).encode(), dtype=np.uint8))}")
    succ = [digest(low.clock_successors(t)) for t in range(low.shape[0])]
    out.append(f"{label} clock_successors {digest(np.frombuffer(''.join(succ).encode(), dtype=np.uint8))}")
    return out


def diagnostics(label: str, text: str, path: str, params: dict, max_states) -> list[str]:
    def attempt(what, fn):
        try:
            fn()
            return f"{label} {what}: ok"
        except MdpdslError as exc:
            return f"{label} {what}:\n" + render(exc.diagnostics, exc.sources)

    try:
        mir = mdpdsl.check(text, path=path, params=params)
    except MdpdslError as exc:
        return [f"{label} check:\n" + render(exc.diagnostics, exc.sources)]
    out = [attempt("full", lambda: compile_ir(mir, max_states=max_states)),
           attempt("reachable", lambda: compile_ir(mir, reachable=True, max_states=max_states)),
           attempt("validate", lambda: validate(mir, max_states=max_states))]
    if mir.clock is not None:
        out.append(attempt("layers", lambda: list(iter_layers(mir))))
    return out


def golden_cases() -> list[tuple[str, str, str, dict, object]]:
    cases = []
    for case in sorted(GOLDEN.glob("*.mdp")):
        text = case.read_text(encoding="utf-8")
        args = shlex.split(re.sub(r"^//\s*run:\s*mdpdsl\s+", "", text.splitlines()[0]))
        params, max_states = {}, DEFAULT_MAX_STATES
        for flag, value in zip(args, args[1:], strict=False):  # consecutive pairs
            if flag == "-p":
                k, v = value.split("=", 1)
                params[k] = v
            elif flag == "--max-states":
                max_states = int(value)
        cases.append((case.name, text, str(case.relative_to(ROOT)), params, max_states))
    return cases


def main() -> None:
    for name, params in MODELS:
        for line in fingerprint_model(name, params):
            print(line)
    for label, text in ERRORS.items():
        for line in diagnostics(label, text, f"{label}.mdp", {}, DEFAULT_MAX_STATES):
            print(line)
    for label, text, path, params, max_states in golden_cases():
        for line in diagnostics(label, text, path, params, max_states):
            print(line)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
