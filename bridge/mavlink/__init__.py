"""MAVLink pieces every link shares: v2 framing for the fast paths, signing, PX4's enums."""
