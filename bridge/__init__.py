"""The links between the parts: the simulator link, the offboard node, Zenoh, the PX4 SITL
launcher, MAVLink framing and signing, and the one frame-conversion module."""
