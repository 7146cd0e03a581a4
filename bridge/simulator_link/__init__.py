"""PX4's simulator link (HIL over TCP 4560+i): the codec of its messages, the vehicle's server
end and the autopilot's client end."""
