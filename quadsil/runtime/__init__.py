"""What the commands share at run time: run directories, process hosting, telemetry wiring."""
