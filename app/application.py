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
    _drop_known_qt_noise()
    application.setApplicationName(APP_NAME)
    application.setOrganizationName("FurElise")
    window = MainWindow(capture, offer_recovery=screenshot is None)
    window.show()
    if screenshot is not None:
        when_loaded(window, lambda: (save_screenshot(window, Path(screenshot)), window.close()))
    return application.exec()


#: Qt warnings that say nothing to a user. The 3D view's OpenGL widget lives in a native child
#: window (see widgets.view3d.Scene3D); Qt paints it once or twice before that window is first
#: shown and its framebuffer made, and warns each time; the first real paint draws it.
_KNOWN_QT_NOISE = ("QOpenGLWidget: No fbo, cannot render",)


def _drop_known_qt_noise() -> None:
    """Pass every Qt message on to stderr as Qt would, except :data:`_KNOWN_QT_NOISE`."""
    from PySide6.QtCore import qFormatLogMessage, qInstallMessageHandler

    def handler(mode, context, message: str) -> None:
        if message not in _KNOWN_QT_NOISE:
            print(qFormatLogMessage(mode, context, message), file=sys.stderr)

    qInstallMessageHandler(handler)


def when_loaded(window, action, timeout_ms: int = 120_000) -> None:
    """Call ``action`` once every view shows its data at the frame (or after ``timeout_ms``,
    saying so: a long session on a slow machine)."""
    from PySide6.QtCore import QElapsedTimer, QTimer

    clock = QElapsedTimer()
    clock.start()
    timer = QTimer(window, interval=50)

    def check() -> None:
        loaded = window.is_loaded()
        if loaded or clock.elapsed() > timeout_ms:
            timer.stop()
            if not loaded:
                print(f"not everything was shown after {timeout_ms / 1000:.0f} s", file=sys.stderr)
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
