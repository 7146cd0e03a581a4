"""The offboard node: a controller flying a mission through an autopilot's API link."""
