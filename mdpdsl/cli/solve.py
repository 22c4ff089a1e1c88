"""``mdpdsl solve``, ``mdpdsl simulate`` and ``mdpdsl backends``."""

from __future__ import annotations

import sys

from ..errors import Diagnostic, MdpdslError
from .bilevel import simulate_bilevel, solve_bilevel
from .common import (
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    Progress,
    add_executor_args,
    add_force_arg,
    add_max_states_arg,
    add_model_args,
    check_built_memory,
    check_outputs,
    check_solve_memory,
    command,
    emit_json,
    episode_stats_text,
    memory_size,
    nonnegative_int,
    parse_params,
    peak_memory_mb,
    positive_int,
    refuse_without,
    seed_value,
    tolerance,
)
from .mpi import solve_mpi

#: Backends that run under ``mpiexec`` (``mdpdsl solve --backend mpi``).
MPI_BACKENDS = ("mpi", "mpi-vi", "mpi-backward")


def register(sub) -> None:
    """Add the ``solve``, ``simulate`` and ``backends`` subcommands to the ``mdpdsl`` parser."""
    _register_solve(sub)
    _register_simulate(sub)
    sub.add_parser("backends", help="list the solver backends", description="List the registered solver backends.")


def _register_solve(sub) -> None:
    p = sub.add_parser("solve", help="solve a model (exact or model-free)",
                       description="Solve a model and report the value under its initial distribution. "
                                   "Exit 3 if an iterative backend stops at its iteration cap before its tolerance.")
    add_model_args(p)
    p.add_argument("--backend", default="auto",
                   help="solver backend (default: matrixfree, which never builds P); see 'mdpdsl backends'")
    p.add_argument("--tol", type=tolerance, default=None,
                   help="stopping tolerance, a number > 0 (meaning per backend; see 'mdpdsl backends')")
    p.add_argument("--max-iter", type=positive_int, default=None, help="iteration cap (episodes for qlearning/sarsa)")
    p.add_argument("--seed", type=seed_value, default=0, help="seed for model-free backends (>= 0)")
    p.add_argument("--at", metavar="STATE", help="also report the value and action at STATE, e.g. x=1,y=1,t=1")
    p.add_argument("--reachable", action="store_true", help="build only the reachable states")
    add_max_states_arg(p, "refuse full builds with more states (default 50,000,000)")
    p.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                   help="refuse when the estimated peak memory exceeds SIZE (e.g. 8G; default 80%% of RAM; "
                        "'none' for no limit)")
    p.add_argument("--keep-values", default="auto", choices=["auto", "all", "initial"],
                   help="streamed backward: keep every state's value, or only the initial layer's "
                        "(auto: all up to 50M states)")
    p.add_argument("--actions-dir", metavar="DIR", help="streamed backward: write each layer's actions to DIR "
                                                         "(actions_TTTTT.npy) instead of keeping them in memory "
                                                         "(refused with a backend or --reachable that does not stream)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("-o", "--output", metavar="POLICY.npz", help="write the policy (.npz)")
    p.add_argument("--csv", metavar="FILE.csv", help="write the policy as CSV of named states")
    add_force_arg(p)
    p.add_argument("--bilevel", action="store_true", help="solve the bi-level decomposition instead of the flat model")
    p.add_argument("--fidelity", default=None, help="with --bilevel: exact (default), optimistic or declared")
    _add_alternatives_arg(p)
    add_executor_args(p, "with --bilevel: where the low-level solves run")
    p.add_argument("--audit", type=positive_int, default=None, metavar="N",
                   help="with --bilevel: also solve the flat model exactly and compare the controller's exact "
                        "value with the optimum from N random non-terminal states (--seed picks them)")
    p.add_argument("--audit-min-value", type=float, default=None, metavar="V",
                   help="with --audit: audit only states whose optimum exceeds V (default: 1, or 1%% of the "
                        "largest optimum if that is smaller)")


def _register_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="score a policy by Monte-Carlo rollouts on the flat model",
                       description="Roll out episodes from the initial distribution and report the discounted return.")
    add_model_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--policy", metavar="POLICY.npz", help="a policy written by 'mdpdsl solve -o'")
    g.add_argument("--backend", default=None, help="solve with this backend first (default: auto)")
    p.add_argument("-n", type=positive_int, default=500,
                   help="number of episodes (default 500; with 1, std and stderr are undefined: n/a, null in JSON)")
    p.add_argument("--seed", type=seed_value, default=0, help="episode seed, >= 0 (default 0)")
    p.add_argument("--max-iter", type=positive_int, default=None, help="iteration/episode cap for --backend")
    p.add_argument("--tol", type=tolerance, default=None, help="stopping tolerance for --backend, a number > 0")
    p.add_argument("--max-steps", type=positive_int, default=None, help="episode length cap (default: until the run ends)")
    p.add_argument("--reachable", action="store_true", help="build only the reachable states")
    p.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                   help="refuse when the estimated peak memory exceeds SIZE (default 80%% of RAM; 'none' for no limit)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--bilevel", action="store_true", help="score the bi-level controller")
    p.add_argument("--fidelity", default=None, help="with --bilevel: exact (default), optimistic or declared")
    _add_alternatives_arg(p)


