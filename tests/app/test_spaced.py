"""Work cut into steps a few milliseconds apart: order, stopping, and the event loop between."""

from __future__ import annotations

import itertools
import time

import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QObject, QTimer

from app.spaced import run_spaced


def test_steps_run_in_order_and_the_event_loop_runs_between_them(qtbot):
    owner = QObject()
    ran: list[str] = []
    ticks: list[float] = []
    ticker = QTimer(interval=1)
    ticker.timeout.connect(lambda: ticks.append(time.perf_counter()))
    ticker.start()
    ended: list[bool] = []

    def slow(name: str):
        def step():
            ran.append(name)
            ticks.append(-1.0)  # a marker: a tick after it came between two steps
            time.sleep(0.03)

        return step

    run_spaced(owner, [slow("a"), slow("b"), slow("c")], finished=ended.append)
    assert ran == ["a"]  # the first step runs at once
    qtbot.waitUntil(lambda: ended == [True], timeout=5000)
    ticker.stop()
    assert ran == ["a", "b", "c"]
    markers = [i for i, t in enumerate(ticks) if t < 0]
    assert all(later - earlier > 1 for earlier, later in itertools.pairwise(markers))


def test_steps_stop_when_no_longer_wanted(qtbot):
    owner = QObject()
    ran: list[int] = []
    ended: list[bool] = []
    run_spaced(
        owner,
        [lambda i=i: ran.append(i) for i in range(5)],
        wanted=lambda: len(ran) < 2,
        finished=ended.append,
    )
    qtbot.waitUntil(lambda: bool(ended), timeout=5000)
    assert ran == [0, 1] and ended == [False]


def test_no_steps_finish_at_once():
    ended: list[bool] = []
    run_spaced(QObject(), [], finished=ended.append)
    assert ended == [True]
