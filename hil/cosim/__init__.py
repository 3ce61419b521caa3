"""Co-simulation: the master (integer ticks, multi-rate blocks, observers, manipulators, clocks)."""
