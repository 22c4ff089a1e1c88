"""Figures of grid models with a clock: episodes (the paper's Figures 1 and 3) and the reward field (Figure 2).

Grid models without a clock are drawn by :mod:`.value_field` (the optimal value field and episodes over it).

Nothing here is rover-specific: the grid is two state components (``x`` and
``y`` by default), time is the model's clock, targets are where the ``tgts``
reward terms pay, obstacles where the ``obst`` terms cost.  An episode is the
model's own dynamics driven by a policy (flat) or the bi-level controller,
from one start state; stochastic outcomes are drawn with the seed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..model import CompiledModel
from .plots import pyplot, save_figure

__all__ = ["Episode", "rollout", "RewardField", "reward_field", "render_episodes", "render_field", "flat_episode",
           "bilevel_episode"]


@dataclass
class Episode:
    """One episode: the states steps were taken from, the actions, rewards and (bi-level) active options."""

    title: str
    states: list  # state indices, one per step, then the final state
    actions: list  # action names
    rewards: list
    options: list = field(default_factory=list)  # option label per step (bi-level), else empty
    compute_seconds: Optional[float] = None
    discount: float = 1.0

    @property
    def ret(self) -> float:
        """Discounted return from γ⁰ (the simulator's accounting)."""
        g, out = 1.0, 0.0
        for r in self.rewards:
            out += g * r
            g *= self.discount
        return out


def rollout(model: CompiledModel, controller, start: int, seed: int = 0, max_steps: Optional[int] = None,
            option_labels=None) -> tuple[list, list, list, list]:
    """Run one episode of ``controller`` (a :class:`~mdpdsl.simulate.Controller` or action array) from ``start``."""
    from ..simulate import PolicyController, default_horizon, step

    ctrl = controller if hasattr(controller, "act") else PolicyController(np.asarray(controller))
    rng = np.random.default_rng(seed)
    s = np.array([int(start)], dtype=np.int64)
    memory = ctrl.reset(s)
    states, actions, rewards, options = [], [], [], []
    horizon = default_horizon(model) if max_steps is None else int(max_steps)
    alive = ~model.terminal[s]
    for _ in range(horizon):
        if not alive[0]:
            break
        a, memory = ctrl.act(s, memory, alive)
        a0 = int(a[0])
        if not model.mask[s[0], a0]:
            raise MdpdslError(Diagnostic("E802", f"the controller chose an unavailable action in {model.codec.format(int(s[0]))}"))
        states.append(int(s[0]))
        actions.append(model.action_names[a0])
        rewards.append(float(model.R[s[0], a0]))
        if option_labels is not None:
            o = int(np.asarray(memory)[0])
            options.append(option_labels[o] if 0 <= o < len(option_labels) else None)
        s = step(model, s, np.array([a0]), rng)
        alive = ~model.terminal[s]
    states.append(int(s[0]))
    return states, actions, rewards, options


def flat_episode(model: CompiledModel, start: int, seed: int = 0, policy=None) -> Episode:
    """The exact flat policy (backward induction; value iteration without a clock), or ``policy``, from ``start``."""
    from ..solvers import solve

    pol = policy if policy is not None else (solve(model, "backward") if model.layers is not None else solve(model, "auto"))
    states, actions, rewards, _ = rollout(model, pol.actions, start, seed)
    return Episode(f"flat MDP ({pol.backend})", states, actions, rewards, [], pol.seconds, model.discount)


def bilevel_episode(model: CompiledModel, start: int, fidelity: str = "exact", seed: int = 0) -> Episode:
    """The bi-level controller at ``fidelity`` from ``start``."""
    from ..bilevel import derive
    from .common import bilevel_timing, serial_executor

    ex = serial_executor()
    try:
        bl = derive(model, fidelity=fidelity, executor=ex)
        bl.solve()
    finally:
        ex.shutdown()
    states, actions, rewards, options = rollout(model, bl.controller(model), start, seed, option_labels=bl.option_labels)
    # Solve time without compiling the low levels, like the flat policy's (see mdpdsl.experiments.common).
    return Episode(f"bi-level MDP ({fidelity})", states, actions, rewards, options, bilevel_timing(bl)[0], model.discount)


# ---------------------------------------------------------------- the reward field


@dataclass
class RewardField:
    """Rewards on the grid over time: ``[t, x, y]`` arrays (NaN where no step is taken)."""

    xname: str
    yname: str
    tname: str
    xs: np.ndarray  # grid values along x
    ys: np.ndarray
    ts: np.ndarray  # clock values with at least one step
    tgts: np.ndarray  # best target reward obtainable in the cell at t (any tracking, any action)
    obst: np.ndarray  # worst obstacle reward in the cell at t
    terms: dict  # tgts term name -> [t, x, y] best reward of that term

    def targets(self) -> list[dict]:
        """One entry per target (terms ``family[k]`` grouped by ``k``): its cell(s), value, last time it pays."""
        groups: dict = {}
        for name, arr in self.terms.items():
            m = re.match(r"^(\w+)\[(.+)\]$", name)
            key = m.group(2) if m else name
            best = np.nanmax(arr) if np.isfinite(arr).any() else 0.0
            if best <= 0:
                continue
            if key not in groups or best > groups[key][1]:
                groups[key] = (name, best, arr)
        out = []
        for key, (name, best, arr) in groups.items():
            where = np.argwhere(np.nan_to_num(arr, nan=-np.inf) >= best - 1e-12)
            cells = sorted({(int(self.xs[i]), int(self.ys[j])) for _t, i, j in where})
            pays = np.nan_to_num(arr, nan=-np.inf).max(axis=(1, 2)) > 0
            last = int(self.ts[np.flatnonzero(pays)[-1]]) if pays.any() else None
            out.append({"target": key, "term": name, "value": float(best), "cells": cells, "until": last})
        return out


def _grid_components(model: CompiledModel, xname: str, yname: str):
    names = model.codec.names
    for n in (xname, yname):
        if n not in names:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E804", f"the model has no state component '{n}' to draw as a grid axis",
                                         hint=suggest(n, names) or "use --x NAME --y NAME"))
    if model.clock is None:
        raise MdpdslError(Diagnostic("E801", "the reward field over time needs a clock component",
                                     hint="a clock-free grid model is drawn by mdpdsl.experiments.value_field "
                                          "(mdpdsl render does so by itself)"))


