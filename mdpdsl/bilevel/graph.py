"""The high-level decision graph as a networkx graph, and a drawing of it."""

from __future__ import annotations

import networkx as nx

__all__ = ["decision_graph", "draw_decision_graph", "END"]

#: The node that option edges ending the mission point to.
END = "end"


def decision_graph(bl, best_only: bool = False) -> nx.MultiDiGraph:
    """Decision points (nodes: flat codes) and option edges.

    Node attributes: ``value``, ``best`` (option label), ``clock``, ``initial``.
    Edge attributes: ``option``, ``weight`` (probability × γ^τ), ``reward``.
    With ``best_only``, only the options the high-level policy takes.
    """
    high = bl.high
    g = nx.MultiDiGraph()
    clock = bl._clock_of(high.codes)
    roots = set(int(c) for c in bl.roots())
    for code, v, b, t in zip(high.codes, high.values, high.best, clock, strict=True):
        g.add_node(int(code), value=float(v), best=bl.option_labels[b] if b >= 0 else None, clock=int(t),
                   initial=int(code) in roots)
    g.add_node(END, value=0.0, best=None, clock=None, initial=False)
    best = {int(c): int(b) for c, b in zip(high.codes, high.best, strict=True)}
    for code, o, nxt, w, r in high.edges():
        if best_only and best.get(code) != o:
            continue
        g.add_edge(code, END if nxt is None else nxt, option=bl.option_labels[o], weight=w, reward=r)
    return g


def draw_decision_graph(bl, path, max_nodes: int = 400):
    """Draw the policy's decision graph (best options, from the initial states) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..files import atomic_write

    g = decision_graph(bl, best_only=True)
    keep = set()
    for r in bl.roots():
        keep |= nx.descendants(g, int(r)) | {int(r)}
    sub = g.subgraph(list(keep)[:max_nodes]).copy()
    clocks = {n: (d["clock"] if d["clock"] is not None else max((x["clock"] or 0) for _, x in sub.nodes(data=True)) + 1)
              for n, d in sub.nodes(data=True)}
    layers: dict = {}
    for n, t in sorted(clocks.items(), key=lambda kv: kv[1]):
        layers.setdefault(t, []).append(n)
    pos = {}
    for t, nodes in layers.items():
        for i, n in enumerate(nodes):
            pos[n] = (t, i - len(nodes) / 2)
    fig, ax = plt.subplots(figsize=(12, 7))
    colors = ["#2c7fb8" if sub.nodes[n].get("initial") else "#7fcdbb" for n in sub.nodes]
    nx.draw_networkx_nodes(sub, pos, node_size=18, node_color=colors, ax=ax)
    nx.draw_networkx_edges(sub, pos, ax=ax, width=0.4, alpha=0.5, arrows=False)
    labels = {}
    for u, v, d in sub.edges(data=True):
        labels.setdefault((u, v), d["option"])
    if sub.number_of_edges() <= 60:
        nx.draw_networkx_edge_labels(sub, pos, edge_labels=labels, font_size=6, ax=ax)
    ax.set_xlabel(f"{bl.ir.clock.name} at the decision point")
    ax.set_yticks([])
    ax.set_title(f"{bl.ir.name}: high-level decisions of the bi-level policy ({bl.fidelity}); "
                 f"{sub.number_of_nodes()} decision points")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=130))
    plt.close(fig)
    return path
