"""Progress and cancel for a long computation (pure Python): the bake's clock."""

from __future__ import annotations

import time

__all__ = ["BakeCancelled", "ProgressClock"]


class BakeCancelled(Exception):
    """Raised by ``bake_transfer`` when its ``cancel()`` callback returned True."""


class ProgressClock:
    """Progress/cancel bookkeeping shared by the passes of one bake.

    ``progress(fraction, rays_per_s)`` is called at most every ``interval`` seconds (from
    ``advance`` and ``tick``), ``cancel()`` polled at each of them; a True raises
    ``BakeCancelled``. ``total`` work units make the whole; ``rays`` counts the rays cast.
    """

    def __init__(self, progress, cancel, interval: float, total_units: float = 1.0):
        self.progress, self.cancel, self.interval = progress, cancel, interval
        self.total = max(total_units, 1.0)
        self.done = 0.0
        self.rays = 0
        self.t0 = time.perf_counter()
        self.last = self.t0

    def poll(self):
        if self.cancel is not None and self.cancel():
            raise BakeCancelled("the bake was cancelled")

    def rate(self) -> float:
        dt = time.perf_counter() - self.t0
        return self.rays / dt if dt > 0 else 0.0

    def advance(self, units: float, cast: int):
        """``units`` of work done, ``cast`` rays among them; reports when the interval is up."""
        self.done += units
        self.rays += cast
        now = time.perf_counter()
        if self.progress is not None and now - self.last >= self.interval:
            self.last = now
            self.progress(min(1.0, self.done / self.total), self.rate())
        self.poll()

    def tick(self):
        """Report progress without new work (long set-up phases)."""
        self.advance(0.0, 0)
