"""Real PX4 SITL on loopback: start, wait for, and stop a PX4 build."""