def _add_alternatives_arg(p) -> None:
    p.add_argument("--alternatives", type=nonnegative_int, default=None, metavar="N",
                   help="with --bilevel: options besides its best one the exact controller weighs at every step "
                        "(default 1; more can only raise its value, and costs more states)")
    ties = p.add_mutually_exclusive_group()
    ties.add_argument("--weigh-ties", action="store_true",
                      help="with --bilevel: the exact controller also weighs every move as good as its best "
                           "option's by one step (can only raise its value; on large grids it costs several times "
                           "the states; default: on for splits of up to 2^20 keys)")
    ties.add_argument("--no-weigh-ties", action="store_true",
                      help="with --bilevel: the exact controller does not weigh tied moves, whatever the size")
    p.add_argument("--no-lookahead", action="store_true",
                   help="with --bilevel: the exact controller does not weigh the move best by one step on the "
                        "high level's values (by default it does: it can only raise its value, at about twice "
                        "the controller's evaluation time)")
    p.add_argument("--rollout", type=nonnegative_int, default=None, metavar="N",
                   help="with --bilevel: rounds of rollout over the exact controller, each weighing every move by "
                        "one step on the exact values of the round below (each can only raise its value and costs "
                        "more evaluation; default: 2 on splits of up to 2^20 keys or 48 clock layers, else 0; 0: the "
                        "controller itself)")


@command("solve")
def cmd_solve(args) -> int:
    """Solve flat (streamed by clock layer or in memory), bi-level, or under MPI; then :func:`report_solve`."""
    from ..compiler import check_file
    from ..lower import compile_ir
    from ..solvers.registry import choose_backend, get_backend, solve

    refuse_without(args, "--bilevel", "fidelity", "executor", "scheduler", "audit", "alternatives", "weigh_ties",
                   "no_weigh_ties", "no_lookahead", "rollout")
    refuse_without(args, "--audit", "audit_min_value")
    if not args.bilevel and args.backend in MPI_BACKENDS:
        return solve_mpi(args, report_solve)
    mir = check_file(args.file, parse_params(args.param))
    check_outputs(args.output, args.csv)
    if args.bilevel:
        return solve_bilevel(args, mir)
    name = choose_backend(mir) if args.backend == "auto" else args.backend
    backend = get_backend(name)
    streamed = backend.streaming and not args.reachable
    clocked = any(c.is_clock for c in mir.components)
    if args.actions_dir is not None and not (streamed and clocked):
        why = ("the model has no clock, so nothing is solved layer by layer" if not clocked
               else "--reachable builds the model in memory" if backend.streaming
               else f"'{name}' does not stream clock layers")
        hint = ("drop --actions-dir" if not clocked else "use --backend backward without --reachable, or drop --actions-dir")
        raise MdpdslError(Diagnostic("E804", f"--actions-dir applies to solves that stream clock layers only ({why})",
                                     hint=hint + " (-o writes the policy with its actions)"))
    if not args.reachable:  # a reachable build is estimated once built: its size is unknown until then
        check_solve_memory(mir, name, streamed, args.max_memory)
    build_seconds = 0.0
    with Progress(f"solving ({name})") as bar:
        if streamed:
            policy = _solve_streamed(args, mir, name, bar)
        else:
            with Progress("compiling") as cbar:
                model = compile_ir(mir, reachable=args.reachable, max_states=args.max_states, progress=cbar)
            if args.reachable:
                check_built_memory(model, name, args.max_memory)
            build_seconds = model.build_seconds
            policy = solve(model, name, tol=args.tol, max_iter=args.max_iter, seed=args.seed, progress=bar)
    return report_solve(args, mir, policy, backend, build_seconds)


