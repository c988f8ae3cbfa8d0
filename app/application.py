"""Starting the application: the QApplication, the main window, and ``--screenshot``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.data.capture import load_capture


def run_application(session_path: str | None, *, screenshot: str | None = None) -> int:
    """Open the main window (on ``session_path`` if given) and run until it closes.

    With ``screenshot``, render the window once everything is loaded, save it as a PNG and exit.
    Bad input raises :class:`InputError` before any window appears.
    """
    capture = load_capture(session_path) if session_path is not None else None
    if screenshot is not None:
        _check_writable(Path(screenshot))
        _use_offscreen_platform_without_display()
    from PySide6.QtWidgets import QApplication

    from app.main_window import APP_NAME, MainWindow

    application = QApplication.instance() or QApplication(sys.argv[:1])
    application.setApplicationName(APP_NAME)
    application.setOrganizationName("FurElise")
    window = MainWindow(capture, offer_recovery=screenshot is None)
    window.show()
    if screenshot is not None:
        when_loaded(window, lambda: (save_screenshot(window, Path(screenshot)), window.close()))
    return application.exec()


def when_loaded(window, action, timeout_ms: int = 10_000) -> None:
    """Call ``action`` once every camera view shows its frame (or after ``timeout_ms``)."""
    from PySide6.QtCore import QElapsedTimer, QTimer

    clock = QElapsedTimer()
    clock.start()
    timer = QTimer(window, interval=50)

    def check() -> None:
        if window.is_loaded() or clock.elapsed() > timeout_ms:
            timer.stop()
            action()

    timer.timeout.connect(check)
    timer.start()


def save_screenshot(widget, path: Path) -> None:
    """Render ``widget`` and write it to ``path`` as a PNG, atomically."""
    image = widget.grab()
    with atomic_path(path, suffix=".png") as tmp:
        if not image.save(str(tmp), "PNG"):
            raise InputError(path, "could not write the screenshot")
    print(f"screenshot saved to {path}", file=sys.stderr)


def _check_writable(path: Path) -> None:
    if not path.parent.exists():
        raise InputError(path, f"cannot write the screenshot: folder {path.parent} does not exist")


def _use_offscreen_platform_without_display() -> None:
    # With no display at all, plain widgets still render through Qt's offscreen platform.
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
