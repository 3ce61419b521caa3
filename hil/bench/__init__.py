"""The bench: builds the co-simulation graph from a config, runs it safely, writes the run folder."""
