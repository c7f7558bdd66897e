"""Summaries of measured values, in one form for every report and benchmark."""

from __future__ import annotations

import numpy as np


def percentiles(values: list[float]) -> dict[str, float]:
    """p50, p99 and the count of `values`, rounded for a report (zeros when there is nothing)."""
    if not values:
        return {"p50": 0.0, "p99": 0.0, "n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "n": len(values)}
