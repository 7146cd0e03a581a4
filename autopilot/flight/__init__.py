"""The flight stack of the embedded autopilot: estimator, commander, navigator, position,
attitude and rate control, allocation, parameters and battery. Opens no socket, reads no clock."""
