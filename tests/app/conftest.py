"""Fixtures for the application's tests: a main window on a session, without dialogs."""

from __future__ import annotations

import shutil

import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QMessageBox

from app.main_window import MainWindow
from pipeline.data.capture import load_capture


@pytest.fixture
def settings(tmp_path):
    return QSettings(str(tmp_path / "settings.ini"), QSettings.Format.IniFormat)


@pytest.fixture
def no_dialogs(monkeypatch):
    """Record message boxes instead of showing them (a test cannot click them)."""
    shown = []
    for name in ("warning", "information"):
        monkeypatch.setattr(QMessageBox, name, lambda *args, n=name: shown.append((n, args[2])))

    def question(*args, **kwargs):
        shown.append(("question", args[2]))
        return QMessageBox.StandardButton.Discard

    monkeypatch.setattr(QMessageBox, "question", question)
    return shown


@pytest.fixture
def window_on(qtbot, settings, no_dialogs):
    """Open a main window on a session folder; closes it (and its 3D view) afterwards."""
    windows = []

    def open_window(folder):
        window = MainWindow(load_capture(folder), settings=settings)
        qtbot.addWidget(window)
        window.show()
        qtbot.waitExposed(window)
        wait_loaded(qtbot, window)
        windows.append(window)
        return window

    yield open_window
    for window in windows:
        if window.document is not None:
            window.document.undo_stack.setClean()  # no "save changes?" question
        window.close()


@pytest.fixture
def processed_copy(processed_synthetic_session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(processed_synthetic_session, folder)
    return folder


def wait_loaded(qtbot, window, timeout_ms: int = 60_000) -> None:
    """Until the session's arrays have arrived from the loader process (and been shown)."""
    qtbot.waitUntil(lambda: window.loaded, timeout=timeout_ms)
