"""A bake as a job: the modal operator's worker thread, progress text and the console's progress.

:class:`BakeJob` runs ``bake.prepare_bake`` and ``bake.commit_bake`` on the main thread and
``bake.compute_bake`` (pure numpy, no Blender data) on a worker thread in between, so the
viewport stays free while rays are cast; the blocking path prints :class:`ConsoleProgress`.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback

from ..core import transfer
from . import bake


def format_seconds(seconds: float) -> str:
    """'0.42 s', '12 s', '3 min 05 s' or '1 h 02 min'."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    if seconds < 10:
        return f"{seconds:.2g} s" if seconds >= 0.01 else f"{seconds * 1000:.2g} ms"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {(seconds % 3600) // 60:02d} min"


def progress_text(fraction: float, rays_per_s: float, seconds_left: float) -> str:
    """One status line: percentage, throughput in Mrays/s, time left."""
    parts = [f"PRT bake {100.0 * fraction:.0f}%"]
    if rays_per_s and rays_per_s > 0:
        parts.append(f"{rays_per_s / 1e6:.2f} Mrays/s")
    if math.isfinite(seconds_left):
        parts.append(f"{format_seconds(seconds_left)} left")
    return " · ".join(parts)


def unexpected_error(exc: BaseException) -> str:
    """One sentence for an exception the bake did not anticipate; the traceback goes to stderr."""
    traceback.print_exception(exc, file=sys.stderr)
    return f"The PRT bake failed unexpectedly ({type(exc).__name__}: {exc}); nothing was written."


class BakeJob:
    """A modal bake: ``prepare_bake`` and ``commit_bake`` on the main thread, ``compute_bake`` on
    a worker thread in between.

    ``start()`` (main thread) prepares, unless ``prepare()`` already did, and starts the worker;
    ``step()`` (main thread, from the timer) returns False while the worker computes and, once
    it is done, commits and returns True. ``request_cancel()`` sets the flag the core polls: the
    bake then ends cancelled and writes nothing (also when Esc comes after the rays, before the
    commit). Errors end up in ``error`` as one sentence.
    """

    def __init__(self, scene, objects, *, settings=None, backend=None, partial=False):
        self.scene = scene
        self.objects = list(objects)
        self.partial = partial  # leave out what cannot be baked (bake.prepare_bake)
        self.settings = settings
        self.backend = backend
        self.fraction = 0.0
        self.rays_per_s = 0.0
        self.started = None
        self.done = False
        self.cancelled = False
        self.report = None
        self.error = None  # one sentence for the user
        self._prepared = None
        self._computed = None
        self._cancel = False
        self._thread = None

    def _guarded(self, phase, *args, **kwargs):
        """Run one phase; a failure becomes ``error`` (or ``cancelled``) and None is returned."""
        try:
            return phase(*args, **kwargs)
        except transfer.BakeCancelled:
            self.cancelled = True
        except bake.PRTBakeError as exc:
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001 - shown as one sentence, traceback to the console
            self.error = unexpected_error(exc)
        return None

    # main thread

    def prepare(self) -> bool:
        """Read the scene (main thread); False if it cannot be baked (``error`` says why)."""
        if self._prepared is None and self.error is None:
            self._prepared = self._guarded(bake.prepare_bake, self.scene, self.objects,
                                           settings=self.settings, backend=self.backend,
                                           partial=self.partial)
        return self._prepared is not None

    def start(self):
        self.started = time.perf_counter()
        if not self.prepare():
            self.done = True
            return
        self._thread = threading.Thread(target=self._compute, name="prt-bake", daemon=True)
        self._thread.start()

    @property
    def computing(self) -> bool:
        """True while the worker casts rays (the main thread is free)."""
        return self._thread is not None and self._thread.is_alive()

    def step(self) -> bool:
        """True once the bake is over; commits (main thread) as soon as the worker is done."""
        if self.done or self._thread is None or self.computing:
            return self.done
        self._thread.join()
        computed, self._computed = self._computed, None
        if computed is not None and not self._cancel:
            self.report = self._guarded(bake.commit_bake, self.scene, self._prepared, computed)
        if self.report is None and self.error is None:
            self.cancelled = True
        if self.report is not None:
            self.fraction = 1.0
        self.done = True
        return True

    def request_cancel(self):
        self._cancel = True

    def run_to_end(self):
        """Wait for the worker and finish (blocking; used when Blender stops the operator)."""
        if self._thread is not None:
            self._thread.join()
        self.step()

    # worker thread: no Blender data

    def _compute(self):
        self._computed = self._guarded(bake.compute_bake, self._prepared, progress=self._progress,
                                       cancel=self._is_cancelled)

    def _progress(self, fraction, rays_per_s=0.0):
        self.fraction = min(max(float(fraction), 0.0), 1.0)
        self.rays_per_s = float(rays_per_s or 0.0)

    def _is_cancelled(self) -> bool:
        return self._cancel

    @property
    def elapsed(self) -> float:
        return 0.0 if self.started is None else time.perf_counter() - self.started

    @property
    def seconds_left(self) -> float:
        if self.fraction <= 0.0:
            return math.inf
        return self.elapsed * (1.0 - self.fraction) / self.fraction

    def status(self) -> str:
        return progress_text(self.fraction, self.rays_per_s, self.seconds_left) + " · Esc to cancel"


class ConsoleProgress:
    """A progress callback for the blocking path: a console line every 10 % or 2 s."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stdout
        self.start = time.perf_counter()
        self._last_time = -math.inf
        self._last_fraction = -1.0
        self.lines = 0

    def __call__(self, fraction, rays_per_s=0.0):
        now = time.perf_counter()
        if fraction <= self._last_fraction:
            return
        if fraction < 1.0 and fraction - self._last_fraction < 0.1 and now - self._last_time < 2.0:
            return
        self._last_time, self._last_fraction = now, fraction
        elapsed = now - self.start
        left = elapsed * (1.0 - fraction) / fraction if fraction > 0 else math.inf
        print(progress_text(fraction, rays_per_s, left), file=self.stream, flush=True)
        self.lines += 1
