"""What the commands share at run time: run directories, child processes, option helpers
(Zenoh, signing), process hosting, telemetry wiring."""
