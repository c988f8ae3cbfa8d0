"""Work for the GUI thread cut into steps run a few milliseconds apart.

A long session's arrival updates a dozen views; done in one go it would hold the GUI thread for
a second, so each view's update is its own step and the event loop answers the user between
two steps. Each step must itself stay well under the 100 ms a user feels as a stall.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from PySide6.QtCore import QObject, QTimer

#: The pause between two steps (ms): longer than a pass of the event loop takes to handle what
#: waits, so that two steps never run in the same pass (timers due together fire together).
SPACING_MS = 12


def run_spaced(
    owner: QObject,
    steps: Sequence[Callable[[], object]],
    *,
    wanted: Callable[[], bool] = lambda: True,
    finished: Callable[[bool], object] = lambda _completed: None,
) -> None:
    """Run ``steps`` one at a time, :data:`SPACING_MS` apart, the first one now.

    Parameters
    ----------
    owner
        The steps stop with it (a deleted owner's timers never fire).
    steps
        Callables run in order on the GUI thread.
    wanted
        Asked before each step: ``False`` stops the rest (what they would show is outdated).
    finished
        Called once at the end with ``True``, or with ``False`` when ``wanted`` stopped them.
    """
    if not wanted():
        finished(False)
        return
    if not steps:
        finished(True)
        return
    steps[0]()
    rest = steps[1:]
    QTimer.singleShot(
        SPACING_MS, owner, lambda: run_spaced(owner, rest, wanted=wanted, finished=finished)
    )
