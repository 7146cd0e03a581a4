"""quadsil over Zenoh: sessions, telemetry, the mission service and its Python client."""
