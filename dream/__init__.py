"""The `dream` command line and the tools that drive whole fleets (run, bench)."""
