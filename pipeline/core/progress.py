"""Progress reporting and cancellation for long pipeline work.

A stage takes a :class:`Progress` and calls it now and then. The caller (command line, application
worker, test) decides what a report does; cancelling takes effect at the next report, which raises
:class:`Cancelled` so that the stage unwinds before writing anything.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class Cancelled(Exception):
    """Raised inside a stage at its next progress report after :meth:`Progress.cancel`."""


class Progress:
    """Thread-safe progress sink with cancellation.

    Parameters
    ----------
    callback
        Called as ``callback(fraction, message)`` with ``fraction`` in [0, 1], from the thread
        that does the work. ``None`` discards reports.
    """

    def __init__(self, callback: Callable[[float, str], None] | None = None) -> None:
        self._callback = callback
        self._cancelled = threading.Event()

    def __call__(self, fraction: float, message: str = "") -> None:
        """Report ``fraction`` done; raise :class:`Cancelled` if cancellation was asked for."""
        if self._cancelled.is_set():
            raise Cancelled(message)
        if self._callback is not None:
            self._callback(min(max(float(fraction), 0.0), 1.0), message)

    def cancel(self) -> None:
        """Ask the stage to stop at its next report."""
        self._cancelled.set()

    @property
    def cancelled(self) -> bool:
        return self._cancelled.is_set()

    def part(self, start: float, end: float, label: str = "") -> Progress:
        """A sink for the share ``[start, end]`` of this work (fractions of it).

        Its fraction ``f`` reports ``start + (end - start) * f`` here, its messages prefixed
        with ``label:`` when given. It shares this sink's cancellation both ways.
        """
        prefix = f"{label}: " if label else ""
        share = Progress(lambda f, message: self(start + (end - start) * f, prefix + message))
        share._cancelled = self._cancelled
        return share


def no_progress() -> Progress:
    """A sink that discards reports and is never cancelled."""
    return Progress(None)
