"""Pure dynamic models (no bus, no clock, no I/O) and the nodes that serve them."""