def reward_field(model: CompiledModel, xname: str = "x", yname: str = "y") -> RewardField:
    """The time-varying reward field of a grid model (see :class:`RewardField`)."""
    _grid_components(model, xname, yname)
    S = model.n_states
    idx = np.arange(S)
    codec = model.codec
    xv, yv, tv = (np.asarray(codec.values(idx, n)).astype(np.int64) for n in (xname, yname, model.clock))
    xs, ys = np.unique(xv), np.unique(yv)
    live = model.mask.any(axis=1)
    ts = np.unique(tv[live])
    xi, yi = np.searchsorted(xs, xv), np.searchsorted(ys, yv)
    ti = np.searchsorted(ts, tv)
    shape = (ts.size, xs.size, ys.size)
    parts = model.reward_parts
    tg_names = parts.by_tag("tgts")
    ob_names = parts.by_tag("obst")
    if not tg_names and not ob_names:
        tg_sa = np.maximum(model.R, 0.0)
        ob_sa = np.minimum(model.R, 0.0)
    else:
        tg_sa = sum((parts[n] for n in tg_names), np.zeros(model.R.shape))
        ob_sa = sum((parts[n] for n in ob_names), np.zeros(model.R.shape))

    def best(sa, fn, init):
        val = fn.reduce(np.where(model.mask, sa, init), axis=1)
        out = np.full(shape, init)
        sel = live
        fn.at(out, (ti[sel], xi[sel], yi[sel]), val[sel])
        out[~np.isfinite(out)] = np.nan
        return out

    tg = best(tg_sa, np.maximum, -np.inf)
    ob = best(ob_sa, np.minimum, np.inf)
    terms = {n: best(parts[n], np.maximum, -np.inf) for n in tg_names}
    return RewardField(xname, yname, model.clock, xs, ys, ts, tg, ob, terms)


