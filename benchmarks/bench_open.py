"""How long opening a long session keeps the GUI thread busy, and when its views fill.

Opens the main window on a session (by default a ten-minute processed one made by
:mod:`benchmarks.long_session`) and keeps a 5 ms timer on the GUI thread from the moment the
window exists: the gaps between its ticks are how long the window could not answer. Prints

- the time to the window on screen with the cameras' grid and the timeline (notes drawn);
- the time until every view has its data (detections, triangulation, motion, fingering);
- the longest GUI-thread gap after the window is on screen, and its 99th percentile;
- the same while a stage's results arrive (the Filter stage forced, as the menu runs it), and
  while a camera's sync offset is nudged three times, and while three detections are forced out.

    scripts/with_display.sh .venv/bin/python benchmarks/bench_open.py [SESSION] [--minutes M]

Targets (issue 10): the window and timeline within 1 s of the open, no gap over 100 ms.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import shutil
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class GapMeter:
    """A 5 ms timer on the GUI thread; its ticks' gaps are the thread's busy spells.

    With ``trace``, a watchdog thread samples the GUI thread's Python stack every 10 ms while
    no tick has come for over 50 ms, so :meth:`blame` can say where the long gaps were spent.
    """

    def __init__(self, trace: bool = False) -> None:
        from PySide6.QtCore import QTimer

        self.ticks: list[float] = []
        self.timer = QTimer(interval=5)
        self.timer.timeout.connect(lambda: self.ticks.append(time.perf_counter()))
        self.samples: list[tuple[float, str]] = []  # (time, where the GUI thread was)
        self._tracing = False
        if trace:
            self._gui_thread = threading.get_ident()
            self._tracing = True
            threading.Thread(target=self._watch, daemon=True).start()

    def start(self) -> None:
        self.ticks = [time.perf_counter()]
        self.timer.start()

    def stop(self) -> np.ndarray:
        self.timer.stop()
        return np.diff(self.ticks) * 1000.0

    def _watch(self) -> None:
        while self._tracing:
            time.sleep(0.01)
            try:
                waiting = self.timer.isActive() and time.perf_counter() - self.ticks[-1] > 0.05
            except RuntimeError:  # the timer went with the application
                return
            if waiting:
                frame = sys._current_frames().get(self._gui_thread)
                stack = traceback.extract_stack(frame)
                sites = [f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in stack]
                sites = [f for f in sites if not f.startswith(("bench_open.py", "threading.py"))]
                site = " <- ".join(reversed(sites[-3:])) or "(in Qt's C++ code)"
                self.samples.append((time.perf_counter(), f"{' '.join(_DELIVERING[-1:])} {site}"))

    def blame(self, over_ms: float = 100.0) -> None:
        """Print what each gap longer than ``over_ms`` was spent on: the events delivered in it
        that took over 10 ms, and the GUI thread's sampled stacks (10 ms each)."""
        ticks = np.asarray(self.ticks)
        for before, after in itertools.pairwise(ticks):
            if (after - before) * 1000.0 <= over_ms:
                continue
            print(f"  a gap of {(after - before) * 1000:.0f} ms:")
            for start, ms, what in DELIVERIES:
                if before <= start <= after:
                    print(f"    {ms:4.0f} ms  {what}")
            inside = collections.Counter(s for t, s in self.samples if before <= t <= after)
            for site, count in inside.most_common(4):
                print(f"      sampled {count * 10:4d} ms  {site}")
        self.samples.clear()
        DELIVERIES.clear()


_DELIVERING: list[str] = []  # the event the GUI thread is delivering, innermost last
DELIVERIES: list[tuple[float, float, str]] = []  # (start, ms, event) of those over 10 ms


def tracing_application(argv: list[str]):
    """A QApplication that notes which receiver and event each delivery is for (``--trace``)."""
    from PySide6.QtWidgets import QApplication

    class TracingApplication(QApplication):
        def notify(self, receiver, event) -> bool:
            what = f"[{type(receiver).__name__} {event.type().name}]"
            _DELIVERING.append(what)
            start = time.perf_counter()
            try:
                return super().notify(receiver, event)
            finally:
                _DELIVERING.pop()
                took = time.perf_counter() - start
                if not _DELIVERING and took > 0.01:
                    DELIVERIES.append((start, took * 1000.0, what))

    return TracingApplication(argv)


