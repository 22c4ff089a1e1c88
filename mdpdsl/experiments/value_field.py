"""Figures of grid models without a clock: the optimal value field with the policy, and episodes over it.

A clock-free model (``slippery_grid``) has no reward field over time to draw
(:mod:`.render`); what shows it is the optimal value of each cell and the
action the optimal policy takes there -- Russell and Norvig's Figures 17.2 and
17.3 for their 4x3 world.  A cell's value is the best value of its live
(non-terminal) states over the other components; a cell without a live state
(a wall, or only absorbing states) is blank.  Episodes are drawn over that
field, coloured by step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..model import CompiledModel
from .plots import pyplot, save_figure
from .render import Episode

__all__ = ["ValueField", "value_field", "render_value_field", "render_static_episodes", "arrow"]

#: Arrows for the usual names of grid moves; other actions are shown by name.
_ARROWS = {"north": "↑", "up": "↑", "south": "↓", "down": "↓", "east": "→", "right": "→", "west": "←", "left": "←"}


def arrow(action: str) -> str:
    """The arrow of a move (``north``/``up`` -> ``↑``, ...), or the action's name."""
    return _ARROWS.get(action.lower(), action)


@dataclass
class ValueField:
    """Per grid cell, the best value of its live states and the optimal action there (NaN / ``None``: no live state)."""

    xname: str
    yname: str
    xs: np.ndarray
    ys: np.ndarray
    values: np.ndarray  # [x, y]
    actions: list  # [x][y] action name or None
    states: np.ndarray  # [x, y] state index attaining the value, -1 if none


