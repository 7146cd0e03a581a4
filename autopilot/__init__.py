"""The embedded PX4-compatible autopilot: the flight stack (``flight/``, no sockets) and its
MAVLink side (``mavlink/``), run together by ``process``. See autopilot/README.md."""
