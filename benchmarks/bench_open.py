"""How long opening a long session keeps the GUI thread busy, and when its views fill.

Opens the main window on a session (by default a ten-minute processed one made by
:mod:`benchmarks.long_session`) and keeps a 5 ms timer on the GUI thread from the moment the
window exists: the gaps between its ticks are how long the window could not answer. Prints

- the time to the window on screen with the cameras' grid and the timeline (notes drawn);
- the time until every view has its data (detections, triangulation, motion, fingering);
- the longest GUI-thread gap after the window is on screen, and its 99th percentile;
- the same while a stage's results arrive (the Filter stage forced, as the menu runs it).

    scripts/with_display.sh .venv/bin/python benchmarks/bench_open.py [SESSION] [--minutes M]

Targets (issue 10): the window and timeline within 1 s of the open, no gap over 100 ms.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class GapMeter:
    """A 5 ms timer on the GUI thread; its ticks' gaps are the thread's busy spells."""

    def __init__(self) -> None:
        from PySide6.QtCore import QTimer

        self.ticks: list[float] = []
        self.timer = QTimer(interval=5)
        self.timer.timeout.connect(lambda: self.ticks.append(time.perf_counter()))

    def start(self) -> None:
        self.ticks = [time.perf_counter()]
        self.timer.start()

    def stop(self) -> np.ndarray:
        self.timer.stop()
        return np.diff(self.ticks) * 1000.0


def wait_until(application, done, timeout_s: float) -> float:
    """Run the event loop until ``done()``; the seconds it took (``inf`` past the timeout)."""
    start = time.perf_counter()
    while not done():
        if time.perf_counter() - start > timeout_s:
            return float("inf")
        application.processEvents()
        time.sleep(0.001)
    return time.perf_counter() - start


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?")
    parser.add_argument("--minutes", type=float, default=10.0)
    args = parser.parse_args(argv)
    from PySide6.QtWidgets import QApplication

    application = QApplication.instance() or QApplication(sys.argv[:1])
    start = time.perf_counter()
    import app.main_window  # noqa: F401  (the application's own start-up, before any session)
    import widgets.view3d  # noqa: F401  (the 3D view's libraries, imported once per start)

    print(f"importing the application: {time.perf_counter() - start:.2f} s (once per start)")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch) / "session"
        if args.session:
            shutil.copytree(args.session, folder)
        else:
            from benchmarks.long_session import write_long_session

            write_long_session(folder, round(args.minutes * 60 * 59.94))
        measure(application, folder, Path(scratch))


def measure(application, folder: Path, scratch: Path) -> None:
    from PySide6.QtCore import QSettings

    from app import pipeline_actions
    from app.main_window import MainWindow
    from pipeline.data.capture import load_capture

    settings = QSettings(str(scratch / "settings.ini"), QSettings.Format.IniFormat)
    meter = GapMeter()
    start = time.perf_counter()
    window = MainWindow(load_capture(folder), settings=settings)
    window.show()
    application.processEvents()
    shown = time.perf_counter() - start
    meter.start()
    loaded = shown + wait_until(application, lambda: window.data.loaded, 120.0)
    wait_until(application, lambda: False, 1.0)  # what the arrival set off
    gaps = meter.stop()
    frames = window.data.frame_count
    print(f"session: {frames} frames ({frames / window.document.session.fps / 60:.1f} min)")
    print(f"window, camera grid and timeline on screen: {shown * 1000:.0f} ms after the open")
    print(f"every view filled: {loaded:.2f} s after the open")
    _print_gaps("GUI thread after the window is on screen", gaps)

    meter.start()
    window.jobs.run_in_process(
        "Filter", pipeline_actions.stages, (window.document.snapshot(), ["filter"], True, True)
    )
    took = wait_until(application, lambda: not window.jobs.busy, 300.0)
    wait_until(application, lambda: window.data.loaded, 120.0)
    wait_until(application, lambda: False, 1.0)
    gaps = meter.stop()
    print(f"the Filter stage forced: {took:.1f} s")
    _print_gaps("GUI thread while it ran and its results arrived", gaps)
    window.document.undo_stack.setClean()
    window.close()


def _print_gaps(what: str, gaps: np.ndarray) -> None:
    print(
        f"{what}: longest gap {gaps.max():.0f} ms, p99 {np.percentile(gaps, 99):.0f} ms, "
        f"{int((gaps > 100).sum())} gaps over 100 ms (target: none)"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
