"""Shared by the benchmark scripts (run as `python benchmarks/NAME.py`)."""

from __future__ import annotations

import time
from collections.abc import Callable


def rate(fn: Callable[[], int], seconds: float) -> float:
    """Calls `fn` (which returns how many units it did) until `seconds` pass; units per second.

    One warm-up call first (caches, lazily built tables)."""
    fn()
    done, t0 = 0, time.perf_counter()
    while True:
        done += fn()
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return done / dt
