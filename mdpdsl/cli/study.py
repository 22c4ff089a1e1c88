"""``mdpdsl study``: one model solved at many parameter points, on any executor."""

from __future__ import annotations

from pathlib import Path

from ..errors import Diagnostic, MdpdslError
from .common import (
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    Progress,
    add_data_root_arg,
    add_executor_args,
    add_force_arg,
    add_max_states_arg,
    check_outputs,
    command,
    data_root,
    emit_json,
    executor_choice,
    parse_params,
    positive_int,
    seed_value,
    tolerance,
)


def register(sub) -> None:
    """Add the ``study`` subcommand to the ``mdpdsl`` parser."""
    p = sub.add_parser("study", help="solve a model at many parameter points (locally, in processes or on Dask)",
                       description="Solve a model at every point of the cartesian product of --vary lists and print "
                                   "one row per point. Workers receive the model text, its data files and the point's "
                                   "parameters, compile and solve, and send back only the summary row. Exit 3 if a "
                                   "point stops at its iteration cap.")
    p.add_argument("file", help="the .mdp model file")
    p.add_argument("--vary", action="append", metavar="NAME=V1,V2,...", default=[], required=True,
                   help="a parameter and its values (repeatable: the points are the cartesian product), e.g. --vary N=10,20,30")
    p.add_argument("-p", "--param", action="append", metavar="NAME=VALUE", default=[],
                   help="a parameter fixed for every point (repeatable)")
    p.add_argument("--backend", default="auto", help="solver backend for every point (default: backward with a clock, else vi)")
    p.add_argument("--tol", type=tolerance, default=None, help="stopping tolerance, a number > 0 (meaning per backend)")
    p.add_argument("--max-iter", type=positive_int, default=None, help="iteration cap")
    p.add_argument("--seed", type=seed_value, default=0, help="seed for model-free backends (>= 0)")
    p.add_argument("--reachable", action="store_true", help="build only the reachable states")
    add_max_states_arg(p, "refuse full builds with more states (default 50,000,000)")
    add_executor_args(p, "where the points run")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="pool size for local/processes, or local Dask workers without --scheduler (default: the number of cores)")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS", help="give up if the points are not done by then")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("-o", "--output", metavar="FILE", help="write the rows to .json or .csv (atomically)")
    add_force_arg(p)
    add_data_root_arg(p, "for models you do not trust")


def parse_vary(items) -> dict:
    """``["N=10,20", "T=5"]`` -> ``{"N": ["10", "20"], "T": ["5"]}`` (``E804`` for a malformed or repeated name)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise MdpdslError(Diagnostic("E804", f"--vary {item}: expected NAME=V1,V2,...", hint="for example --vary N=10,20,30"))
        name, values = item.split("=", 1)
        name = name.strip()
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not name or not vals:
            raise MdpdslError(Diagnostic("E804", f"--vary {item}: expected NAME=V1,V2,...", hint="for example --vary N=10,20,30"))
        if name in out:
            raise MdpdslError(Diagnostic("E804", f"--vary {name} is given twice", hint=f"list every value once: --vary {name}=..."))
        out[name] = vals
    return out


@command("study")
def cmd_study(args) -> int:
    """Solve every point on the chosen executor; print a table (or JSON) and write the rows if asked."""
    from ..parallel.executors import make_executor
    from ..parallel.study import study, write_results

    vary = parse_vary(args.vary)
    fixed = parse_params(args.param)
    both = sorted(set(fixed) & set(vary))
    if both:
        raise MdpdslError(Diagnostic("E804", f"parameter {both[0]} is both fixed (-p) and varied (--vary)"))
    if args.output is not None and Path(args.output).suffix.lower() not in (".json", ".csv"):
        raise MdpdslError(Diagnostic("E803", f"cannot write {args.output}: use a .json or .csv file name"))
    check_outputs(args.output)
    root = data_root(args)
    executor = make_executor(executor_choice(args), workers=args.workers, scheduler=args.scheduler)
    try:
        with Progress("study") as bar:
            rows = study(args.file, vary, params=fixed, backend=args.backend, executor=executor, tol=args.tol,
                         max_iter=args.max_iter, seed=args.seed, max_states=args.max_states, reachable=args.reachable,
                         timeout=args.timeout, progress=bar, data_root=root)
    finally:
        executor.shutdown(wait=False, cancel_futures=True)
    out = write_results(rows, args.output) if args.output else None
    if args.json:
        emit_json({"points": rows, **({"output": str(out)} if out else {})})
    else:
        _print_table(rows, list(vary))
        if out:
            print(f"wrote {out}")
    return EXIT_OK if all(r["converged"] for r in rows) else EXIT_NOT_CONVERGED


def _print_table(rows: list[dict], names: list[str]) -> None:
    """One line per point: the varied parameters, states, value at init, iterations, seconds."""
    head = "  ".join(f"{n:>8}" for n in names) + f"  {'states':>12}  {'value at init':>16}  {'iters':>6}  {'seconds':>8}"
    print(head)
    for r in rows:
        cells = "  ".join(f"{str(r['params'][n]):>8}" for n in names)
        flag = "" if r["converged"] else "  (iteration cap)"
        print(f"{cells}  {r['states']:>12,}  {r.get('value_at_init', float('nan')):>16.10g}  {r['iterations']:>6}  "
              f"{r['job_seconds']:>8.3f}{flag}")