def render_field(model: CompiledModel, path, times=None, xname: str = "x", yname: str = "y", ncols: int = 4,
                 title: Optional[str] = None):
    """The reward field as small multiples, one panel per time (the paper's Figure 2)."""
    plt = pyplot()
    from matplotlib.colors import TwoSlopeNorm

    f = reward_field(model, xname, yname)
    if times is None:
        stride = int(np.ceil(f.ts.size / 12))
        times = [int(t) for t in f.ts[::stride]]
        if times[-1] != int(f.ts[-1]):
            times.append(int(f.ts[-1]))
    for t in times:
        if t not in set(f.ts.tolist()):
            raise MdpdslError(Diagnostic("E804", f"--times: {f.tname}={t} is not a time at which steps are taken "
                                                 f"({int(f.ts[0])}..{int(f.ts[-1])})"))
    total = np.nan_to_num(f.tgts, nan=0.0) + np.nan_to_num(f.obst, nan=0.0)
    lo, hi = float(min(np.min(total), -1e-9)), float(max(np.max(total), 1e-9))
    norm = TwoSlopeNorm(vmin=lo, vcenter=0.0, vmax=hi)
    nrows = int(np.ceil(len(times) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.6 * nrows + 0.6), squeeze=False)
    extent = (f.xs[0] - 0.5, f.xs[-1] + 0.5, f.ys[0] - 0.5, f.ys[-1] + 0.5)
    annotate = f.xs.size <= 12 and f.ys.size <= 12
    im = None
    for ax, t in zip(axes.flat, times, strict=False):  # the grid may have spare panels
        k = int(np.searchsorted(f.ts, t))
        img = total[k].T
        im = ax.imshow(img, origin="lower", extent=extent, cmap=_FIELD_CMAP(), norm=norm, interpolation="nearest")
        ax.set_title(f"{f.tname} = {t}", fontsize=9)
        ax.set_xticks(_ticks(f.xs))
        ax.set_yticks(_ticks(f.ys))
        ax.tick_params(labelsize=7)
        if annotate:
            for i, x in enumerate(f.xs):
                for j, y in enumerate(f.ys):
                    v = total[k, i, j]
                    if v != 0:
                        dark = v > 0.5 * hi or v < 0.5 * lo
                        ax.text(x, y, f"{v:g}", ha="center", va="center", fontsize=5.5, color="w" if dark else "k")
    for ax in list(axes.flat)[len(times):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel(f.xname, fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel(f.yname, fontsize=8)
    cb = fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, pad=0.02)
    cb.set_label("reward of a step from the cell (best target reward + worst obstacle)", fontsize=8)
    fig.suptitle(title or f"{model.name}: reward field over time (green: targets, red: obstacles and shadow)",
                 fontsize=10, y=0.93 if nrows > 1 else 1.0)
    return save_figure(fig, path)


def _FIELD_CMAP():
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("field", ["#7f0000", "#e34a33", "#fdd0a2", "#ffffff", "#c7e9c0", "#41ab5d", "#00441b"])


def _ticks(values):
    values = np.asarray(values)
    if values.size <= 12:
        return values.tolist()
    step = int(np.ceil(values.size / 6))
    return values[::step].tolist()


# ---------------------------------------------------------------- episodes


def _is_measure(name: str) -> bool:
    return name.lower().startswith("measure")


def _is_drill(name: str) -> bool:
    return name.lower().startswith("drill")


def render_episodes(model: CompiledModel, episodes: list, path, xname: str = "x", yname: str = "y",
                    title: Optional[str] = None):
    """Episodes side by side on the grid: targets, obstacles and shadow over the episodes' times, the paths and marks."""
    plt = pyplot()

    f = reward_field(model, xname, yname)
    codec = model.codec
    clock = model.clock
    n = len(episodes)
    fig, axes = plt.subplots(1, n, figsize=(6.2 * n, 6.4), squeeze=False)
    axes = axes[0]
    t_all = [int(v) for ep in episodes for v in codec.values(np.asarray(ep.states[:-1] or ep.states), clock)]
    t0, t1 = min(t_all), max(t_all)
    always, onset = _shadow_onset(f, t0, t1)
    targets = f.targets()
    vmax_t = max([tg["value"] for tg in targets] or [1.0])
    time_cmap = plt.get_cmap("viridis")
    tnorm = plt.Normalize(t0, t1 + 1)
    for ax, ep in zip(axes, episodes, strict=True):
        _draw_grid(ax, f, always, onset, (t0, t1), targets, vmax_t, xname, yname)
        _draw_episode(ax, model, ep, xname, yname, time_cmap, tnorm, vmax_t)
    fig.subplots_adjust(left=0.06, right=0.9, bottom=0.2, top=0.86, wspace=0.18)
    sm = plt.cm.ScalarMappable(cmap=time_cmap, norm=tnorm)
    cb = fig.colorbar(sm, cax=fig.add_axes([0.92, 0.27, 0.012, 0.52]))
    cb.set_label(f"path colour: time ({clock})")
    fig.legend(handles=_episode_legend(clock, any(ep.options for ep in episodes)), loc="upper center", ncol=3,
               fontsize=8, bbox_to_anchor=(0.45, 0.08))
    fig.suptitle(title or f"{model.name}: episode from {_short_state(model, int(episodes[0].states[0]))}", fontsize=11)
    return save_figure(fig, path)


def _shadow_onset(f: RewardField, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """Per cell over times ``t0..t1``: blocked at all of them, and else the first time it is blocked (NaN: never)."""
    window = (f.ts >= t0) & (f.ts <= t1)
    ob = np.nan_to_num(f.obst[window], nan=0.0)  # [t, x, y]
    tw = f.ts[window]
    blocked = ob < 0
    always = blocked.all(axis=0) & blocked.any(axis=0)
    onset = np.where(blocked.any(axis=0), tw[np.argmax(blocked, axis=0)], 0).astype(float)
    onset[always] = np.nan
    onset[~blocked.any(axis=0)] = np.nan
    return always, onset


def _draw_grid(ax, f: RewardField, always, onset, window: tuple[int, int], targets, vmax_t: float, xname: str,
               yname: str) -> None:
    """One episode's background: permanent obstacles, shadow by onset time, the targets, ticks and grid lines."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    t0, t1 = window
    cmap = plt.get_cmap("Reds")  # shadow onset during the episode: light (late) to darker (early) reds
    X, Y = f.xs, f.ys
    ax.set_xlim(X[0] - 0.5, X[-1] + 0.5)
    ax.set_ylim(Y[0] - 0.5, Y[-1] + 0.5)
    ax.set_aspect("equal")
    for i, x in enumerate(X):
        for j, y in enumerate(Y):
            if always[i, j]:
                ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color="#7f0000", lw=0))
            elif np.isfinite(onset[i, j]):
                frac = 0.15 + 0.45 * (1 - (onset[i, j] - t0) / max(t1 - t0, 1))
                ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color=cmap(frac), lw=0))
                if X.size <= 12:
                    ax.text(x, y - 0.33, f"{int(onset[i, j])}", ha="center", va="center", fontsize=5, color="#7f0000")
    for tg in targets:
        shade = 0.3 + 0.4 * tg["value"] / vmax_t
        for (x, y) in tg["cells"]:
            ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, facecolor=plt.get_cmap("Greens")(shade), edgecolor="#00441b",
                                   lw=1.5, zorder=2))
            until = f" ≤{tg['until']}" if tg["until"] else ""
            top = y >= Y[-1]  # no room above the top row: label below the cell
            ax.text(x, y - 0.62 if top else y + 0.62, f"{tg['target']}: {tg['value']:g}{until}", ha="center",
                    va="top" if top else "bottom", fontsize=6.5,
                    color="#00441b", fontweight="bold", zorder=8,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    ax.set_xticks(np.asarray(X)[:: max(1, X.size // 10)])
    ax.set_yticks(np.asarray(Y)[:: max(1, Y.size // 10)])
    ax.set_xticks(np.asarray(X) - 0.5, minor=True)
    ax.set_yticks(np.asarray(Y) - 0.5, minor=True)
    ax.grid(which="minor", color="0.85", lw=0.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xlabel(xname)
    ax.set_ylabel(yname)


def _draw_episode(ax, model: CompiledModel, ep: Episode, xname: str, yname: str, time_cmap, tnorm,
                  vmax_t: float) -> None:
    """One episode's path coloured by time, its step marks, start and end, and (bi-level) option switches."""
    from matplotlib.collections import LineCollection

    codec = model.codec
    clock = model.clock
    idx = np.asarray(ep.states, dtype=np.int64)
    live = ~model.terminal[idx]
    px = np.asarray(codec.values(idx, xname), dtype=float)
    py = np.asarray(codec.values(idx, yname), dtype=float)
    pt = np.asarray(codec.values(idx, clock), dtype=float)
    # Draw only the states where steps were taken, plus the last live one.
    k = int(live.sum())
    px, py, pt = px[:k], py[:k], pt[:k]
    if k >= 2:
        segs = np.stack([np.column_stack([px[:-1], py[:-1]]), np.column_stack([px[1:], py[1:]])], axis=1)
        moving = np.any(segs[:, 0] != segs[:, 1], axis=1)
        lc = LineCollection(segs[moving], cmap=time_cmap, norm=tnorm, lw=3, capstyle="round", zorder=3)
        lc.set_array(pt[:-1][moving])
        ax.add_collection(lc)
    for s_i in range(min(len(ep.actions), k)):
        _mark_step(ax, model, ep.actions[s_i], int(idx[s_i]), (px[s_i], py[s_i], pt[s_i]), vmax_t)
    if k:
        ax.plot(px[0], py[0], "o", ms=11, mfc="white", mec="k", mew=2, zorder=6)
        ax.annotate(f"start {clock}={int(pt[0])}", (px[0], py[0]), xytext=(7, 7), textcoords="offset points", fontsize=7,
                    zorder=9, bbox=_BOX)
        ax.plot(px[-1], py[-1], "s", ms=10, mfc="none", mec="k", mew=2, zorder=6)
        ax.annotate(f"end {clock}={int(pt[-1])}", (px[-1], py[-1]), xytext=(-52, 6), textcoords="offset points",
                    fontsize=7, zorder=9, bbox=_BOX)
    if ep.options:
        prev = None
        for s_i, o in enumerate(ep.options[:k]):
            if o != prev:
                ax.plot(px[s_i], py[s_i], "D", ms=7, mfc="#ff7f0e", mec="k", zorder=7)
                ax.annotate(f"→{o}", (px[s_i], py[s_i]), xytext=(-22, 5), textcoords="offset points", fontsize=7,
                            color="#a04000", zorder=9, bbox=_BOX)
            prev = o
    secs = f", solved in {ep.compute_seconds:.3g} s" if ep.compute_seconds is not None else ""
    ax.set_title(f"{ep.title}\ndiscounted return {ep.ret:.4f}{secs}", fontsize=10)


def _mark_step(ax, model: CompiledModel, action: str, state: int, where, vmax_t: float) -> None:
    """The mark of one step: a measurement, a collected or drilled target, a smaller target reward, an obstacle."""
    x, y, t = where
    clock = model.clock
    parts = model.reward_parts
    a = model.action_names.index(action)
    tg_r = sum(float(parts[nm][state, a]) for nm in parts.by_tag("tgts"))
    ob_r = sum(float(parts[nm][state, a]) for nm in parts.by_tag("obst"))
    if _is_measure(action):
        ax.plot(x + 0.2, y + 0.2, marker="^", ms=9, mfc="#1f77b4", mec="k", zorder=5)
        ax.annotate(f"M {clock}={int(t)}", (x + 0.2, y + 0.2), xytext=(5, 3), textcoords="offset points",
                    fontsize=6.5, color="#08306b", zorder=9, bbox=_BOX)
    elif _is_drill(action) or tg_r >= 0.5 * vmax_t:
        ax.plot(x, y, marker="*", ms=16, mfc="gold", mec="k", zorder=5)
        ax.annotate(f"{'D ' if _is_drill(action) else ''}+{tg_r:g} {clock}={int(t)}", (x, y), xytext=(7, -12),
                    textcoords="offset points", fontsize=6.5, zorder=9, bbox=_BOX)
    elif tg_r > 0:
        ax.plot(x, y, marker="P", ms=8, mfc="#98df8a", mec="k", zorder=5)
    if ob_r < 0:
        ax.plot(x - 0.2, y - 0.2, marker="x", ms=6, mew=2, color="#d62728", zorder=5)


def _episode_legend(clock: str, with_options: bool) -> list:
    """The legend's handles of :func:`render_episodes`."""
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(color="#7f0000", label="permanent obstacle (all times)"),
        Patch(color=plt.get_cmap("Reds")(0.45), label=f"shadow during the episode (number: from {clock}=)"),
        Patch(facecolor=plt.get_cmap("Greens")(0.9), edgecolor="k", label="target (value; last time it pays)"),
        Line2D([], [], marker="o", ls="", mfc="white", mec="k", label="start"),
        Line2D([], [], marker="s", ls="", mfc="none", mec="k", label="end (last step)"),
        Line2D([], [], marker="^", ls="", mfc="#1f77b4", mec="k", label="measurement"),
        Line2D([], [], marker="*", ls="", ms=12, mfc="gold", mec="k", label="target collected / drilled"),
        Line2D([], [], marker="x", ls="", color="#d62728", mew=2, label="step on an obstacle or in shadow"),
    ]
    if with_options:
        handles.append(Line2D([], [], marker="D", ls="", mfc="#ff7f0e", mec="k", label="bi-level decision: next option"))
    return handles


_BOX = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75)


def _short_state(model: CompiledModel, index: int) -> str:
    """The state without components at their (unique) initial value, except the clock."""
    st = model.codec.state(index)
    defaults = model.init_defaults()
    shown = {}
    for c in model.codec.components:
        v = st[c.name]
        if c.name == model.clock or c.name not in defaults or c.digit(v) != defaults[c.name]:
            shown[c.name] = v
    from ..values import format_state

    return format_state(shown)
