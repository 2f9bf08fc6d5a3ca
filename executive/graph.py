"""`executive graph`: the state diagram drawn from the live machine, as mermaid text and a PNG."""

from __future__ import annotations

from pathlib import Path

from executive.machine import TRANSITIONS, build_machine, live_transitions, mermaid
from executive.phases import SHIPPED, groups_of
from executive.vocabulary import FINAL_STATES


class _Model:
    """A bare model: the machine needs one to exist; guards are never evaluated here."""


def shipped_machine():
    """The machine of the shipped phases and table, on a bare model."""
    rows = TRANSITIONS + tuple(row for p in SHIPPED for row in p.rows)
    return build_machine(_Model(), None, [p.state for p in SHIPPED], rows, groups_of(SHIPPED), lambda: None)


def draw_png(path: Path) -> None:
    """Render the live machine with networkx and matplotlib (no graphviz needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx

    machine = shipped_machine()
    graph = nx.MultiDiGraph()
    for source, trigger, dest, guard in live_transitions(machine):
        graph.add_edge(source, dest, label=trigger)
    layout = nx.kamada_kawai_layout(graph)
    fig, ax = plt.subplots(figsize=(13, 9))
    colours = ["#f4cccc" if n in FINAL_STATES else "#cfe2f3" for n in graph.nodes]
    nx.draw_networkx_nodes(graph, layout, node_color=colours, node_size=2600, ax=ax)
    nx.draw_networkx_labels(graph, layout, font_size=8, ax=ax)
    nx.draw_networkx_edges(graph, layout, ax=ax, arrows=True, arrowsize=14, node_size=2600,
                           connectionstyle="arc3,rad=0.12")
    labels = {}
    for u, v, data in graph.edges(data=True):
        labels.setdefault((u, v), set()).add(data["label"])
    nx.draw_networkx_edge_labels(graph, layout, edge_labels={k: ", ".join(sorted(v)) for k, v in labels.items()},
                                 font_size=6, ax=ax, connectionstyle="arc3,rad=0.12")
    ax.set_title("Mission state machine (drawn from the live machine)")
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def graph_command(png: str | None) -> int:
    print(mermaid(shipped_machine()), end="")
    if png:
        draw_png(Path(png))
        print(f"%% wrote {png}")
    return 0
