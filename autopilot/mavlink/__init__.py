"""The MAVLink side of the embedded autopilot: its UDP links, the endpoint that answers
commands, parameters and missions, and the telemetry streams."""
