"""The bridge plugin: the bus of one runtime extended to others over Zenoh (split deployments)."""
