"""Stand-ins for the real things: the SITL harness (real autopilots in network namespaces)."""
