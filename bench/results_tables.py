"""The tables of docs/results.md, generated from a reproduction run and the reference's recorded numbers.

    .venv/bin/python bench/results_tables.py [RESULTS]          # all tables (default RESULTS: docs/results)
    .venv/bin/python bench/results_tables.py [RESULTS] claims   # one table
    .venv/bin/python bench/results_tables.py --update docs/results.md [RESULTS]   # rewrite the page's tables

RESULTS is a folder written by bench/reproduce_paper.sh (docs/results holds the run the page reports,
copied there by bench/publish_results.sh).  The reference's numbers come from
bench/reference_numbers.json (transcribed from shared/reference/semantics.md section 6).  Apart from
those, every number printed here is read from RESULTS, except the table "exp2-episodes", which also
runs the reference bookkeeping (ReferenceBiLevel, cap 200) from the two starts of the paper's figure.
tests/docs/test_results_doc.py checks that every table in docs/results.md is what this script prints.
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REF = json.loads((ROOT / "bench" / "reference_numbers.json").read_text())


def load(results: Path, sub: str) -> list[dict]:
    rows = []
    with open(results / sub / "results.csv", newline="") as f:
        for r in csv.DictReader(f):
            rows.append({k: _num(v) for k, v in r.items()})
    return rows


def summary(results: Path, sub: str) -> dict:
    return json.loads((results / sub / "summary.json").read_text())


def _num(v):
    if v in (None, ""):
        return None
    for t in (int, float):
        try:
            return t(v)
        except ValueError:
            pass
    return v


def t3(x) -> str:
    """A time with 3 significant digits."""
    if x is None:
        return "–"
    return f"{x:.3g}" if x >= 1e-3 else f"{x:.2e}"


def r2(x) -> str:
    return "–" if x is None else f"{x:.2f}"


def tspread(row) -> str:
    """Median time and, when it was timed more than once, the range of the repeats."""
    t = t3(row["compute_seconds"])
    if (row.get("repeats") or 1) > 1 and row.get("compute_seconds_min") is not None:
        t += f" ({t3(row['compute_seconds_min'])}–{t3(row['compute_seconds_max'])})"
    return t


def mse(row) -> str:
    return f"{row['mean']:.2f} ± {row['stderr']:.2f} ({row['std']:.1f})"


def by(rows, solver):
    return {r["cap"]: r for r in rows if r["solver"] == solver}


def converged(rows, solver):
    """Rows of ``solver`` whose solve stopped on its tolerance before the cap."""
    return [r for r in rows if r["solver"] == solver and r["iterations"] is not None and r["iterations"] < r["cap"]]


def med(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# ---------------------------------------------------------------- tables


def t_exp1(res):
    rows = load(res, "exp1")
    ref = REF["exp1"]
    out = []
    for s in ("vi", "bl_vi", "bl_vi_ref", "qlearning", "sarsa"):
        ours = by(rows, s)
        rs = ref.get(s if s != "bl_vi_ref" else "bl_vi")
        caps = sorted(set(ours) | (set(rs["caps"]) if rs and s != "bl_vi_ref" else set()))
        for c in caps:
            if rs and s != "bl_vi_ref" and c in rs["caps"]:
                i = rs["caps"].index(c)
                rt, rm = t3(rs["time"][i]), f"{rs['mu'][i]:.2f} ({rs['sigma'][i]:.1f}), n={rs['n']}"
            else:
                rt, rm = "", ""
            o = ours.get(c)
            out.append([f"`{s}`", c, rt, rm, t3(o["compute_seconds"]) if o else "", o["iterations"] if o else "",
                        mse(o) if o else "", r2(o["exact_value"]) if o else ""])
    return table(["solver", "cap", "reference time (s)", "reference μ (σ)", "our time (s)", "our sweeps / episodes",
                  "our mean ± s.e. (σ)", "our exact value"], out)


def t_ref_bookkeeping(res, sub_now, sub_old, ref_key, old_label):
    now = by(load(res, sub_now), "bl_vi_ref")
    old = by(load(res, sub_old), "bl_vi_ref") if sub_old else {}
    rs = REF[ref_key]["bl_vi"]
    out = []
    for c in sorted(set(now) | set(rs["caps"])):
        i = rs["caps"].index(c) if c in rs["caps"] else None
        mu = rs.get("mu") or rs.get("mu_printed")
        row = [c, t3(rs["time"][i]) if i is not None else "", f"{mu[i]:.2f} ({rs['sigma'][i]:.1f})" if i is not None else ""]
        if "mu_stored" in rs:
            row.append(f"{rs['mu_stored'][i]:.2f}" if i is not None else "")
        o = now.get(c)
        row += [t3(o["compute_seconds"]) if o else "", mse(o) if o else "", r2(o["exact_value"]) if o else ""]
        if sub_old:
            o2 = old.get(c)
            row += [f"{mse(o2)}; exact {r2(o2['exact_value'])}" if o2 else ""]
        out.append(row)
    head = ["cap", "reference time (s)", "reference μ (σ)" + (" printed" if "mu_stored" in rs else "")]
    if "mu_stored" in rs:
        head.append("reference μ stored")
    head += ["our time (s), per episode", "our mean ± s.e. (σ)", "our exact value"]
    if sub_old:
        head.append(old_label)
    return table(head, out)


def t_exp2_episodes(res):
    import mdpdsl
    from mdpdsl.bilevel.reference import ReferenceBiLevel

    m = mdpdsl.check_file(ROOT / "examples" / "rover_measure.mdp")
    ref = ReferenceBiLevel(m, max_iters=200)
    ref.solve()
    rr = REF["exp2_case011"]
    out = []
    for key, start, fig in (("start_1_4", "x=1,y=4", "episode-1-4"), ("start_6_8", "x=6,y=8", "episode-6-8")):
        declared = json.loads((res / "exp2" / f"{fig}.json").read_text())["episodes"]
        exact = json.loads((res / "exp2" / "episode-6-8-exact.json").read_text())["episodes"] if key == "start_6_8" else None
        r = rr[key]
        out.append([f"({start[2]},{start[6]})", f"{r['flat_return']:.4f}", f"{declared[0]['return']:.4f}",
                    f"{r['bilevel_return']:.4f}", f"{ref.episode(start).reward:.4f}", f"{declared[1]['return']:.4f}",
                    f"{exact[1]['return']:.4f}" if exact else "= flat"])
    return table(["start", "reference flat", "our flat (exact)", "reference bi-level (its bookkeeping)",
                  "our reference bookkeeping", "our declared controller, flat scoring", "our exact bi-level"], out)


def t_exp2(res):
    rows = load(res, "exp2")
    ref = REF["exp2"]
    out = []
    for s in ("vi", "bl_vi", "bl_vi_ref", "qlearning", "sarsa"):
        ours = by(rows, s)
        rs = ref.get(s if s != "bl_vi_ref" else "bl_vi")
        caps = sorted(set(ours) | (set(rs["caps"]) if s != "bl_vi_ref" else set()))
        for c in caps:
            rt = rm = ""
            if s != "bl_vi_ref" and c in rs["caps"]:
                i = rs["caps"].index(c)
                n = rs["n"][i] if isinstance(rs["n"], list) else rs["n"]
                rt = t3(rs["time"][i])
                if "mu_stored" in rs:
                    rm = f"{rs['mu_printed'][i]:.2f} / stored {rs['mu_stored'][i]:.2f} ({rs['sigma'][i]:.1f}), n={n}"
                else:
                    rm = f"{rs['mu'][i]:.2f} ({rs['sigma'][i]:.1f}), n={n}"
            o = ours.get(c)
            out.append([f"`{s}`", c, rt, rm, t3(o["compute_seconds"]) if o else "", o["iterations"] if o else "",
                        mse(o) if o else "", r2(o["exact_value"]) if o else ""])
    return table(["solver", "cap", "reference time (s)", "reference μ (σ)", "our time (s)", "our sweeps / episodes",
                  "our mean ± s.e. (σ)", "our exact value"], out)


def t_exp2_worded(res):
    rows = load(res, "exp2/worded")
    out = [[f"`{r['solver']}`", r["cap"], t3(r["compute_seconds"]), mse(r), r2(r["exact_value"])] for r in rows]
    return table(["solver", "cap", "our time (s)", "our mean ± s.e. (σ)", "our exact value"], out)


def _scaling(res, sub):
    return {(r["size"], r["solver"]): r for r in load(res, sub)}


def t_exp3_time(res):
    ours = _scaling(res, "exp3")
    refb = _scaling(res, "exp3/reference-bookkeeping")
    one = _scaling(res, "exp3/one-pass")
    ref = REF["exp3"]
    out = []
    for i, z in enumerate(ref["sizes"]):
        lab = ours[(z, "vi")]["label"]
        out.append([lab, f"{ours[(z, 'vi')]['states']:,}", t3(ref["vi_time"][i]), t3(ref["bl_vi_time"][i]),
                    f"{ref['bl_vi_time'][i] / ref['vi_time'][i]:.0%}",
                    tspread(ours[(z, "vi")]), tspread(ours[(z, "bl_vi")]),
                    f"{ours[(z, 'bl_vi')]['compute_seconds'] / ours[(z, 'vi')]['compute_seconds']:.0%}",
                    t3(ours[(z, "bl_vi_ref")]["compute_seconds"]), t3(refb[(z, "bl_vi_ref")]["compute_seconds"]),
                    t3(one[(z, "backward")]["compute_seconds"]), t3(one[(z, "bl_backward")]["compute_seconds"])])
    return table(["grid", "our states", "reference vi (s)", "reference bl_vi (s)", "reference bl/vi",
                  "our vi (s), median (range of 3)", "our bl_vi (s)", "our bl_vi / vi", "our bl_vi_ref (s)",
                  "our reference bookkeeping (s, per episode)", "our backward (s)", "our bl_backward (s)"], out)


def t_exp3_return(res):
    ours = _scaling(res, "exp3")
    refb = _scaling(res, "exp3/reference-bookkeeping")
    ref = REF["exp3"]
    out = []
    for i, z in enumerate(ref["sizes"]):
        v = ours[(z, "vi")]
        p = ref["bl_vi_mu_printed"][i]
        out.append([v["label"], f"{ref['vi_mu'][i]:.2f}", f"{ref['bl_vi_mu_stored'][i]:.2f}", f"{p:.2f}" if p is not None else "(not shown)",
                    f"{ref['bl_vi_mu_stored'][i] / ref['vi_mu'][i]:.0%}" + (f" ({p / ref['vi_mu'][i]:.0%})" if p is not None else ""),
                    r2(v["exact_value"]), mse(v), mse(ours[(z, "bl_vi")]), mse(ours[(z, "bl_vi_ref")]),
                    f"{ours[(z, 'bl_vi_ref')]['exact_value'] / v['exact_value']:.0%}",
                    mse(refb[(z, "bl_vi_ref")]), r2(refb[(z, "bl_vi_ref")]["exact_value"]),
                    f"{refb[(z, 'bl_vi_ref')]['exact_value'] / v['exact_value']:.0%}"])
    return table(["grid", "reference vi μ", "reference bl_vi μ stored", "reference bl_vi μ printed", "reference bl/vi: stored (printed)",
                  "our optimum (exact)", "our vi", "our bl_vi", "our bl_vi_ref", "our bl_vi_ref / vi (exact)",
                  "our reference bookkeeping", "its exact value", "our ref. bookkeeping / vi (exact)"], out)


def t_claims(res):
    e1, e2 = load(res, "exp1"), load(res, "exp2")
    r1, r2_ = REF["exp1"], REF["exp2"]

    def ref_conv(rs, caps_from, key="mu"):
        idx = [i for i, c in enumerate(rs["caps"]) if c >= caps_from]
        return med([rs["time"][i] for i in idx]), statistics.mean(rs[key][i] for i in idx)

    def ours_conv(rows, s):
        c = converged(rows, s)
        return med([r["compute_seconds"] for r in c]), c[0]["exact_value"], statistics.mean(r["mean"] for r in c)

    out = []
    # Experiment 1
    rv_t, rv_m = ref_conv(r1["vi"], 50)
    rb_t, rb_m = ref_conv(r1["bl_vi"], 50)
    ov_t, ov_v, ov_m = ours_conv(e1, "vi")
    ob_t, ob_v, ob_m = ours_conv(e1, "bl_vi")
    orf_t, orf_v, orf_m = ours_conv(e1, "bl_vi_ref")
    def refbook(sub, caps_from=50):
        rows = [r for r in load(res, sub) if r["cap"] >= caps_from]
        return med([r["compute_seconds"] for r in rows]), rows[0]["exact_value"]

    rk_t, rk_v = refbook("exp1/reference-bookkeeping")
    ro_t, ro_v = refbook("exp1/reference-2023-10-03")
    out.append(["Exp. 1: bi-level matches the optimal reward in about half the time (≈0.5 s vs ≈1 s)",
                f"bl_vi {t3(rb_t)} s vs vi {t3(rv_t)} s = {rb_t / rv_t:.0%}; μ {rb_m:.1f} vs {rv_m:.1f} (reversed fold)",
                f"bl_vi {t3(ob_t)} s vs vi {t3(ov_t)} s = {ob_t / ov_t:.0%}; exact {ob_v:.2f} vs {ov_v:.2f} = {ob_v / ov_v:.0%}",
                f"bl_vi_ref {t3(orf_t)} s = {orf_t / ov_t:.0%}; exact {orf_v:.2f} = {orf_v / ov_v:.0%}",
                f"{t3(rk_t)} s per episode = {rk_t / ov_t:.0%}; exact {rk_v:.2f} = {rk_v / ov_v:.0%} "
                f"(as of the reference's data: {ro_v:.2f} = {ro_v / ov_v:.0%}, reversed fold)"])
    # Experiment 2
    rv_t, rv_m = ref_conv(r2_["vi"], 100)
    rb_t, rb_mp = ref_conv(r2_["bl_vi"], 100, "mu_printed")
    _, rb_ms = ref_conv(r2_["bl_vi"], 100, "mu_stored")
    rk_t, rk_v = refbook("exp2/reference-bookkeeping", 100)
    ov_t, ov_v, ov_m = ours_conv(e2, "vi")
    ob_t, ob_v, ob_m = ours_conv(e2, "bl_vi")
    orf_t, orf_v, orf_m = ours_conv(e2, "bl_vi_ref")
    out.append(["Exp. 2: bi-level converges in ≈20 s vs >100 s for flat VI, to the optimal policy",
                f"bl_vi {t3(rb_t)} s vs vi {t3(rv_t)} s = {rb_t / rv_t:.0%}; μ printed {rb_mp:.1f} (stored {rb_ms:.1f}) vs {rv_m:.1f}",
                f"bl_vi {t3(ob_t)} s vs vi {t3(ov_t)} s = {ob_t / ov_t:.0%}; exact {ob_v:.2f} vs {ov_v:.2f} = {ob_v / ov_v:.0%}",
                f"bl_vi_ref {t3(orf_t)} s = {orf_t / ov_t:.0%}; exact {orf_v:.2f} = {orf_v / ov_v:.0%}",
                f"{t3(rk_t)} s per episode = {rk_t / ov_t:.0%}; exact {rk_v:.2f} = {rk_v / ov_v:.0%}"])
    # Experiment 3
    ours = _scaling(res, "exp3")
    ref = REF["exp3"]
    z = ref["sizes"][-1]
    v, b, rf = ours[(z, "vi")], ours[(z, "bl_vi")], ours[(z, "bl_vi_ref")]
    rb = _scaling(res, "exp3/reference-bookkeeping")[(z, "bl_vi_ref")]
    out.append(["Exp. 3: at 50×50 the bi-level gets 78 % of the optimal reward with 13 % of the compute time",
                f"stored {ref['bl_vi_mu_stored'][-1] / ref['vi_mu'][-1]:.0%} of vi's μ with "
                f"{ref['bl_vi_time'][-1] / ref['vi_time'][-1]:.0%} of its time (n=10; printed μ not shown)",
                f"bl_vi {b['exact_value'] / v['exact_value']:.0%} (exact) with {b['compute_seconds'] / v['compute_seconds']:.0%} of the time",
                f"bl_vi_ref {rf['exact_value'] / v['exact_value']:.0%} (exact) with {rf['compute_seconds'] / v['compute_seconds']:.0%}",
                f"{rb['exact_value'] / v['exact_value']:.0%} (exact) with {rb['compute_seconds'] / v['compute_seconds']:.0%} (per episode)"])
    return table(["the paper's claim", "reference data (semantics.md §6)", "ours: exact bi-level (bl_vi)",
                  "ours: the reference's heuristic (bl_vi_ref)", "ours: the reference's algorithm and bookkeeping"], out)


def runtime(res) -> str:
    return (res / "runtime.txt").read_text().strip()


TABLES = {
    "claims": t_claims,
    "exp1": t_exp1,
    "exp1-reference": lambda r: t_ref_bookkeeping(r, "exp1/reference-bookkeeping", "exp1/reference-2023-10-03", "exp1",
                                                 "ours as of the reference's data (t + d, reversed fold)"),
    "exp2-episodes": t_exp2_episodes,
    "exp2": t_exp2,
    "exp2-reference": lambda r: t_ref_bookkeeping(r, "exp2/reference-bookkeeping", None, "exp2", ""),
    "exp2-worded": t_exp2_worded,
    "exp3-time": t_exp3_time,
    "exp3-return": t_exp3_return,
}


def generate(results: Path, name: str) -> str:
    return TABLES[name](results)


def update(page: Path, results: Path) -> int:
    """Replace every generated table (and the runtime block) of ``page`` in place; returns how many."""
    import re

    text = page.read_text(encoding="utf-8")
    count = 0

    def table_sub(m):
        nonlocal count
        count += 1
        return m.group(1) + generate(results, m.group(2)) + "\n"

    text = re.sub(r"(<!-- generated: bench/results_tables.py (\S+) -->\n)(?:\|.*\n?)+", table_sub, text)
    text = re.sub(r"(<!-- generated: bench/results_tables.py runtime -->\n```text\n)(.*?)(```)",
                  lambda m: m.group(1) + runtime(results) + "\n" + m.group(3), text, flags=re.S)
    page.write_text(text, encoding="utf-8")
    return count


def main(argv) -> int:
    if argv[:1] == ["--update"]:
        page = Path(argv[1])
        results = Path(argv[2]) if len(argv) > 2 else ROOT / "docs" / "results"
        print(f"updated {update(page, results)} tables in {page}")
        return 0
    results = Path(argv[0]) if argv else ROOT / "docs" / "results"
    names = argv[1:] or list(TABLES)
    for n in names:
        print(f"<!-- generated: bench/results_tables.py {n} -->")
        print(generate(results, n))
        print()
    if not argv[1:]:
        print(runtime(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
