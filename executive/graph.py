"""`executive graph`: the state diagram drawn from the live machine, as mermaid text and a PNG.

The PNG is pytransitions' own diagram (transitions.extensions.diagrams, graphviz engine): the `flight` superstate
as a cluster with its initial child, guards on the edges (`[guard & !unless]`), the machine's initial state entered
from a start point, the final states with a double border. Rendering needs graphviz's `dot` (Debian: `apt-get
install graphviz`); without it the diagram's DOT source is written instead and the command says so.
"""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

from transitions.extensions import HierarchicalMachine

from executive.machine import TRANSITIONS, build_machine, mermaid
from executive.phases import SHIPPED, groups_of
from executive.vocabulary import FINAL_STATES, State

DEFAULT_NAME = "state_machine.png"


class _Model:
    """A bare model: the machine needs one to exist; guards are never evaluated here."""


def shipped_machine(machine_cls=HierarchicalMachine) -> HierarchicalMachine:
    """The machine of the shipped phases and table, on a bare model, built by `machine_cls`."""
    rows = TRANSITIONS + tuple(row for p in SHIPPED for row in p.rows)
    return build_machine(_Model(), None, [p.state for p in SHIPPED], rows, groups_of(SHIPPED), lambda: None,
                         machine_cls=machine_cls)


def diagram():
    """pytransitions' graphviz diagram of the shipped machine (a graphviz.Digraph), with start and final marks."""
    from transitions.extensions import HierarchicalGraphMachine

    graph_machine = functools.partial(HierarchicalGraphMachine, graph_engine="graphviz", show_conditions=True,
                                      title="mission state machine (drawn from the live machine)")
    graph = shipped_machine(graph_machine).models[0].get_graph()
    graph.node("start", label="", shape="circle", style="filled", fillcolor="black", width="0.25")
    graph.edge("start", str(State.PREFLIGHT), label="initial")
    graph.node(str(State.PREFLIGHT), style="rounded,filled,bold", fillcolor="white", color="black", peripheries="1")
    for final in FINAL_STATES:
        graph.node(str(final), peripheries="2")
    graph.graph_attr.update(fontsize="11", nodesep="0.35", ranksep="0.5")
    graph.edge_attr.update(fontsize="9")
    return graph


def png_path(given: str) -> Path:
    """The file to write: the given path, or DIR/state_machine.png for an existing directory (or a path ending
    in a slash)."""
    path = Path(given)
    if path.is_dir() or given.endswith(("/", "\\")):
        return path / DEFAULT_NAME
    return path


def draw_png(path: Path) -> Path:
    """Render the diagram to `path` with graphviz's dot; without dot write the DOT source beside it and raise
    ValueError saying so (no PNG is claimed that was not written)."""
    graph = diagram()
    path.parent.mkdir(parents=True, exist_ok=True)
    if shutil.which("dot") is None:
        source = path.with_suffix(".gv")
        source.write_text(graph.source)
        raise ValueError(f"--png {path}: graphviz's dot is not installed (Debian: apt-get install graphviz), so no "
                         f"PNG was written; the diagram's DOT source is in {source} (dot -Tpng {source})")
    path.write_bytes(graph.pipe(format="png"))
    return path


def graph_command(png: str | None) -> int:
    print(mermaid(shipped_machine()), end="")
    if png:
        written = draw_png(png_path(png))
        print(f"%% wrote {written} ({written.stat().st_size} bytes)")
    return 0
