"""The experiments' figures (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import Diagnostic, MdpdslError
from ..files import atomic_write
from .common import SOLVER_LABELS

__all__ = ["pyplot", "plot_tradeoff", "plot_scaling", "save_figure"]

#: Wide, pale lines for the flat reference so that identical bi-level results drawn over it stay visible.
STYLE = {"vi": {"lw": 5, "alpha": 0.45, "ms": 10, "marker": "o"}, "backward": {"lw": 5, "alpha": 0.45, "ms": 10},
         "bl_vi": {"marker": "D"}, "bl_vi_ref": {"marker": "^"}}

COLORS = {"vi": "#1f77b4", "bl_vi": "#d62728", "bl_vi_ref": "#ff7f0e", "qlearning": "#2ca02c", "sarsa": "#9467bd",
          "backward": "#17becf", "bl_backward": "#8c564b"}


def pyplot():
    """matplotlib.pyplot with the Agg backend (imported on first use)."""
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - matplotlib is in the test and plot extras
        raise MdpdslError(Diagnostic("E803", "figures need matplotlib", hint="pip install 'mdpdsl[plot]'")) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    """Write a figure as PNG atomically, then close it."""
    import io

    plt = pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    data = buf.getvalue()
    return atomic_write(path, lambda f: f.write(data))


def _label(solver: str, scoring: Optional[str]) -> str:
    label = SOLVER_LABELS.get(solver, solver)
    if scoring and scoring.startswith("reference"):
        label = "bl_vi_ref (reference algorithm and bookkeeping" + (", reversed fold" if "reversed" in scoring else "") + ")"
    return label


def plot_tradeoff(rows: list, summary: dict, path, title: Optional[str] = None) -> Path:
    """Compute time versus mean discounted return, one line per solver, ±1 standard-error bands."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    solvers = []
    for r in rows:
        if r["solver"] not in solvers:
            solvers.append(r["solver"])
    for s in solvers:
        rs = sorted((r for r in rows if r["solver"] == s), key=lambda r: float(r["cap"]))
        x = np.array([float(r["compute_seconds"]) for r in rs])
        y = np.array([float(r["mean"]) for r in rs])
        e = np.array([float(r["stderr"]) for r in rs])
        c = COLORS.get(s, None)
        st = STYLE.get(s, {})
        ax.plot(x, y, "-", marker=st.get("marker", "o"), color=c, ms=min(st.get("ms", 4), 8), lw=min(st.get("lw", 1.5), 4),
                alpha=st.get("alpha", 1.0), label=_label(s, rs[0].get("scoring")))
        ax.fill_between(x, y - e, y + e, color=c, alpha=0.2, lw=0)
    if summary.get("optimum_on_starts") is not None:
        ax.axhline(summary["optimum_on_starts"], color="k", ls=":", lw=1,
                   label=f"optimum (exact), same starts: {summary['optimum_on_starts']:.2f}")
    ax.set_xscale("log")
    ax.set_xlabel("compute time (s, log scale; solve only)")
    ax.set_ylabel(f"mean discounted return ({summary.get('sims', '?')} episodes)")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title or _title(summary), fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    fig.text(0.01, -0.02, "bands: ±1 standard error of the mean; points: iteration caps (episodes for the TD learners)",
             fontsize=7, color="0.35")
    return save_figure(fig, path)


def _title(summary: dict) -> str:
    params = ", ".join(f"{k}={v}" for k, v in (summary.get("params") or {}).items())
    return (f"{summary.get('model', '')}{' (' + params + ')' if params else ''}: "
            f"{summary.get('states', 0):,} states, {summary.get('clock_layers', '?')} clock layers")


def plot_scaling(rows: list, summary: dict, path, title: Optional[str] = None) -> Path:
    """Mean return (solid, left axis) and compute time (dashed, right axis, log) per problem size."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    ax2 = ax.twinx()
    sizes = []
    for r in rows:
        if r["size"] not in sizes:
            sizes.append(r["size"])
    sizes.sort(key=float)
    labels = {}
    for r in rows:
        labels[r["size"]] = r.get("label") or str(r["size"])
    xs = np.arange(len(sizes))
    solvers = []
    for r in rows:
        if r["solver"] not in solvers:
            solvers.append(r["solver"])
    handles = []
    for s in solvers:
        by = {r["size"]: r for r in rows if r["solver"] == s}
        idx = [i for i, z in enumerate(sizes) if z in by]
        y = np.array([float(by[sizes[i]]["mean"]) for i in idx])
        e = np.array([float(by[sizes[i]]["stderr"]) for i in idx])
        t = np.array([float(by[sizes[i]]["compute_seconds"]) for i in idx])
        c = COLORS.get(s)
        lab = _label(s, by[sizes[idx[0]]].get("scoring"))
        wide = STYLE.get(s, {})
        h, = ax.plot(xs[idx], y, "-", marker=wide.get("marker", "o"), color=c, lw=wide.get("lw", 1.8),
                     ms=wide.get("ms", 5), alpha=wide.get("alpha", 1.0), label=f"{lab}: return")
        ax.fill_between(xs[idx], y - e, y + e, color=c, alpha=0.15, lw=0)
        h2, = ax2.plot(xs[idx], t, "--", marker=wide.get("marker", "s"), color=c, lw=1.2, ms=4,
                       label=f"{lab}: compute time")
        handles += [h, h2]
    ax.set_xticks(xs)
    ax.set_xticklabels([labels[z] for z in sizes], fontsize=8)
    ax.set_xlabel("problem size (bands: ±1 standard error of the mean return)")
    ax.set_ylabel(f"mean discounted return ({summary.get('sims', '?')} episodes), solid")
    ax2.set_ylabel("compute time (s, log scale; solve only), dashed")
    ax2.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"{summary.get('model', '')}: flat versus bi-level as the grid grows", fontsize=10)
    ax.legend(handles=handles, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    return save_figure(fig, path)
