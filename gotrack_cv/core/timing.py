"""Stage timing: ``with timings.stage("render"): ...`` adds the stage's wall-clock ms to a dict."""
from __future__ import annotations

import time
from contextlib import contextmanager


class Timings:
    """Milliseconds per named stage, summed over repeated stages.

    ``ms`` is the dict written to (a new one by default; pass an existing dict to accumulate
    into it, e.g. a result's ``timings`` field).
    """

    def __init__(self, ms: dict | None = None):
        self.ms: dict[str, float] = {} if ms is None else ms

    @contextmanager
    def stage(self, name: str):
        """Times the ``with`` block and adds it to ``ms[name]`` (also when the block raises)."""
        t0 = time.perf_counter()
        try:
            yield self
        finally:
            self.add(name, (time.perf_counter() - t0) * 1e3)

    def add(self, name: str, ms: float) -> None:
        """Adds ``ms`` milliseconds to stage ``name``."""
        self.ms[name] = self.ms.get(name, 0.0) + float(ms)

    def merge(self, other) -> None:
        """Adds every stage of ``other`` (a :class:`Timings` or a dict of ms)."""
        for k, v in (other.ms if isinstance(other, Timings) else other).items():
            self.add(k, v)
