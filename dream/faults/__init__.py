"""Fault injection: scripted faults (TOML scenarios) that a running fleet must survive, and their verdicts."""
