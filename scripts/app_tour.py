"""Walk through the curation loop in the application and save a screenshot of each step.

    scripts/with_display.sh .venv/bin/python scripts/app_tour.py SESSION OUT_DIR

SESSION is a demo session as ``python main.py demo`` writes it (copied first: the tour edits the
copy, never SESSION). The steps are those of ``docs/app.md``: auto-sync, nudge an offset and undo
it, find the worst rejected detection and force it in, triangulate, filter, fit, refine with
MIDI, evaluate, the 3D view and the fingering, and a PIG export. Each step prints what it did.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(session: str, out_dir: str) -> None:
    from PySide6.QtCore import QEventLoop, QSettings, QTimer
    from PySide6.QtWidgets import QApplication

    from app.main_window import MainWindow
    from pipeline.data.capture import load_capture
    from pipeline.synthetic.demo import copy_unprocessed

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    application = QApplication.instance() or QApplication(sys.argv[:1])
    with tempfile.TemporaryDirectory() as scratch:
        folder = copy_unprocessed(session, Path(scratch) / Path(session).name)
        settings = QSettings(str(Path(scratch) / "settings.ini"), QSettings.Format.IniFormat)
        window = MainWindow(load_capture(folder), settings=settings)
        window.resize(1720, 1050)
        window.show()

        def settle(ms: int = 300) -> None:
            loop = QEventLoop()
            QTimer.singleShot(ms, loop.quit)
            loop.exec()
            deadline = time.perf_counter() + 5
            while not window.is_loaded() and time.perf_counter() < deadline:
                application.processEvents()

        def shot(name: str, widget=None) -> None:
            settle()
            (widget or window).grab().save(str(out / f"app_{name}.png"))
            print(f"  saved app_{name}.png", file=sys.stderr)

        def run(action) -> str:
            loop = QEventLoop()
            done = []
            window.jobs.finished.connect(lambda *args: (done.append(args), loop.quit()))
            start = time.perf_counter()
            action.trigger()
            if not done:
                loop.exec()
            window.jobs.finished.disconnect()
            window.jobs.finished.connect(window._job_finished)
            name, status, message = done[0]
            print(
                f"{name}: {status} in {time.perf_counter() - start:.1f} s: {message}",
                file=sys.stderr,
            )
            return status

        print("1. open the session (offsets at zero, nothing computed)", file=sys.stderr)
        shot("1_open")
        print("2. auto-sync", file=sys.stderr)
        window.docks["Sync"].raise_()
        run(window.sync_action)
        shot("2_synced")
        print("3. nudge cam2 by +1 frame: the alignment view shows it; then undo", file=sys.stderr)
        camera = window.document.cameras[2]
        window.playback.set_frame(150)  # among the first bars' notes
        sync_dock = window.docks["Sync"]
        sync_dock.setFloating(True)  # room for every camera's row of the alignment view
        sync_dock.resize(900, 640)
        window.sync_panel.rows[camera].plus.click()
        shot("3_nudged", window.docks["Sync"])
        window.undo_action.trigger()
        shot("3_undone", window.docks["Sync"])
        window.reset_layout()
        print("4. triangulate, then find the worst rejected detection", file=sys.stderr)
        run(window.stage_actions["Triangulate"])
        window.docks["RANSAC Inspector"].raise_()
        inspector = window.ransac_inspector
        inspector.table.setFocus()
        index = inspector.model.index(0, 0)
        inspector.table.setCurrentIndex(index)
        detection = inspector.model.detection(index.row())
        camera = window.document.cameras[detection.camera]
        inspector.goTo.emit(detection.frame, camera, detection.hand, detection.joint)
        print(
            f"   worst: {camera} frame {detection.frame} hand {detection.hand} joint "
            f"{detection.joint}, {detection.error_px:.0f} px, score {detection.score:.2f}",
            file=sys.stderr,
        )
        shot("4_rejection")
        print("5. force it in (undoable): its frame is triangulated again", file=sys.stderr)
        window.camera_grid.overrideRequested.emit(camera, detection.hand, detection.joint, "in")
        shot("5_forced_in")
        window.undo_action.trigger()
        window.camera_grid.restore_grid()
        print("6. filter, fit, refine with MIDI, evaluate", file=sys.stderr)
        for name in ("Filter", "Fit Hands", "Refine with MIDI (IK)"):
            run(window.stage_actions[name])
        run(window.evaluate_action)
        window.docks["Quality"].raise_()
        shot("6_quality")
        print("7. the 3D view and the fingering", file=sys.stderr)
        window.playback.set_frame(window.playback.frame + 90)
        shot("7_3d", window.docks["3D View"])
        window.docks["Fingering"].raise_()
        shot("8_fingering")
        pig = out / "demo_fingering.txt"
        window.export_pig(str(pig))
        print(f"9. exported the fingering to {pig.name}", file=sys.stderr)
        window.document.undo_stack.setClean()
        window.close()


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
