"""End to end: the demo, fault runs and accuracy runs on the mock and the real autopilots, log analysis."""
