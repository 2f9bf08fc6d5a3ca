"""The mission state machine (pytransitions, hierarchical) as data: states and the transition table.

One-word state names: pytransitions joins nested names with "_", so `flight` has the
children `hover`, `waypoint` and `realign` (full names `flight_hover`, ...). Transitions are
queued, so a trigger fired inside a callback runs after the current transition. Guards
(`conditions`) and effects (`after`) are methods of the model, the Executive.
"""

from __future__ import annotations

from transitions.extensions import HierarchicalMachine

STATES = [
    "preflight",
    "takeoff",
    "acquire",
    {"name": "flight", "children": ["hover", "waypoint", "realign"], "initial": "hover"},
    "safethrust",
    "land",
    "blindland",
    "landed",
    "abort",
    "emergency",
]
FINAL_STATES = ("landed", "abort", "emergency")
AIRBORNE_STATES = ("takeoff", "acquire", "flight_hover", "flight_waypoint", "flight_realign",
                   "safethrust", "land", "blindland")
TRACKED = ["acquire", "flight_hover", "flight_waypoint", "flight_realign"]

# Order matters: for one trigger and source, the first transition whose guards pass is taken.
TRANSITIONS = [
    # preflight
    dict(trigger="start", source="preflight", dest="takeoff", conditions="preflight_ok", after="begin_takeoff"),
    dict(trigger="start", source="preflight", dest="abort", unless="preflight_ok", after="refuse_takeoff"),
    # blind takeoff and map acquire
    dict(trigger="refused", source="takeoff", dest="abort", after="cut_motors"),
    dict(trigger="tracking", source="takeoff", dest="acquire", conditions="pose_good", after="engage_controller"),
    dict(trigger="timeout", source="takeoff", dest="blindland", after="note_degraded"),
    dict(trigger="map_ready", source="acquire", dest="flight", conditions="map_metric", after="hover_at_takeoff"),
    dict(trigger="timeout", source="acquire", dest="acquire", conditions="acquire_retry_left", after="retry_acquire"),
    dict(trigger="timeout", source="acquire", dest="blindland", after="note_degraded"),
    # tracked flight: hover, waypoints, realign
    dict(trigger="converged", source="flight_hover", dest="flight_realign", conditions="realign_due"),
    dict(trigger="converged", source="flight_hover", dest="flight_waypoint", conditions="waypoints_left",
         after="fly_to_waypoint"),
    dict(trigger="converged", source="flight_hover", dest="land", conditions="plan_lands", after="begin_land"),
    dict(trigger="reached", source="flight_waypoint", dest="flight_realign", conditions="realign_due",
         after="waypoint_done"),
    dict(trigger="reached", source="flight_waypoint", dest="flight_waypoint", conditions="more_waypoints",
         after=["waypoint_done", "fly_to_waypoint"]),
    dict(trigger="reached", source="flight_waypoint", dest="flight_hover", after="waypoint_done"),
    dict(trigger="timeout", source="flight_waypoint", dest="land", after=["note_degraded", "begin_land"]),
    dict(trigger="realigned", source="flight_realign", dest="flight_waypoint", conditions="waypoints_left",
         after="fly_to_waypoint"),
    dict(trigger="realigned", source="flight_realign", dest="flight_hover"),
    # failsafe actions (the policy fires these; the most severe wins)
    dict(trigger="fs_hold", source="flight_waypoint", dest="flight_hover", after="hold_here"),
    dict(trigger="fs_safethrust", source=TRACKED, dest="safethrust", after="begin_safe_thrust"),
    dict(trigger="recovered", source="safethrust", dest="flight_hover", conditions="pose_good",
         after="engage_controller"),
    dict(trigger="timeout", source="safethrust", dest="blindland", after="note_degraded"),
    dict(trigger="fs_land", source=TRACKED, dest="land", after=["note_degraded", "begin_land"]),
    dict(trigger="lost", source="land", dest="blindland", after="note_degraded"),
    dict(trigger="fs_blindland", source=TRACKED + ["safethrust", "land"], dest="blindland", after="note_degraded"),
    dict(trigger="fs_disarm", source=list(AIRBORNE_STATES) + ["preflight"], dest="emergency", after="cut_motors"),
    # operator commands (a ground station: abort lands now, pause holds position until resume)
    dict(trigger="op_abort", source=TRACKED, dest="land", after=["note_degraded", "begin_land"]),
    dict(trigger="op_abort", source=["takeoff", "safethrust"], dest="blindland", after="note_degraded"),
    dict(trigger="op_pause", source="flight_waypoint", dest="flight_hover", after="hold_here"),
    # the end
    dict(trigger="touchdown", source=["land", "blindland"], dest="landed", after="cut_motors"),
]


def build_machine(model) -> HierarchicalMachine:
    """Attach the mission machine to `model`; returns the machine (the model gets `state` and triggers)."""
    return HierarchicalMachine(model=model, states=STATES, transitions=TRANSITIONS, initial="preflight",
                               queued=True, auto_transitions=False, ignore_invalid_triggers=True,
                               after_state_change="on_state_change")


def live_transitions(machine: HierarchicalMachine) -> list[tuple[str, str, str, str]]:
    """(source, trigger, dest, guard) for every transition of the live machine, in table order."""
    initial_child = {s["name"]: f"{s['name']}_{s['initial']}" for s in STATES if isinstance(s, dict)}
    rows = []
    for trigger, event in machine.events.items():
        for source, transitions in event.transitions.items():
            for t in transitions:
                guard = " and ".join(("" if c.target else "not ") + str(c.func) for c in t.conditions)
                dest = t.dest or source
                rows.append((source, trigger, initial_child.get(dest, dest), guard))
    return rows


def mermaid(machine: HierarchicalMachine) -> str:
    """The state diagram as mermaid text, drawn from the live machine."""
    lines = ["stateDiagram-v2", "    [*] --> preflight"]
    for state in STATES:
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
        lines.append(f"    {final} --> [*]")
    return "\n".join(lines) + "\n"