def name_spaced_steps() -> None:
    """Have each step the window runs in turns (:func:`app.spaced.run_spaced`) noted by name
    with its duration, beside the events (``--trace``)."""
    import app.main_window
    import app.session_data
    import app.spaced

    def timed(step):
        code = getattr(step, "__code__", None)
        name = getattr(step, "__qualname__", repr(step))
        where = f"{name} ({Path(code.co_filename).name}:{code.co_firstlineno})" if code else name

        def run():
            start = time.perf_counter()
            try:
                return step()
            finally:
                took = (time.perf_counter() - start) * 1000.0
                DELIVERIES.append((start, took, f"  step {where}"))

        return run

    def spaced(owner, steps, **options):
        app.spaced.run_spaced(owner, [timed(step) for step in steps], **options)

    app.main_window.run_spaced = spaced
    app.session_data.run_spaced = spaced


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
    parser.add_argument(
        "--trace", action="store_true", help="say where the GUI thread spent its long gaps"
    )
    args = parser.parse_args(argv)
    from PySide6.QtWidgets import QApplication

    make = tracing_application if args.trace else QApplication
    application = QApplication.instance() or make(sys.argv[:1])
    start = time.perf_counter()
    import app.main_window  # noqa: F401  (the application's own start-up, before any session)
    import widgets.view3d  # noqa: F401  (the 3D view's libraries, imported once per start)

    print(f"importing the application: {time.perf_counter() - start:.2f} s (once per start)")
    if args.trace:
        name_spaced_steps()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch) / "session"
        if args.session:
            shutil.copytree(args.session, folder)
        else:
            from benchmarks.long_session import write_long_session

            write_long_session(folder, round(args.minutes * 60 * 59.94))
        measure(application, folder, Path(scratch), args.trace)


def measure(application, folder: Path, scratch: Path, trace: bool = False) -> None:
    from PySide6.QtCore import QSettings

    from app import pipeline_actions
    from app.main_window import MainWindow
    from pipeline.data.capture import load_capture

    settings = QSettings(str(scratch / "settings.ini"), QSettings.Format.IniFormat)
    meter = GapMeter(trace)
    start = time.perf_counter()
    window = MainWindow(load_capture(folder), settings=settings)
    window.show()
    application.processEvents()
    shown = time.perf_counter() - start
    meter.start()
    loaded = shown + wait_until(application, lambda: window.loaded, 120.0)
    wait_until(application, lambda: False, 1.0)  # what the arrival set off
    gaps = meter.stop()
    frames = window.data.frame_count
    print(f"session: {frames} frames ({frames / window.document.session.fps / 60:.1f} min)")
    print(f"window, camera grid and timeline on screen: {shown * 1000:.0f} ms after the open")
    print(f"every view filled: {loaded:.2f} s after the open")
    if window.scene3d.frame_count != frames or not window.ransac_inspector.model.rowCount():
        print("  but the 3D view or the RANSAC inspector shows nothing: the figures are void")
    _print_gaps("GUI thread after the window is on screen", gaps)
    if trace:
        meter.blame()

    meter.start()
    window.jobs.run_in_process(
        "Filter", pipeline_actions.stages, (window.document.snapshot(), ["filter"], True, True)
    )
    took = wait_until(application, lambda: not window.jobs.busy, 300.0)
    wait_until(application, lambda: window.loaded, 120.0)
    wait_until(application, lambda: False, 1.0)
    gaps = meter.stop()
    print(f"the Filter stage forced: {took:.1f} s")
    _print_gaps("GUI thread while it ran and its results arrived", gaps)
    if trace:
        meter.blame()

    meter.start()
    camera = window.document.cameras[-1]
    for _nudge in range(3):  # as the sync panel's +1 button does, three times
        offset = window.document.offsets.camera_offsets[camera] + 1.0
        window.document.set_camera_offset(camera, offset)
        wait_until(application, lambda: False, 0.3)
    gaps = meter.stop()
    _print_gaps("GUI thread while an offset was nudged three times", gaps)
    if trace:
        meter.blame()

    wait_until(application, lambda: False, 2.0)  # a user's pause before the next kind of edit
    meter.start()
    for frame in (100, 101, 102):  # as the camera view's context menu does
        window.document.set_override(camera, frame, 1, 8, "out")
        wait_until(application, lambda: False, 0.3)
    gaps = meter.stop()
    _print_gaps("GUI thread while three detections were forced out", gaps)
    if trace:
        meter.blame()
    window.document.undo_stack.setClean()
    window.close()


def _print_gaps(what: str, gaps: np.ndarray) -> None:
    print(
        f"{what}: longest gap {gaps.max():.0f} ms, p99 {np.percentile(gaps, 99):.0f} ms, "
        f"{int((gaps > 100).sum())} gaps over 100 ms (target: none)"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
