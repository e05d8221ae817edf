"""What the benchmarks share: a wrapper that adds a function's time to a running total."""

from __future__ import annotations

import time


def timed(function, totals: dict, key: str):
    """``function`` that adds the seconds of every call to ``totals[key]``."""
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            totals[key] = totals.get(key, 0.0) + time.perf_counter() - start
    return wrapper
