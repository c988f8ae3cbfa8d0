"""How long the GUI thread is blocked while pipeline jobs run in the application.

Opens the main window on a session, runs every reconstruction stage (forced) and the evaluation
as the Pipeline menu does, and meanwhile keeps a 5 ms timer on the GUI thread: the gaps between
its ticks are how long the GUI could not answer. Also times opening the session and a few
hundred frame changes while the job runs.

    python benchmarks/bench_gui.py [SESSION]

Without SESSION a 10 s keypoints-only demo session is written to a temporary folder. Run it
under a display (``scripts/with_display.sh``). The target is a longest gap under 100 ms.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _session(argv: list[str], scratch: Path) -> Path:
    from pipeline.process import process_session
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    if argv:
        folder = scratch / "session"
        shutil.copytree(argv[0], folder)
        return folder
    folder = scratch / "session"
    write_demo_session(folder, DemoOptions(seconds=10.0, video=False, seed=1))
    process_session(folder)
    return folder


def main(argv: list[str]) -> None:
    for scrub in (False, True):
        run(argv, scrub=scrub)


def run(argv: list[str], *, scrub: bool) -> None:
    from PySide6.QtCore import QEventLoop, QSettings, QTimer
    from PySide6.QtWidgets import QApplication

    from app import pipeline_actions
    from app.main_window import MainWindow
    from pipeline.data.capture import load_capture

    with tempfile.TemporaryDirectory() as scratch:
        folder = _session(argv, Path(scratch))
        application = QApplication.instance() or QApplication(sys.argv[:1])
        start = time.perf_counter()
        settings = QSettings(str(Path(scratch) / "settings.ini"), QSettings.Format.IniFormat)
        window = MainWindow(load_capture(folder), settings=settings)
        window.show()
        application.processEvents()
        print(f"opening the session: {(time.perf_counter() - start) * 1000:.0f} ms")

        ticks: list[float] = []
        timer = QTimer(interval=5)
        timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
        frames = iter(range(10**9))
        stepper = QTimer(interval=40)
        stepper.timeout.connect(lambda: window.playback.set_frame(next(frames) % 300))
        done = []
        loop = QEventLoop()
        window.jobs.finished.connect(lambda *args: (done.append(args), loop.quit()))
        timer.start()
        if scrub:
            stepper.start()
        start = time.perf_counter()
        stages = ["triangulate", "filter", "fit", "ik"]
        window.jobs.run_in_process(
            "All stages", pipeline_actions.stages, (window.document.snapshot(), stages, True, True)
        )
        loop.exec()
        seconds = time.perf_counter() - start
        timer.stop()
        stepper.stop()
        gaps = np.diff(ticks) * 1000.0
        print(f"job: {done[0][1]} in {seconds:.1f} s ({done[0][2]})")
        what = "while stepping a frame every 40 ms" if scrub else "alone"
        print(
            f"GUI thread during the job ({what}): {len(gaps)} ticks of a 5 ms timer; gap median "
            f"{np.median(gaps):.1f} ms, p99 {np.percentile(gaps, 99):.1f} ms, longest "
            f"{gaps.max():.1f} ms (target: under 100 ms)"
        )
        window.document.undo_stack.setClean()
        window.close()


if __name__ == "__main__":
    main(sys.argv[1:])
