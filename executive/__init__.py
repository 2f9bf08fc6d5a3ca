"""Mission executive for GPS-denied MAVs: state machine, mission model, CLI and controllers."""
