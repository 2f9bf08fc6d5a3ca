"""The mission state machine (pytransitions, hierarchical) as data: the transition table and its build.

One-word child names: pytransitions joins nested names with "_", so the `flight` superstate has
the children `hover`, `waypoint` and `realign` (full names `flight_hover`, ...). Transitions are
queued, so a trigger fired inside a callback runs after the current transition. Guards and effects
are functions of the mission context (executive.rules); a phase may bring rows of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from transitions.extensions import HierarchicalMachine

from enum import StrEnum

from executive import rules
from executive.failsafe import Action
from executive.vocabulary import FINAL_STATES, State, Trigger

Rule = Callable[..., object]
SUPERSTATES = {State.FLIGHT: State.HOVER}  # superstate -> initial child


class Group(StrEnum):
    """A row source that stands for every phase of a kind, so a new phase gets the failsafe rows too."""

    TRACKED = "<tracked>"  # phases flying closed loop on the pose (Phase.tracked)
    AIRBORNE = "<airborne>"  # phases in which the vehicle may be off the ground (Phase.airborne)


@dataclass(frozen=True)
class Row:
    """One transition: for one trigger and source, the first row whose guards pass is taken."""

    trigger: str
    source: str | tuple[str, ...]
    dest: str
    guard: Rule | None = None  # must be true
    unless: Rule | None = None  # must be false
    effects: tuple[Rule, ...] = ()

    def sources(self, groups: dict[Group, tuple[str, ...]]) -> tuple[str, ...]:
        """The source states, groups expanded."""
        given = (self.source,) if isinstance(self.source, str) else tuple(self.source)
        return tuple(s for g in given for s in (groups[g] if isinstance(g, Group) else (g,)))


T, S, G, r = Trigger, State, Group, rules
TRANSITIONS: tuple[Row, ...] = (
    # preflight
    Row(T.START, S.PREFLIGHT, S.TAKEOFF, guard=r.preflight_ok, effects=(r.begin_takeoff,)),
    Row(T.START, S.PREFLIGHT, S.ABORT, unless=r.preflight_ok, effects=(r.refuse_takeoff,)),
    # blind takeoff and map acquire
    Row(T.REFUSED, S.TAKEOFF, S.ABORT, effects=(r.cut_motors,)),
    Row(T.TRACKING, S.TAKEOFF, S.ACQUIRE, guard=r.pose_good, effects=(r.engage_controller,)),
    Row(T.TIMEOUT, S.TAKEOFF, S.BLINDLAND, effects=(r.note_degraded,)),
    Row(T.MAP_READY, S.ACQUIRE, S.FLIGHT, guard=r.map_metric, effects=(r.hover_at_takeoff,)),
    Row(T.TIMEOUT, S.ACQUIRE, S.ACQUIRE, guard=r.acquire_retry_left, effects=(r.retry_acquire,)),
    Row(T.TIMEOUT, S.ACQUIRE, S.BLINDLAND, effects=(r.note_degraded,)),
    # tracked flight: hover, waypoints, realign
    Row(T.CONVERGED, S.HOVER, S.REALIGN, guard=r.realign_due),
    Row(T.CONVERGED, S.HOVER, S.WAYPOINT, guard=r.waypoints_left, effects=(r.fly_to_waypoint,)),
    Row(T.CONVERGED, S.HOVER, S.LAND, guard=r.plan_lands),
    Row(T.REACHED, S.WAYPOINT, S.REALIGN, guard=r.realign_due, effects=(r.waypoint_done,)),
    Row(T.REACHED, S.WAYPOINT, S.WAYPOINT, guard=r.more_waypoints, effects=(r.waypoint_done, r.fly_to_waypoint)),
    Row(T.REACHED, S.WAYPOINT, S.HOVER, effects=(r.waypoint_done,)),
    Row(T.TIMEOUT, S.WAYPOINT, S.LAND, effects=(r.note_degraded,)),
    Row(T.REALIGNED, S.REALIGN, S.HOVER, guard=r.excitation_wanted),
    Row(T.REALIGNED, S.REALIGN, S.WAYPOINT, guard=r.waypoints_left, effects=(r.fly_to_waypoint,)),
    Row(T.REALIGNED, S.REALIGN, S.HOVER),
    Row(T.TIMEOUT, S.REALIGN, S.HOVER, guard=r.realign_retry_left, effects=(r.realign_failed,)),
    Row(T.TIMEOUT, S.REALIGN, S.LAND, effects=(r.note_degraded,)),
    # failsafe actions (the policy fires these; the most severe wins)
    Row(T.FS_HOLD, S.WAYPOINT, S.HOVER, effects=(r.hold_here,)),
    Row(T.FS_SAFETHRUST, G.TRACKED, S.SAFETHRUST),
    Row(T.RECOVERED, S.SAFETHRUST, S.LAND, guard=r.pose_good_on_a_leg_lost_too_often,
        effects=(r.engage_controller, r.note_degraded)),
    Row(T.RECOVERED, S.SAFETHRUST, S.HOVER, guard=r.pose_good, effects=(r.engage_controller,)),
    Row(T.TIMEOUT, S.SAFETHRUST, S.BLINDLAND, effects=(r.note_degraded,)),
    Row(T.FS_LAND, G.TRACKED, S.LAND, effects=(r.note_degraded,)),
    Row(T.LOST, S.LAND, S.BLINDLAND, effects=(r.note_degraded,)),
    Row(T.RECOVERED, S.BLINDLAND, S.LAND, guard=r.map_metric, effects=(r.engage_controller,)),
    Row(T.FS_LAND, S.BLINDLAND, S.LAND, guard=r.metric_pose_above_blind_height, effects=(r.engage_controller,)),
    Row(T.FS_BLINDLAND, (G.TRACKED, S.SAFETHRUST, S.LAND), S.BLINDLAND, effects=(r.note_degraded,)),
    Row(T.FS_DISARM, (G.AIRBORNE, S.PREFLIGHT), S.EMERGENCY, effects=(r.emergency_stop,)),
    # operator commands (a ground station: abort lands now, pause holds position until resume)
    Row(T.OP_ABORT, G.TRACKED, S.LAND, effects=(r.note_degraded,)),
    Row(T.OP_ABORT, (S.TAKEOFF, S.SAFETHRUST), S.BLINDLAND, effects=(r.note_degraded,)),
    Row(T.OP_PAUSE, S.WAYPOINT, S.HOVER, effects=(r.hold_here,)),
    # the end
    Row(T.TOUCHDOWN, (S.LAND, S.BLINDLAND), S.LANDED, effects=(r.cut_motors,)),
)

FAILSAFE_TRIGGERS = {Action.DISARM: T.FS_DISARM, Action.BLIND_LAND: T.FS_BLINDLAND, Action.SAFE_THRUST:
                     T.FS_SAFETHRUST, Action.LAND: T.FS_LAND, Action.HOLD: T.FS_HOLD}
"""The trigger each failsafe action fires (NONE fires none)."""


class _Bound:
    """A rule bound to the context, named after the rule (the diagram and `live_transitions` show it)."""

    def __init__(self, rule: Rule, ctx: object) -> None:
        self.rule, self.ctx = rule, ctx
        self.__name__ = rule.__name__

    def __call__(self, *_args, **_kwargs) -> object:
        return self.rule(self.ctx)

    def __str__(self) -> str:
        return self.__name__


def state_tree(states: Iterable[str]) -> list:
    """pytransitions' state list: `parent_child` names nested under their superstate, in the given order."""
    tree: list = []
    children: dict[str, list[str]] = {}
    for name in states:
        parent, _, child = name.partition("_")
        if parent in SUPERSTATES and child:
            if parent not in children:
                children[parent] = []
                tree.append({"name": parent, "children": children[parent],
                             "initial": SUPERSTATES[parent].partition("_")[2]})
            children[parent].append(child)
        else:
            tree.append(name)
    return tree