def _solve_streamed(args, mir, name: str, bar: Progress):
    """Solve layer by layer without building the flat model; keep the layer of ``--at`` if one is asked for."""
    from ..solvers.registry import solve

    keep_layers = ()
    if args.at is not None:
        from ..lower import Lowering

        low = Lowering(mir)
        defaults = low.codec.constant_digits(low.initial_codes())
        keep_layers = (low.codec.index(args.at, defaults) // low.layer_size,)
    return solve(mir, name, tol=args.tol, max_iter=args.max_iter, seed=args.seed, progress=bar,
                 keep_values=args.keep_values, keep_layers=keep_layers, actions_dir=args.actions_dir)


def report_solve(args, mir, policy, backend, build_seconds: float) -> int:
    """Print (and write) what ``mdpdsl solve`` reports about a solved policy; returns the exit code."""
    info = {"model": mir.name, "states": policy.n_states, "actions": len(policy.action_names), **policy.summary(),
            "build_seconds": round(build_seconds, 6), "peak_memory_mb": round(peak_memory_mb(), 1)}
    if "mpi" in policy.info:
        info["mpi"] = policy.info["mpi"]
    if args.at is not None:
        idx = policy.index(args.at)
        info.update(state=policy.codec.state(idx), value=float(policy.values[idx]), action=policy.action(idx))
    if args.output:
        info["output"] = str(policy.save(args.output))
    if args.csv:
        info["csv"] = str(policy.to_csv(args.csv))
    if args.json:
        emit_json(info)
    else:
        print(f"{mir.name}: {policy.n_states:,} states solved with '{policy.backend}' in {policy.seconds:.3f} s "
              f"({policy.iterations} {'episodes' if not backend.exact else 'iterations'})")
        print(f"value at the initial distribution: {info['value_at_init']:.10g}")
        print(f"guarantee: {policy.guarantee}")
        if args.at is not None:
            print(f"at {policy.codec.format(policy.index(args.at))}: value {info['value']:.10g}, action {info['action']}")
        for key in ("output", "csv"):
            if key in info:
                print(f"wrote {info[key]}")
    if not policy.converged:
        sys.stderr.write(f"mdpdsl: warning: '{policy.backend}' stopped at its iteration cap ({policy.iterations}) "
                         f"with residual {policy.residual:.3g}; raise --max-iter or --tol\n")
        return EXIT_NOT_CONVERGED
    return EXIT_OK


@command("simulate")
def cmd_simulate(args) -> int:
    """Score a saved policy (or one solved here) by Monte-Carlo rollouts on the flat model."""
    from ..compiler import check_file
    from ..lower import compile_ir
    from ..policy import load_policy
    from ..simulate import simulate
    from ..solvers.registry import solve

    refuse_without(args, "--bilevel", "fidelity", "alternatives", "weigh_ties", "no_weigh_ties", "no_lookahead", "rollout")
    mir = check_file(args.file, parse_params(args.param))
    if args.bilevel:  # the controller is simulated on the model text: no flat matrices needed
        return simulate_bilevel(args, mir)
    if not args.reachable:
        check_solve_memory(mir, args.backend or "backward", False, args.max_memory, can_stream=False)
    model = compile_ir(mir, reachable=args.reachable)
    if args.reachable:
        check_built_memory(model, args.backend or "backward", args.max_memory)
    if args.policy:
        policy = load_policy(args.policy)
        warning = policy.check_fits(model, args.policy)
        if warning:
            sys.stderr.write(f"mdpdsl: warning: {warning}\n")
    else:
        policy = solve(model, args.backend or "auto", tol=args.tol, max_iter=args.max_iter, seed=args.seed)
    with Progress("simulating") as bar:
        res = simulate(model, policy, n=args.n, seed=args.seed, max_steps=args.max_steps, progress=bar)
    out = {"model": mir.name, "backend": policy.backend, **res.summary()}
    if args.json:
        emit_json(out)
    else:
        print(f"{mir.name}: {res.n} episodes with '{policy.backend}' (seed {res.seed}): {episode_stats_text(res)}")
    return EXIT_OK


@command("backends")
def cmd_backends(args) -> int:
    """List the registered backends: name, exact or model-free, summary."""
    from ..solvers.registry import backends

    for name, b in sorted(backends().items()):
        kind = "exact" if b.exact else "model-free"
        print(f"{name:<10} {kind:<10} {b.summary}")
    return EXIT_OK
