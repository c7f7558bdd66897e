"""The base layer: what every package may import, importing none of them (runtime helpers, stats,
the robot platform's numbers)."""
