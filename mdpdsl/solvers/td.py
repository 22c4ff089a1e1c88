"""Model-free backends: tabular ``qlearning`` and ``sarsa`` (the paper's baselines).

Defaults follow the reference experiments (TabularTDLearning.jl as called by
BiMDPs.jl): learning rate 0.8, constant ε-greedy exploration with ε = 0.5,
episodes of at most 100 steps starting from the initial distribution, and
every 10 episodes an evaluation of 20 greedy rollouts (kept as the learning
curve in ``policy.info["curve"]`` and counted in the compute time, as in the
reference).  ``max_iter`` is the episode budget (default 100).  The samples
come from the compiled model (the learner never reads ``P`` or ``R`` except
to draw transitions and rewards).  Inner loop in numba.
"""

from __future__ import annotations

import time

import numpy as np

from ..model import CompiledModel
from .base import Backend, SolveOptions, make_policy

DEFAULTS = {"alpha": 0.8, "epsilon": 0.5, "episode_length": 100, "eval_every": 10, "n_eval": 20, "eval_length": 100}


class _TD(Backend):
    exact = False
    sarsa = False

    def solve_model(self, model: CompiledModel, opts: SolveOptions):
        from . import kernels

        o = {**DEFAULTS, **{k: v for k, v in opts.extra.items() if k in DEFAULTS}}
        episodes = 100 if opts.max_iter is None else int(opts.max_iter)
        t0 = time.perf_counter()
        S, A = model.n_states, model.n_actions
        Q = np.zeros((S, A))
        P = model.P
        init_cum = np.cumsum(model.init_prob)
        n_curve = episodes // o["eval_every"] if o["eval_every"] > 0 else 0
        curve = np.zeros(n_curve)
        steps = kernels.td_learn(P.indptr, P.indices, P.data, model.R, model.mask, model.terminal, model.discount,
                                 np.asarray(model.init_index, dtype=np.int64), init_cum, Q, episodes,
                                 int(o["episode_length"]), float(o["alpha"]), float(o["epsilon"]), self.sarsa,
                                 int(o["eval_every"]), int(o["n_eval"]), int(o["eval_length"]), int(opts.seed), curve)
        seconds = time.perf_counter() - t0
        Qm = np.where(model.mask, Q, -np.inf)
        pol = np.argmax(Qm, axis=1)
        no_action = ~model.mask.any(axis=1)
        pol = np.where(no_action, -1, pol)
        values = np.where(no_action, 0.0, Qm.max(axis=1, initial=-np.inf))
        values[no_action] = 0.0
        return make_policy(model, values, pol, backend=self.name, iterations=episodes, residual=float("nan"),
                           converged=True, guarantee=f"model-free: {episodes} episodes, no optimality guarantee",
                           error_bound=None, seconds=seconds,
                           info={"curve": curve.tolist(), "steps": int(steps), "seed": int(opts.seed), **o})


class QLearning(_TD):
    name = "qlearning"
    summary = "tabular Q-learning (alpha 0.8, constant epsilon-greedy 0.5, 100-step episodes; max_iter = episodes)"
    sarsa = False


class Sarsa(_TD):
    name = "sarsa"
    summary = "tabular SARSA (alpha 0.8, constant epsilon-greedy 0.5, 100-step episodes; max_iter = episodes)"
    sarsa = True


BACKENDS = (QLearning, Sarsa)
