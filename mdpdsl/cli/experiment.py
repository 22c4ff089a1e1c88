"""``mdpdsl experiment tradeoff|scaling`` and ``mdpdsl render``: the paper's experiments and figures."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import Diagnostic, MdpdslError
from ..files import guard_outputs
from .common import (
    EXIT_OK,
    Progress,
    add_force_arg,
    add_model_args,
    check_outputs,
    command,
    emit_json,
    parse_params,
    positive_int,
    refuse_without,
    seed_value,
)


def _ints(text: str, what: str) -> list:
    try:
        out = [int(float(v)) for v in text.split(",") if v.strip()]
    except ValueError:
        raise MdpdslError(Diagnostic("E804", f"{what} {text}: expected integers separated by commas")) from None
    if not out:
        raise MdpdslError(Diagnostic("E804", f"{what}: give at least one value"))
    return out


def _names(text: str) -> list:
    return [v.strip() for v in text.split(",") if v.strip()]


def _add_reference_args(p) -> None:
    p.add_argument("--reference-bookkeeping", action="store_true",
                   help="bl_vi_ref: run the reference's own algorithm and accounting (ReferenceBiLevel: both levels capped, "
                        "returns from gamma^1 with each leg's boundary step counted twice) instead of scoring the "
                        "declared-heuristic controller with the flat simulator")
    p.add_argument("--accumulation", default="current", choices=["current", "reversed"],
                   help="with --reference-bookkeeping: the reference's return fold (reversed = before commit 0d9c729, "
                        "used for its Experiment 1 data)")
    p.add_argument("--reference-timing", default="once", choices=["once", "per-episode"],
                   help="with --reference-bookkeeping: 'per-episode' reports the reference's cost model (high level plus "
                        "the low levels of each episode's legs, re-solved per episode; mean over episodes)")
    p.add_argument("--repeat", type=positive_int, default=1, metavar="R",
                   help="time every solve R times and report the median (default 1)")
    p.add_argument("--resume", action="store_true", help="keep the rows already in DIR/results.csv and run only the others "
                                                          "(the run's files in DIR are then replaced)")
    p.add_argument("--title", default=None, help="the figure's title")
    add_force_arg(p)


def register(sub) -> None:
    """Add the ``experiment`` (``tradeoff``, ``scaling``) and ``render`` subcommands to the ``mdpdsl`` parser."""
    _register_experiment(sub)
    _register_render(sub)


def _register_experiment(sub) -> None:
    p = sub.add_parser("experiment", help="run the paper's experiments (trade-off, scaling)",
                       description="Reproducible experiments: results.csv written row by row, a figure at the end.")
    esub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")

    q = esub.add_parser("tradeoff", help="compute time versus return per solver and iteration cap (Experiments 1, 2)",
                        description="For each solver and each iteration/episode cap: the compute time (solve only, "
                                    "model building excluded) and the mean, std and standard error of the discounted "
                                    "return over N episodes from the same start states. Writes DIR/results.csv row by "
                                    "row, DIR/summary.json and DIR/tradeoff.png (the paper's Figures 4 and 5).")
    add_model_args(q)
    q.add_argument("--solvers", default="vi,bl_vi,bl_vi_ref,qlearning,sarsa",
                   help="comma-separated, from vi, bl_vi, bl_vi_ref, qlearning, sarsa (default: all)")
    q.add_argument("--caps", action="append", default=[], metavar="[SOLVER=]LIST",
                   help="iteration caps (episodes for qlearning/sarsa): '1,5,10' for every solver or 'vi=1,5,10' for one "
                        "(repeatable); default: the reference's Experiment 1 caps")
    q.add_argument("--sims", type=positive_int, default=500, metavar="N", help="episodes per policy (default 500)")
    q.add_argument("--seed", type=seed_value, default=0, help="seed of the start states, the simulator and the TD learners (default 0)")
    q.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory (created if missing)")
    _add_reference_args(q)

    q = esub.add_parser("scaling", help="flat versus bi-level as the problem grows (Experiment 3)",
                        description="For each size: compile with SIZE_PARAM=size, solve every solver to convergence, "
                                    "score it from the same start states. Writes DIR/results.csv row by row, "
                                    "DIR/summary.json and DIR/scaling.png (return and compute time on two axes; the "
                                    "paper's Figure 6).")
    add_model_args(q)
    q.add_argument("--sizes", default="10,20,30,40,50", help="values of the size parameter (default 10,20,30,40,50)")
    q.add_argument("--size-param", default="N", help="the parameter the sizes set (default N)")
    q.add_argument("--solvers", default="vi,bl_vi,bl_vi_ref",
                   help="comma-separated, from vi, bl_vi, bl_vi_ref, backward, bl_backward (default vi,bl_vi,bl_vi_ref)")
    q.add_argument("--sims", type=positive_int, default=500, metavar="N", help="episodes per policy (default 500)")
    q.add_argument("--seed", type=seed_value, default=0, help="seed of the start states and the simulator (default 0)")
    q.add_argument("--max-iter", type=positive_int, default=50_000,
                   help="Gauss-Seidel cap (default 50,000, as the reference; all runs stop at belres 1e-3 long before)")
    q.add_argument("--label", default="{size_param}={size}",
                   help="tick label per size, a format string over the model's parameters, e.g. '{N}x{N}, T={T}'")
    q.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory (created if missing)")
    _add_reference_args(q)


def _register_render(sub) -> None:
    r = sub.add_parser("render", help="draw an episode (flat and bi-level) or the reward field of a grid model",
                       description="Draw the grid with targets, obstacles and shadow and the path of an episode from "
                                   "--from (with --bilevel: flat and bi-level side by side; the paper's Figures 1 and "
                                   "3), or with --field the time-varying reward field as small multiples (Figure 2).  "
                                   "A model without a clock is drawn over its optimal value field: --field draws the "
                                   "values with the policy's action in each cell, --from an episode over them.")
    add_model_args(r)
    g = r.add_mutually_exclusive_group(required=True)
    g.add_argument("--from", dest="start", metavar="STATE",
                   help="the start state, e.g. x=6,y=8 (components with a single init value may be left out)")
    g.add_argument("--field", action="store_true",
                   help="draw the reward field instead of an episode (without a clock: the optimal value field)")
    r.add_argument("--bilevel", action="store_true", help="also run the bi-level controller and draw it beside the flat policy")
    r.add_argument("--fidelity", default=None, help="with --bilevel: exact, optimistic or declared (default exact)")
    r.add_argument("--seed", type=seed_value, default=0, help="seed of stochastic outcomes, >= 0 (default 0)")
    r.add_argument("--times", default=None, help="with --field: the times to draw, e.g. 1,5,10 (default: up to 12 evenly spaced)")
    r.add_argument("--x", dest="xname", default="x", help="the state component drawn horizontally (default x)")
    r.add_argument("--y", dest="yname", default="y", help="the state component drawn vertically (default y)")
    r.add_argument("--title", default=None, help="the figure's title")
    r.add_argument("--json", action="store_true", help="print the episodes (returns, solve times, steps) as JSON")
    r.add_argument("-o", "--output", required=True, metavar="PNG", help="the image to write")
    add_force_arg(r)


# ---------------------------------------------------------------- experiment


@command("experiment")
def cmd_experiment(args) -> int:
    """Run ``mdpdsl experiment tradeoff`` or ``mdpdsl experiment scaling``."""
    if not getattr(args, "experiment", None):
        raise MdpdslError(Diagnostic("E804", "say which experiment: mdpdsl experiment tradeoff ... or mdpdsl experiment scaling ...",
                                     hint="see mdpdsl experiment --help"))
    out = Path(args.output)
    if not (args.resume or args.force) and out.is_dir():  # refuse before the runs, not after them
        check_outputs(*(out / name for name in ("results.csv", "config.json", "summary.json", f"{args.experiment}.png")))
    with guard_outputs(force=args.force or args.resume):  # --resume continues the run in DIR, replacing its files
        return {"tradeoff": _tradeoff, "scaling": _scaling}[args.experiment](args)


def _tradeoff(args) -> int:
    from ..experiments import TradeoffConfig, parse_caps, read_results, run_tradeoff
    from ..experiments.plots import plot_tradeoff

    solvers = _names(args.solvers)
    cfg = TradeoffConfig(file=args.file, params=parse_params(args.param), solvers=solvers,
                         caps=parse_caps(args.caps, solvers), sims=args.sims, seed=args.seed,
                         reference_bookkeeping=args.reference_bookkeeping, accumulation=args.accumulation,
                         reference_timing=args.reference_timing, repeat=args.repeat)
    out = Path(args.output)
    t0 = time.perf_counter()
    with Progress("tradeoff") as bar:
        res = run_tradeoff(cfg, out, resume=args.resume, progress=bar)
    rows = read_results(res.csv)
    png = plot_tradeoff(rows, res.summary, out / "tradeoff.png", title=args.title)
    best = []
    for s in solvers:
        rs = [r for r in rows if r["solver"] == s]
        if rs:
            top = max(rs, key=lambda r: r["cap"])
            best.append(f"{s} {top['mean']:.2f}±{top['stderr']:.2f} in {top['compute_seconds']:.3g} s (cap {top['cap']})")
    print(f"{res.summary['model']}: {res.summary['rows_run']} of {res.summary['rows_total']} rows run in "
          f"{time.perf_counter() - t0:.1f} s; optimum {res.summary['optimum_on_starts']:.2f} on the same {cfg.sims} starts; "
          f"at the largest cap: {'; '.join(best)}; wrote {res.csv} and {png}")
    return EXIT_OK


def _scaling(args) -> int:
    from ..experiments import ScalingConfig, read_results, run_scaling
    from ..experiments.plots import plot_scaling

    cfg = ScalingConfig(file=args.file, sizes=_ints(args.sizes, "--sizes"), size_param=args.size_param,
                        params=parse_params(args.param), solvers=_names(args.solvers), sims=args.sims, seed=args.seed,
                        max_iter=args.max_iter, label=args.label, reference_bookkeeping=args.reference_bookkeeping,
                        accumulation=args.accumulation, reference_timing=args.reference_timing, repeat=args.repeat)
    out = Path(args.output)
    t0 = time.perf_counter()
    with Progress("scaling") as bar:
        res = run_scaling(cfg, out, resume=args.resume, progress=bar)
    rows = read_results(res.csv)
    png = plot_scaling(rows, res.summary, out / "scaling.png", title=args.title)
    largest = max(cfg.sizes)
    at = {r["solver"]: r for r in rows if r["size"] == largest}
    note = ""
    if "vi" in at:
        ratios = [f"{s} {at[s]['mean'] / at['vi']['mean']:.0%} of vi's return in {at[s]['compute_seconds'] / at['vi']['compute_seconds']:.0%} of its time"
                  for s in at if s != "vi" and at["vi"]["mean"] and at["vi"]["compute_seconds"]]
        note = f"; at {cfg.size_param}={largest}: " + "; ".join(ratios) if ratios else ""
    print(f"{res.summary['model']}: {res.summary['rows_run']} of {res.summary['rows_total']} rows run in "
          f"{time.perf_counter() - t0:.1f} s{note}; wrote {res.csv} and {png}")
    return EXIT_OK


# ---------------------------------------------------------------- render


@command("render")
def cmd_render(args) -> int:
    """Draw the reward field (``--field``) or an episode from ``--from`` (flat, and bi-level beside it)."""
    from ..compiler import check_file
    from ..experiments.common import single_threaded, warm_up
    from ..experiments.render import (
        bilevel_episode,
        flat_episode,
        render_episodes,
        render_field,
    )
    from ..lower import compile_ir

    refuse_without(args, "--bilevel", "fidelity")
    t0 = time.perf_counter()
    mir = check_file(args.file, parse_params(args.param))
    check_outputs(args.output)
    model = compile_ir(mir)
    if model.clock is None:
        return _render_clock_free(args, model, t0)
    if args.field:
        times = _ints(args.times, "--times") if args.times else None
        png = render_field(model, args.output, times=times, xname=args.xname, yname=args.yname, title=args.title)
        print(f"{model.name}: reward field drawn in {time.perf_counter() - t0:.1f} s; wrote {png}")
        return EXIT_OK
    if args.times:
        raise MdpdslError(Diagnostic("E804", "--times goes with --field"))
    start = model.state_index(args.start)
    with single_threaded():  # single-core solve times in the titles, as in the experiments
        warm_up()
        episodes = [flat_episode(model, start, seed=args.seed)]
        if args.bilevel:
            episodes.append(bilevel_episode(model, start, fidelity=args.fidelity or "exact", seed=args.seed))
    png = render_episodes(model, episodes, args.output, xname=args.xname, yname=args.yname, title=args.title)
    if args.json:
        emit_json({"model": model.name, "start": model.codec.state(start), "output": str(png),
                   "episodes": [_episode_json(model, e) for e in episodes]})
        return EXIT_OK
    rets = ", ".join(f"{e.title}: return {e.ret:.4f}" for e in episodes)
    print(f"{model.name} from {model.codec.format(start)}: {rets}; wrote {png}")
    return EXIT_OK


def _render_clock_free(args, model, t0: float) -> int:
    """A grid model without a clock: its optimal value field (``--field``), or an episode over it."""
    from ..experiments.render import flat_episode
    from ..experiments.value_field import render_static_episodes, render_value_field
    from ..solvers import solve

    if args.times:
        raise MdpdslError(Diagnostic("E804", f"--times needs a clock; {model.name} has none"))
    if args.bilevel:
        raise MdpdslError(Diagnostic("E804", f"--bilevel needs a model with a clock and targets; {model.name} has no clock"))
    policy = solve(model, "auto")
    if args.field:
        png = render_value_field(model, args.output, policy.values, policy.actions, xname=args.xname,
                                 yname=args.yname, title=args.title)
        print(f"{model.name}: value field drawn in {time.perf_counter() - t0:.1f} s; wrote {png}")
        return EXIT_OK
    start = model.state_index(args.start)
    episode = flat_episode(model, start, seed=args.seed, policy=policy)
    png = render_static_episodes(model, [episode], args.output, policy.values, policy.actions, xname=args.xname,
                                 yname=args.yname, title=args.title)
    if args.json:
        emit_json({"model": model.name, "start": model.codec.state(start), "output": str(png),
                   "episodes": [_episode_json(model, episode)]})
        return EXIT_OK
    print(f"{model.name} from {model.codec.format(start)}: {episode.title}: return {episode.ret:.4f} in "
          f"{len(episode.actions)} steps; wrote {png}")
    return EXIT_OK


def _episode_json(model, e) -> dict:
    """An episode as ``render --json`` prints it: title, return, solve time and one entry per step."""
    steps = [{"state": st, "action": a, "reward": r, **({"option": o} if e.options else {})}
             for st, a, r, o in zip(model.codec.states(e.states[:-1]), e.actions, e.rewards,
                                    e.options or [None] * len(e.actions), strict=True)]
    return {"title": e.title, "return": e.ret, "solve_seconds": e.compute_seconds, "steps": steps}