def value_field(model: CompiledModel, values: np.ndarray, actions: np.ndarray, xname: str = "x",
                yname: str = "y") -> ValueField:
    """The :class:`ValueField` of a grid model from a policy's ``values`` and ``actions`` (one per state)."""
    for n in (xname, yname):
        if n not in model.codec.names:
            from ..errors import suggest

            raise MdpdslError(Diagnostic("E804", f"the model has no state component '{n}' to draw as a grid axis",
                                         hint=suggest(n, model.codec.names) or "use --x NAME --y NAME"))
    idx = np.arange(model.n_states)
    xv = np.asarray(model.codec.values(idx, xname)).astype(np.int64)
    yv = np.asarray(model.codec.values(idx, yname)).astype(np.int64)
    xs, ys = np.unique(xv), np.unique(yv)
    xi, yi = np.searchsorted(xs, xv), np.searchsorted(ys, yv)
    live = ~np.asarray(model.terminal, dtype=bool)
    cell = xi * ys.size + yi
    # Highest value first within each cell, then the first state of each cell is its best.
    order = np.lexsort((-np.asarray(values, dtype=np.float64), cell))
    order = order[live[order]]
    first = np.ones(order.size, dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    best = order[first]
    grid_values = np.full((xs.size, ys.size), np.nan)
    grid_states = np.full((xs.size, ys.size), -1, dtype=np.int64)
    grid_values[xi[best], yi[best]] = np.asarray(values)[best]
    grid_states[xi[best], yi[best]] = best
    names = [[None] * ys.size for _ in range(xs.size)]
    for i, j, s in zip(xi[best].tolist(), yi[best].tolist(), best.tolist(), strict=True):
        a = int(actions[s])
        names[i][j] = model.action_names[a] if a >= 0 else None
    return ValueField(xname, yname, xs, ys, grid_values, names, grid_states)


def _draw_field(ax, plt, vf: ValueField, annotate: bool, alpha: float = 1.0):
    extent = (vf.xs[0] - 0.5, vf.xs[-1] + 0.5, vf.ys[0] - 0.5, vf.ys[-1] + 0.5)
    finite = vf.values[np.isfinite(vf.values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="#bdbdbd")
    im = ax.imshow(np.ma.masked_invalid(vf.values).T, origin="lower", extent=extent, cmap=cmap,
                   vmin=lo, vmax=hi if hi > lo else lo + 1e-9, interpolation="nearest", alpha=alpha)
    ax.set_xticks(vf.xs[:: max(1, vf.xs.size // 10)])
    ax.set_yticks(vf.ys[:: max(1, vf.ys.size // 10)])
    ax.set_xlabel(vf.xname)
    ax.set_ylabel(vf.yname)
    if annotate:
        for i, x in enumerate(vf.xs):
            for j, y in enumerate(vf.ys):
                if np.isfinite(vf.values[i, j]):
                    act = vf.actions[i][j]
                    ax.text(x, y + 0.18, arrow(act) if act else "", ha="center", va="center", fontsize=13)
                    ax.text(x, y - 0.22, f"{vf.values[i, j]:.3f}", ha="center", va="center", fontsize=7.5)
    return im


def render_value_field(model: CompiledModel, path, values: np.ndarray, actions: np.ndarray, xname: str = "x",
                       yname: str = "y", title: Optional[str] = None):
    """The optimal value of each cell with the policy's action (arrows for moves); grey cells have no live state."""
    plt = pyplot()
    vf = value_field(model, values, actions, xname, yname)
    size = max(3.0, min(0.9 * max(vf.xs.size, vf.ys.size), 12.0))
    fig, ax = plt.subplots(figsize=(size * vf.xs.size / max(vf.ys.size, 1) + 1.5, size))
    im = _draw_field(ax, plt, vf, annotate=vf.xs.size <= 16 and vf.ys.size <= 16)
    fig.colorbar(im, ax=ax, shrink=0.8).set_label("optimal value (best over the other components)")
    ax.set_title(title or f"{model.name}: optimal values and policy (γ = {model.discount:g})", fontsize=10)
    return save_figure(fig, path)


def render_static_episodes(model: CompiledModel, episodes: list[Episode], path, values: np.ndarray,
                           actions: np.ndarray, xname: str = "x", yname: str = "y", title: Optional[str] = None):
    """Episodes of a clock-free grid model over its value field: the path coloured by step, start, end, rewards."""
    plt = pyplot()
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    vf = value_field(model, values, actions, xname, yname)
    n = len(episodes)
    fig, axes = plt.subplots(1, n, figsize=(6.2 * n, 5.6), squeeze=False)
    longest = max(max(len(ep.actions), 1) for ep in episodes)
    norm = plt.Normalize(0, longest)
    cmap = plt.get_cmap("viridis")
    for ax, ep in zip(axes[0], episodes, strict=True):
        _draw_field(ax, plt, vf, annotate=False, alpha=0.55)
        idx = np.asarray(ep.states, dtype=np.int64)
        px = np.asarray(model.codec.values(idx, xname), dtype=float)
        py = np.asarray(model.codec.values(idx, yname), dtype=float)
        k = len(ep.actions)
        rng = np.random.default_rng(0)  # a little jitter, so that repeated visits of a cell stay visible
        jx, jy = px + rng.uniform(-0.12, 0.12, px.size), py + rng.uniform(-0.12, 0.12, py.size)
        if k >= 1:
            segs = np.stack([np.column_stack([jx[:k], jy[:k]]), np.column_stack([jx[1:k + 1], jy[1:k + 1]])], axis=1)
            lc = LineCollection(segs, cmap=cmap, norm=norm, lw=2.5, zorder=3)
            lc.set_array(np.arange(k))
            ax.add_collection(lc)
        rewards = np.asarray(ep.rewards, dtype=float)
        low = float(np.median(rewards)) if rewards.size else 0.0
        for s_i in range(k):
            # Labels go left of the marker in the right half of the grid, so that they stay inside it.
            right = px[s_i] > (vf.xs[0] + vf.xs[-1]) / 2
            where = dict(textcoords="offset points", fontsize=7, zorder=9, ha="right" if right else "left")
            if rewards[s_i] > 0:
                ax.plot(jx[s_i], jy[s_i], marker="*", ms=16, mfc="gold", mec="k", zorder=5)
                ax.annotate(f"+{rewards[s_i]:g} ({ep.actions[s_i]})", (jx[s_i], jy[s_i]),
                            xytext=(-9 if right else 9, -14), **where)
            elif rewards[s_i] < min(low, 0):
                ax.plot(jx[s_i], jy[s_i], marker="x", ms=9, mew=2, color="#d62728", zorder=5)
                ax.annotate(f"{rewards[s_i]:g} ({ep.actions[s_i]})", (jx[s_i], jy[s_i]),
                            xytext=(-9 if right else 9, 6), **where)
        ax.plot(jx[0], jy[0], "o", ms=11, mfc="white", mec="k", mew=2, zorder=6)
        ax.plot(jx[min(k, px.size - 1)], jy[min(k, py.size - 1)], "s", ms=10, mfc="none", mec="k", mew=2, zorder=6)
        secs = f", solved in {ep.compute_seconds:.3g} s" if ep.compute_seconds is not None else ""
        ax.set_title(f"{ep.title}: {k} steps\ndiscounted return {ep.ret:.4f}{secs}", fontsize=10)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=list(axes[0]), shrink=0.8, pad=0.02).set_label("path colour: step")
    handles = [Line2D([], [], marker="o", ls="", mfc="white", mec="k", label="start"),
               Line2D([], [], marker="s", ls="", mfc="none", mec="k", label="end"),
               Line2D([], [], marker="*", ls="", ms=12, mfc="gold", mec="k", label="positive reward"),
               Line2D([], [], marker="x", ls="", color="#d62728", mew=2, label="reward below the episode's median")]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    start = model.codec.format(int(episodes[0].states[0]))
    fig.suptitle(title or f"{model.name}: episode from {start} over the optimal values (background)", fontsize=11)
    return save_figure(fig, path)
