"""Passes of rays over chunks of receivers: chunk sizing, casting ahead, waiting with progress.

A bake casts its rays in chunks of receivers (``core.transfer``). This module decides how big a
chunk is and when it is cast; the bake decides what a chunk's rays are (``prepare``), how they
are cast (``cast``) and what is done with the result (``on_result``):

* **Chunk size**: each chunk is sized to take about ``TARGET_CHUNK_SECONDS`` at the rate the
  last one was cast, within ``MIN_CHUNK_RAYS``–``MAX_CHUNK_RAYS`` (the bound that sets a bake's
  peak memory, ``transfer.chunk_memory_bound``), so progress and cancel stay responsive on any
  scene and machine.
* **Casting ahead**: with a concurrent backend (embree releases the GIL while it casts),
  ``CHUNKS_IN_FLIGHT`` chunks are submitted to worker threads ahead of the one being summed, so
  the backend's threads never wait for this one (docs/bake.md, "Backends"). Results are taken in
  submission order, so the bake's sums do not depend on the thread timing.
* **Waiting**: every wait on a worker (a cast, the backend's build) ticks the progress clock,
  which reports progress and polls cancel (``core.progress``).
"""

from __future__ import annotations

import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures import wait as concurrent_wait

#: Upper bound on rays in flight per chunk (sets the peak chunk memory, see
#: ``transfer.chunk_memory_bound``).
MAX_CHUNK_RAYS = 1 << 18
MIN_CHUNK_RAYS = 1 << 12
#: Chunks are sized to take about this long, so progress and cancel stay responsive.
TARGET_CHUNK_SECONDS = 0.08
#: Chunks submitted ahead to a concurrent backend, each cast from its own thread: a third queued
#: chunk hides the GIL waits between embree calls (docs/bake.md, "Backends").
CHUNKS_IN_FLIGHT = 3
#: Progress is reported at most this often (and at least once per chunk after it elapses).
PROGRESS_INTERVAL = 0.1
#: The first chunk's size, before any rate is known.
FIRST_CHUNK_RAYS = 1 << 15


class RayPasses:
    """The chunking and threading state of one bake.

    ``clock`` a ``core.progress.ProgressClock``; ``samples`` rays per receiver. ``executor`` is
    None (every chunk cast on the calling thread, in turn) until :meth:`start_executor`.
    ``unit_cost`` weighs a cast ray on the progress bar (a pass may cost less than a first one).
    """

    def __init__(self, clock, samples: int):
        self.clock, self.samples = clock, samples
        self.chunk_rays = FIRST_CHUNK_RAYS
        self.unit_cost = 1.0
        self.executor = None

    def start_executor(self) -> ThreadPoolExecutor:
        """The worker threads chunks are cast on (also used for the backend's build)."""
        if self.executor is None:
            self.executor = ThreadPoolExecutor(CHUNKS_IN_FLIGHT)
        return self.executor

    def rows_per_chunk(self) -> int:
        """Receivers in the next chunk at the current size (at least one)."""
        return max(1, self.chunk_rays // self.samples)

    def chunks(self, rows):
        """``rows`` in consecutive chunks of about ``chunk_rays`` rays (sized as the pass runs)."""
        i = 0
        while i < rows.size:
            take = self.rows_per_chunk()
            yield rows[i : i + take]
            i += take

    def wait(self, future):
        """``future.result()``, reporting progress and polling cancel while it is not done."""
        while True:
            try:
                return future.result(timeout=0.5 * PROGRESS_INTERVAL)
            except FutureTimeout:
                self.clock.tick()

    def run(self, chunks, prepare, cast, on_result, *, one_ahead=False):
        """Cast the rays of every row chunk from ``chunks`` once: ``job = prepare(rows)``,
        ``result = cast(job)`` (on a worker when there is an executor), then
        ``on_result(job, result)`` on this thread, in chunk order. ``job.rows`` is the chunk's
        rows. ``one_ahead`` keeps a single chunk in flight (when a chunk's results are large).
        """
        samples, ahead, clock = self.samples, self.executor, self.clock
        depth = (1 if one_ahead else CHUNKS_IN_FLIGHT) if ahead else 1
        queue, t_last, more = deque(), None, True
        try:
            while more or queue:
                while more and len(queue) < depth:
                    rows = next(chunks, None)
                    if rows is None:
                        more = False
                        break
                    job = prepare(rows)
                    queue.append((job, ahead.submit(cast, job) if ahead else cast(job)))
                if not queue:
                    break
                job, pending = queue.popleft()
                result = self.wait(pending) if ahead else pending
                on_result(job, result)
                k = job.rows.size * samples
                now = time.perf_counter()
                if t_last is not None and now > t_last:  # size the next chunks to TARGET_CHUNK_SECONDS
                    rate = k / (now - t_last)
                    self.chunk_rays = int(min(MAX_CHUNK_RAYS, max(MIN_CHUNK_RAYS, rate * TARGET_CHUNK_SECONDS)))
                t_last = now
                clock.advance(k * self.unit_cost, k)
        finally:
            if ahead is not None and queue:  # stopped early
                for _, pending in queue:
                    pending.cancel()
                concurrent_wait([pending for _, pending in queue])
