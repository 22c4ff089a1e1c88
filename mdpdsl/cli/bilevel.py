"""The bi-level parts of the CLI: ``compile/solve/simulate --bilevel`` and ``mdpdsl plan``."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Optional

from ..files import dumps_json, json_default, open_npz
from .common import (
    EXIT_OK,
    Progress,
    add_model_args,
    check_outputs,
    check_solve_memory,
    command,
    emit_json,
    episode_stats_text,
    executor_choice,
    parse_params,
    peak_memory_mb,
)


def register(sub) -> None:
    """Add the ``plan`` subcommand to the ``mdpdsl`` parser."""
    p = sub.add_parser("plan", help="plan from any state with a solved bi-level mission",
                       description="Load a mission written by 'mdpdsl solve FILE --bilevel -o mission.npz' and print the "
                                   "nominal plan (legs and low-level actions) with its contingency branches.")
    add_model_args(p)
    p.add_argument("--policy", required=True, metavar="MISSION.npz", help="the solved mission")
    p.add_argument("--from", dest="start", required=True, metavar="STATE",
                   help="the state to plan from, e.g. x=3,y=4,t=7,visited[1]=true (components with a single init value may be left out)")
    p.add_argument("--fidelity", default=None, help="the mission's fidelity (default: as saved)")
    p.add_argument("--branch-threshold", type=float, default=0.05, help="show outcomes at least this likely (default 0.05)")
    p.add_argument("--branch-depth", type=int, default=1, help="levels of contingency plans (default 1)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")


@dataclass
class SolvedMission:
    """A derived and solved bi-level model, and the seconds its solve took (``BiLevel.solve()``'s report)."""

    bl: object
    timings: dict


def _ties_choice(args) -> Optional[bool]:
    """``--weigh-ties`` / ``--no-weigh-ties``, or None (the split's default) when neither is given."""
    if getattr(args, "weigh_ties", False):
        return True
    if getattr(args, "no_weigh_ties", False):
        return False
    return None


def derive_and_solve(args, mir, backend: Optional[str] = None) -> SolvedMission:
    """Derive the decomposition with the executor the command line names, solve both levels, close the executor.

    The executor (``--executor``/``--scheduler``; none for the default local
    threads) lives only as long as the solve: it is shut down afterwards, or
    when deriving or solving fails, and the returned model no longer holds it.
    """
    from ..bilevel import derive
    from ..parallel.executors import make_executor

    kind = executor_choice(args)
    scheduler = getattr(args, "scheduler", None)
    executor = None if kind == "local" and scheduler is None else make_executor(kind, scheduler=scheduler)
    bl = None
    try:
        alt = getattr(args, "alternatives", None)
        bl = derive(mir, fidelity=args.fidelity or "exact", backend=backend or "backward",
                    max_iter=getattr(args, "max_iter", None), executor=executor,
                    weigh_ties=_ties_choice(args),
                    lookahead=not getattr(args, "no_lookahead", False),
                    rollout=getattr(args, "rollout", None),
                    **({} if alt is None else {"alternatives": alt}))
        return SolvedMission(bl, bl.solve())
    finally:
        if executor is not None:
            executor.shutdown(wait=False, cancel_futures=True)
            if bl is not None:
                bl.executor = None


def compile_bilevel(args, mir) -> int:
    """``mdpdsl compile --bilevel``: describe the decomposition (and export it or draw its decision graph)."""
    check_outputs(args.graph)
    solved = derive_and_solve(args, mir)
    bl, timings = solved.bl, solved.timings
    info = {"model": mir.name, "bilevel": bl.describe(), **{k: round(v, 6) for k, v in timings.items()}}
    if args.output:
        info["output"] = str(bl.export(args.output))
    if args.graph:
        from ..bilevel.graph import draw_decision_graph

        info["graph"] = str(draw_decision_graph(bl, args.graph))
    if args.json:
        emit_json(info)
        return EXIT_OK
    d = info["bilevel"]
    print(f"{mir.name}: {len(d['targets'])} targets ({', '.join(d['targets'])}) over the set '{d['target_set']}'")
    print(f"  flat model: {d['flat_states']:,} states (not built)")
    print(f"  telemetry: {', '.join(d['telemetry'])}")
    for ll in d["low_level"]:
        print(f"  low level {ll['target']:<8} {ll['states']:>12,} states, {ll['actions']} actions  ({', '.join(ll['components'])})")
    print(f"  high level ({d['fidelity']}): {d['high_level']['states']:,} decision points, {d['high_level']['actions']} options")
    print(f"  reduction: flat / largest level = {d['reduction']:.3g}x; solved in {timings['solve_seconds']:.3f} s")
    for key in ("output", "graph"):
        if key in info:
            print(f"wrote {info[key]}")
    return EXIT_OK


def solve_bilevel(args, mir) -> int:
    """``mdpdsl solve --bilevel``: solve the decomposition, report the controller's exact value (and ``--at``)."""
    check_solve_memory(mir, "bilevel", False, getattr(args, "max_memory", None))
    solved = derive_and_solve(args, mir, None if args.backend == "auto" else args.backend)
    bl, timings = solved.bl, solved.timings
    t0 = time.perf_counter()
    value = bl.value_at_init()
    eval_seconds = time.perf_counter() - t0
    info = {
        "model": mir.name, "backend": f"bilevel-{bl.fidelity}", "fidelity": bl.fidelity,
        **({"engine": bl.engine, "controller": {"alternatives": bl.alternatives, "lookahead": bl.lookahead,
                                                 "weigh_ties": bl.weigh_ties, "rollout": bl.rollout}} if bl.fidelity == "exact" else {}),
        "value_at_init": value, "hl_value_at_init": bl.hl_value_at_init(),
        **{k: round(v, 6) for k, v in timings.items()}, "evaluation_seconds": round(eval_seconds, 6),
        "low_level_solves": bl.stats["low_level_solves"], "high_level_states": bl.exact.n_states if bl.exact is not None else int(bl.high.codes.size),
        "flat_states": int(bl.flat.n_codes), "peak_memory_mb": round(peak_memory_mb(), 1),
    }
    if args.at is not None:
        plan = bl.plan(args.at)
        info.update(state=bl.codec.state(plan.start_code), value=plan.value,
                    action=plan.legs[0].actions[0] if plan.legs and plan.legs[0].actions else None,
                    option=plan.legs[0].option if plan.legs else None)
    audit = None
    if getattr(args, "audit", None) is not None:
        audit = bl.audit(args.audit, args.seed, min_value=args.audit_min_value, max_memory=args.max_memory)
        info["audit"] = audit.to_json()
        info["peak_memory_mb"] = round(peak_memory_mb(), 1)
    if args.output:
        info["output"] = str(bl.save(args.output))
    if args.json:
        emit_json(info)
        return EXIT_OK
    how = f"{bl.fidelity}, {bl.engine} engine" if bl.fidelity == "exact" else bl.fidelity
    print(f"{mir.name}: bi-level ({how}) solved in {timings['solve_seconds']:.3f} s "
          f"(low levels {timings['low_level_seconds']:.3f} s, high level {timings['high_level_seconds']:.3f} s)")
    print(f"value at the initial distribution: {value:.10g} (exact, the controller on the flat model)")
    if bl.fidelity == "exact":
        weighs = [f"{bl.alternatives} other option{'s' if bl.alternatives != 1 else ''}"]
        weighs += ["the one-step lookahead"] * bl.lookahead + ["tied moves"] * bl.weigh_ties
        print(f"controller: re-decides at every step, weighing {', '.join(weighs)}"
              + (f"; {bl.rollout} round{'s' if bl.rollout != 1 else ''} of rollout over it (every move, by one step "
                 f"on the round below's exact values)" if bl.rollout else ""))
    print(f"high-level estimate: {info['hl_value_at_init']:.10g}; {info['high_level_states']:,} decision points; "
          f"flat model {info['flat_states']:,} states (not built)")
    if args.at is not None:
        print(f"at {args.at}: value {info['value']:.10g}, option {info['option']}, action {info['action']}")
    if audit is not None:
        print(audit.to_text())
    if "output" in info:
        print(f"wrote {info['output']}")
    return EXIT_OK


def simulate_bilevel(args, mir) -> int:
    """``mdpdsl simulate --bilevel``: score the bi-level controller on the model text (no flat matrices)."""
    from ..simulate import simulate

    check_solve_memory(mir, "bilevel", False, getattr(args, "max_memory", None))
    bl = derive_and_solve(args, mir).bl
    with Progress("simulating") as bar:
        res = simulate(mir, bl.controller(None), n=args.n, seed=args.seed, max_steps=args.max_steps, progress=bar)
    out = {"model": mir.name, "backend": f"bilevel-{bl.fidelity}", **res.summary()}
    if args.json:
        emit_json(out)
    else:
        print(f"{mir.name}: {res.n} episodes with the bi-level controller ({bl.fidelity}, seed {res.seed}): "
              f"{episode_stats_text(res)}")
    return EXIT_OK


@command("plan")
def cmd_plan(args) -> int:
    """Load a solved mission and print the plan from ``--from`` with its contingency branches."""
    from ..bilevel import derive
    from ..compiler import check_file

    mir = check_file(args.file, parse_params(args.param))
    fidelity = args.fidelity
    if fidelity is None:
        fidelity = _saved_fidelity(args.policy)
    bl = derive(mir, fidelity=fidelity).load(args.policy)
    t0 = time.perf_counter()
    plan = bl.plan(args.start, branch_threshold=args.branch_threshold, branch_depth=args.branch_depth)
    seconds = time.perf_counter() - t0
    if args.json:
        out = plan.to_json()
        out["plan_seconds"] = seconds
        sys.stdout.write(dumps_json(out, default=_plan_json_default) + "\n")
    else:
        print(plan.to_text())
        print(f"(planned in {seconds * 1000:.1f} ms)")
    return EXIT_OK


def _plan_json_default(o):
    """Numpy values as numbers or lists; anything else JSON cannot hold, as its text."""
    try:
        return json_default(o)
    except TypeError:
        return str(o)


def _saved_fidelity(path) -> str:
    with open_npz(path, "mdpdsl.Mission", "a bi-level mission file",
                  hint="write one with 'mdpdsl solve FILE --bilevel -o mission.npz'") as (_z, meta):
        return meta.get("fidelity", "exact")
