"""A stopwatch of named steps: wall seconds per step, summed when a step runs again.

    watch = Stopwatch()
    with watch.step("metrics"):
        ...
    watch.seconds        # {"metrics": 12.3}
    watch.finish()       # the same, plus "total_s" since the watch was made

Used for the timing records of the cluster selection (`spodify.selection`) and of an
evaluation (`spodify.pipeline.evaluate`, metrics.json's `stage_seconds`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["Stopwatch"]


class Stopwatch:
    """Seconds per named step (summed over repeats), in the order steps first end."""

    def __init__(self) -> None:
        self.t_start = time.perf_counter()
        self.seconds: dict[str, float] = {}

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def finish(self) -> dict[str, float]:
        """The steps' seconds and "total_s", the seconds since the watch was made."""
        self.seconds["total_s"] = time.perf_counter() - self.t_start
        return self.seconds