def build_machine(model, ctx, states: Iterable[str], rows: Iterable[Row], groups: dict[Group, tuple[str, ...]],
                  on_change: Callable[[], None], machine_cls: Callable[..., HierarchicalMachine] = HierarchicalMachine
                  ) -> HierarchicalMachine:
    """Attach the mission machine to `model` (it gets `state` and the triggers); rules are called on `ctx`.
    `machine_cls` builds it (the diagram passes pytransitions' HierarchicalGraphMachine)."""
    transitions = []
    for row in rows:
        spec = dict(trigger=str(row.trigger), source=[str(s) for s in row.sources(groups)], dest=str(row.dest),
                    after=[_Bound(e, ctx) for e in row.effects])
        if row.guard is not None:
            spec["conditions"] = [_Bound(row.guard, ctx)]
        if row.unless is not None:
            spec["unless"] = [_Bound(row.unless, ctx)]
        transitions.append(spec)
    return machine_cls(model=model, states=state_tree(str(s) for s in states), transitions=transitions,
                               initial=str(State.PREFLIGHT), queued=True, auto_transitions=False,
                               ignore_invalid_triggers=True, after_state_change=[lambda *_: on_change()])


def live_transitions(machine: HierarchicalMachine) -> list[tuple[str, str, str, str]]:
    """(source, trigger, dest, guard) for every transition of the live machine, in table order."""
    initial_child = {s["name"]: f"{s['name']}_{s['initial']}" for s in machine_states(machine) if isinstance(s, dict)}
    rows = []
    for trigger, event in machine.events.items():
        for source, transitions in event.transitions.items():
            for t in transitions:
                guard = " and ".join(("" if c.target else "not ") + str(c.func) for c in t.conditions)
                dest = t.dest or source
                rows.append((source, trigger, initial_child.get(dest, dest), guard))
    return rows


def machine_states(machine: HierarchicalMachine) -> list:
    """The machine's states as the nested list it was built from (superstates as dicts)."""
    out: list = []
    for name, state in machine.states.items():
        if state.states:
            out.append({"name": name, "children": list(state.states), "initial": state.initial})
        else:
            out.append(name)
    return out


def mermaid(machine: HierarchicalMachine) -> str:
    """The state diagram as mermaid text, drawn from the live machine."""
    lines = ["stateDiagram-v2", f"    [*] --> {State.PREFLIGHT}"]
    for state in machine_states(machine):
        if isinstance(state, dict):
            lines.append(f"    state {state['name']} {{")
            lines.append(f"        [*] --> {state['name']}_{state['initial']}")
            for child in state["children"]:
                lines.append(f"        {state['name']}_{child}: {child}")
            lines.append("    }")
    for source, trigger, dest, guard in live_transitions(machine):
        label = trigger + (f" [{guard}]" if guard else "")
        lines.append(f"    {source} --> {dest}: {label}")
    for final in FINAL_STATES:
        if final in machine.get_nested_state_names():
            lines.append(f"    {final} --> [*]")
    return "\n".join(lines) + "\n"
