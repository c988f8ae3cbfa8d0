"""The main window of FürElise Studio: the open session's views, menus, jobs and status.

The window owns one :class:`~app.document.SessionDocument` at a time and the views of it: the
camera grid (centre), the timeline (bottom), and dockable panels for sync, RANSAC rejections,
quality, the 3D scene, fingering and the session's facts. Views emit what the user asks for;
the window turns it into document edits (undoable) or jobs (off the GUI thread).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer
from PySide6.QtGui import QAction, QCloseEvent, QGuiApplication, QKeySequence
from PySide6.QtWidgets import (
    QDockWidget,
    QFileDialog,
    QFrame,
    QInputDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QPlainTextEdit,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QStackedWidget,
    QToolBar,
    QWidget,
)

from app import dialogs, pipeline_actions
from app.document import SessionDocument, recovery_available
from app.hand_meshes import built_in_model
from app.jobs import JobRunner, JobStatus
from app.overlays import keyboard_outlines, overlay_for, video_frame_of
from app.pipeline_actions import ActionResult, stage_actions
from app.session_data import SessionData
from app.spaced import run_spaced
from pipeline.core.errors import InputError
from pipeline.core.skeleton import SIDES
from pipeline.data.capture import Capture
from pipeline.stages import Freshness
from widgets.camera_view import CameraGrid
from widgets.fingering_view import FingeringView
from widgets.frame_source import FrameSource
from widgets.playback import Playback
from widgets.quality_panel import QualityPanel
from widgets.ransac_inspector import RansacInspector
from widgets.session_summary import SessionSummary
from widgets.sync_panel import SyncPanel
from widgets.timeline import Timeline

APP_NAME = "FürElise Studio"
AUTOSAVE_INTERVAL_MS = 30_000
#: The fingering is read again this long after the MIDI offset last changed.
FINGERING_DELAY_MS = 200
MAX_RECENT = 8
STATUS_MARKS = {Freshness.FRESH: "✓", Freshness.STALE: "stale", Freshness.MISSING: "–"}


def built_in_models_step(side: str) -> Callable[[], object]:
    return lambda: built_in_model(side)


def _pose_first(meshes, frame: int) -> None:
    """Pose the meshes of ``frame`` ahead of drawing it (the costliest part of showing them)."""
    if meshes is not None and 0 <= frame < len(meshes):
        meshes[frame]


class MainWindow(QMainWindow):
    """Holds the open session and the views of it.

    Parameters
    ----------
    capture
        A session to open at once, or ``None``.
    settings
        Where the layout and the recent sessions are kept (the user's settings by default;
        tests pass a file of their own).
    """

    def __init__(
        self,
        capture: Capture | None = None,
        parent: QWidget | None = None,
        *,
        settings: QSettings | None = None,
        offer_recovery: bool = True,
    ) -> None:
        super().__init__(parent)
        self.settings = settings or QSettings()
        # False when nobody is there to answer (--screenshot): an autosave is then left alone.
        self.offer_recovery = offer_recovery
        self._keep_autosave = False
        self.document: SessionDocument | None = None
        self.data: SessionData | None = None
        self.frame_source: FrameSource | None = None
        self.jobs = JobRunner(self)
        self.playback = Playback(parent=self)
        self._showing = 0  # motion updates in steps still under way (see _motion_changed)
        self._build_views()
        self._build_docks()
        self._build_actions()
        self._build_menus()
        self._build_status_bar()
        self._connect()
        # The 3D view renders the newest frame once per event-loop pass: scrubbing never queues
        # renders (each costs tens of milliseconds with software OpenGL).
        self._scene_frame = 0
        self._scene_timer = QTimer(self, singleShot=True, interval=0)
        self._scene_timer.timeout.connect(self._render_scene)
        # The fingering of the notes as they lie now (None: no motion to read it from).
        self.fingering = None
        self._fingering_offset_s: float | None = None
        self._fingering_timer = QTimer(self, singleShot=True, interval=FINGERING_DELAY_MS)
        self._fingering_timer.timeout.connect(self._update_fingering)
        self._autosave_timer = QTimer(self, interval=AUTOSAVE_INTERVAL_MS)
        self._autosave_timer.timeout.connect(self.autosave)
        self._autosave_timer.start()
        self.resize(1600, 1000)
        self._restore_layout()
        self.set_capture(capture)

    # ------------------------------------------------------------------------------------------
    # Building

    def _build_views(self) -> None:
        self.camera_grid = CameraGrid(())
        self.empty_label = QLabel(
            "<h2>No session open</h2><p>File ▸ Open Session… (Ctrl+O) opens a capture session "
            "folder.<br>python main.py demo OUT writes a synthetic one to try.</p>"
        )
        self.empty_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.centre = QStackedWidget()
        self.centre.addWidget(self.empty_label)
        self.centre.addWidget(self.camera_grid)
        self.setCentralWidget(self.centre)
        self.timeline = Timeline()
        self.sync_panel = SyncPanel()
        self.ransac_inspector = RansacInspector()
        self.quality_panel = QualityPanel()
        self.summary = SessionSummary()
        self.log_view = QPlainTextEdit(readOnly=True)
        self.log_view.setMaximumBlockCount(5000)
        self.scene3d = _make_scene3d()
        self.fingering_view = FingeringView()

    def _build_docks(self) -> None:
        area = Qt.DockWidgetArea
        self.docks: dict[str, QDockWidget] = {}
        self._dock("Timeline", self.timeline, area.BottomDockWidgetArea)
        self._dock("Fingering", self.fingering_view, area.BottomDockWidgetArea, scroll=True)
        self._dock("3D View", self.scene3d, area.RightDockWidgetArea)
        self._dock("Sync", self.sync_panel, area.RightDockWidgetArea, scroll=True)
        self._dock("RANSAC Inspector", self.ransac_inspector, area.RightDockWidgetArea, scroll=True)
        self._dock("Quality", self.quality_panel, area.RightDockWidgetArea, scroll=True)
        self._dock("Session", self.summary, area.RightDockWidgetArea, scroll=True)
        self._dock("Log", self.log_view, area.BottomDockWidgetArea)
        self.tabifyDockWidget(self.docks["Timeline"], self.docks["Fingering"])
        self.tabifyDockWidget(self.docks["Timeline"], self.docks["Log"])
        self.splitDockWidget(self.docks["3D View"], self.docks["Sync"], Qt.Orientation.Vertical)
        for name in ("RANSAC Inspector", "Quality", "Session"):
            self.tabifyDockWidget(self.docks["Sync"], self.docks[name])
        self.docks["Timeline"].raise_()
        self.docks["Sync"].raise_()
        self.resizeDocks([self.docks["3D View"]], [620], Qt.Orientation.Horizontal)
        self.resizeDocks(
            [self.docks["3D View"], self.docks["Sync"]], [380, 420], Qt.Orientation.Vertical
        )
        self.resizeDocks([self.docks["Timeline"]], [300], Qt.Orientation.Vertical)
        self._default_state = self.saveState()

    def _dock(
        self, title: str, widget: QWidget, area: Qt.DockWidgetArea, *, scroll: bool = False
    ) -> QDockWidget:
        dock = QDockWidget(title, self)
        dock.setObjectName(title.replace(" ", "_").lower())
        if scroll:  # a panel with a large minimum size scrolls instead of squeezing the window
            frame = QScrollArea(widgetResizable=True, frameShape=QFrame.Shape.NoFrame)
            frame.setWidget(widget)
            widget = frame
        dock.setWidget(widget)
        self.addDockWidget(area, dock)
        self.docks[title] = dock
        return dock

    def _action(
        self, text: str, slot: Callable, shortcut: QKeySequence | str | None = None
    ) -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        action.triggered.connect(lambda checked=False: slot())
        return action

    def _build_actions(self) -> None:
        keys = QKeySequence.StandardKey
        self.open_action = self._action("&Open Session…", self.choose_session, keys.Open)
        self.save_action = self._action("&Save", self.save, keys.Save)
        self.save_as_action = self._action("Save &As…", self.save_as, keys.SaveAs)
        self.import_action = self._action("&Import a FürElise Piece…", self.import_piece)
        self.export_pig_action = self._action("Export &Fingering (PIG)…", self.export_pig)
        self.export_joints_action = self._action("Export 3D &Joints (CSV)…", self.export_joints)
        self.quit_action = self._action("&Quit", self.close, keys.Quit)
        self.sync_action = self._action("&Auto-sync", self.run_sync, "Ctrl+Shift+S")
        self.detect_action = self._action("&Detect Keypoints…", self.run_detect)
        self.import_keypoints_action = self._action("Import &Keypoints…", self.run_import_keypoints)
        # The registry's stages, by stage name: their menu text and their action.
        self.stage_menus = {stage: menu for menu, stage in stage_actions().items()}
        self.stage_actions = {
            stage: self._action(f"&{menu}", lambda s=stage: self.run_stage(s))
            for stage, menu in self.stage_menus.items()
        }
        self.load_pose_action = self._action("Load Piano &Pose…", self.load_piano_pose)
        self.hand_pose_action = self._action("Register Piano by &Hand…", self.register_by_hand)
        self.units_action = self._action("Calibration &Units…", self.choose_units)
        self.clear_pose_action = self._action("&Clear Piano Pose", self.clear_piano_pose)
        self.evaluate_action = self._action("&Evaluate", self.run_evaluate, "Ctrl+E")
        self.run_all_action = self._action("&Run All", self.run_all, "Ctrl+R")
        self.cancel_action = self._action("&Cancel Job", self.jobs.cancel, "Esc")
        self.cancel_action.setEnabled(False)
        self.undo_action = QAction("&Undo", self, shortcut=keys.Undo, enabled=False)
        self.redo_action = QAction("&Redo", self, shortcut=keys.Redo, enabled=False)
        self.undo_action.triggered.connect(self._undo)
        self.redo_action.triggered.connect(self._redo)
        self.annotate_action = self._action("Add &Note at This Frame…", self.annotate, "Ctrl+M")
        self.play_action = self._action("&Play / Pause", self.playback.toggle, "Space")
        self.step_actions = [
            self._action("Next Frame", lambda: self.playback.step(1), "Right"),
            self._action("Previous Frame", lambda: self.playback.step(-1), "Left"),
            self._action("Forward 10 Frames", lambda: self.playback.step(10), "Shift+Right"),
            self._action("Back 10 Frames", lambda: self.playback.step(-10), "Shift+Left"),
            self._action("First Frame", lambda: self.playback.set_frame(0), "Home"),
            self._action("Last Frame", lambda: self.playback.set_frame(10**9), "End"),
        ]
        self.reset_layout_action = self._action("Reset &Layout", self.reset_layout)
        self.overlay_actions = {}
        for name, setter in (
            ("Detections", self.camera_grid.set_detections_visible),
            ("Skeleton", self.camera_grid.set_skeleton_visible),
            ("Reprojected 3D", self.camera_grid.set_reprojection_visible),
            ("Keyboard", self.camera_grid.set_keyboard_visible),
        ):
            action = QAction(f"Show {name}", self, checkable=True, checked=True)
            action.toggled.connect(setter)
            self.overlay_actions[name] = action
        self.about_action = self._action("&About", self._about)
        self._session_actions = [
            self.save_action, self.save_as_action, self.export_pig_action,
            self.export_joints_action, self.sync_action, self.detect_action,
            self.import_keypoints_action,
            *self.stage_actions.values(), self.evaluate_action, self.run_all_action,
            self.annotate_action, self.play_action, *self.step_actions,
            self.load_pose_action, self.clear_pose_action, self.hand_pose_action, self.units_action,
        ]  # fmt: skip
        # What writes into the session folder: disabled on a read-only document.
        self._writing_actions = [
            self.save_action, self.sync_action, self.detect_action, self.import_keypoints_action,
            *self.stage_actions.values(), self.evaluate_action, self.run_all_action,
            self.load_pose_action, self.clear_pose_action, self.hand_pose_action, self.units_action,
        ]  # fmt: skip

    def _build_menus(self) -> None:
        bar = self.menuBar()
        file_menu = bar.addMenu("&File")
        file_menu.addAction(self.open_action)
        self.recent_menu = file_menu.addMenu("Open &Recent")
        file_menu.addAction(self.save_action)
        file_menu.addAction(self.save_as_action)
        file_menu.addSeparator()
        file_menu.addAction(self.import_action)
        export_menu = file_menu.addMenu("&Export")
        export_menu.addAction(self.export_pig_action)
        export_menu.addAction(self.export_joints_action)
        file_menu.addSeparator()
        file_menu.addAction(self.quit_action)
        edit_menu = bar.addMenu("&Edit")
        edit_menu.addAction(self.undo_action)
        edit_menu.addAction(self.redo_action)
        edit_menu.addSeparator()
        edit_menu.addAction(self.annotate_action)
        pipeline_menu = bar.addMenu("&Pipeline")
        pipeline_menu.addAction(self.sync_action)
        pipeline_menu.addAction(self.detect_action)
        pipeline_menu.addAction(self.import_keypoints_action)
        for action in self.stage_actions.values():
            pipeline_menu.addAction(action)
            if action is self.stage_actions.get("register"):
                pipeline_menu.addAction(self.hand_pose_action)
                pipeline_menu.addAction(self.load_pose_action)
                pipeline_menu.addAction(self.clear_pose_action)
                pipeline_menu.addAction(self.units_action)
        pipeline_menu.addAction(self.evaluate_action)
        pipeline_menu.addSeparator()
        pipeline_menu.addAction(self.run_all_action)
        pipeline_menu.addAction(self.cancel_action)
        view_menu = bar.addMenu("&View")
        view_menu.addAction(self.play_action)
        for action in self.step_actions:
            view_menu.addAction(action)
        view_menu.addSeparator()
        for action in self.overlay_actions.values():
            view_menu.addAction(action)
        view_menu.addSeparator()
        for dock in self.docks.values():
            view_menu.addAction(dock.toggleViewAction())
        view_menu.addSeparator()
        view_menu.addAction(self.reset_layout_action)
        help_menu = bar.addMenu("&Help")
        help_menu.addAction(self.about_action)
        toolbar = QToolBar("Pipeline", self)
        toolbar.setObjectName("pipeline_toolbar")
        for action in (self.sync_action, *self.stage_actions.values(), self.evaluate_action):
            toolbar.addAction(action)
        toolbar.addSeparator()
        toolbar.addAction(self.run_all_action)
        self.addToolBar(toolbar)
        self._update_recent_menu()

    def _build_status_bar(self) -> None:
        bar = self.statusBar()
        self.stage_label = QLabel()
        self.stage_label.setToolTip(
            "Each stage's result: ✓ up to date, stale (its inputs "
            "changed since it ran), – not run yet"
        )
        self.progress_bar = QProgressBar(maximumWidth=220, visible=False)
        self.progress_bar.setRange(0, 1000)
        self.cancel_button = QPushButton("Cancel", visible=False)
        self.cancel_button.clicked.connect(self.jobs.cancel)
        bar.addPermanentWidget(self.stage_label)
        bar.addPermanentWidget(self.progress_bar)
        bar.addPermanentWidget(self.cancel_button)

    def _connect(self) -> None:
        self.playback.frameChanged.connect(self.show_frame)
        self.timeline.frameRequested.connect(self.playback.set_frame)
        self.camera_grid.overrideRequested.connect(self._override_requested)
        self.camera_grid.detectionClicked.connect(self._detection_clicked)
        self.sync_panel.cameraOffsetEdited.connect(self._camera_offset_edited)
        self.sync_panel.midiOffsetEdited.connect(self._midi_offset_edited)
        self.sync_panel.autoSyncRequested.connect(self.run_sync)
        self.ransac_inspector.goTo.connect(self._go_to_detection)
        self.jobs.started.connect(self._job_started)
        self.jobs.progressed.connect(self._job_progressed)
        self.jobs.finished.connect(self._job_finished)
        self.fingering_view.noteClicked.connect(self._note_clicked)
        self.fingering_view.exportRequested.connect(self.export_pig)

    # ------------------------------------------------------------------------------------------
    # The session

    def set_capture(self, capture: Capture | None) -> None:
        """Show ``capture`` (or nothing) in every view; a recovered autosave is offered."""
        with _busy():
            self._close_session()
            self._fingering_offset_s = None
            if capture is not None:
                self.document = SessionDocument(capture, self)
                self.document.take_lock()
                self.data = SessionData(self.document, self)
                self._connect_document()
                self.data.start_loading()  # the arrays arrive while the user works
            self._fill_views()
        if capture is not None:
            self._add_recent(str(capture.session.root))
            if self.document.read_only:
                self._say_read_only()
            else:
                self._offer_recovery()

    def _say_read_only(self) -> None:
        """A session another writer holds opens read-only: nothing is saved or run on it."""
        reason = self.document.read_only_reason
        self.log(f"Opened read-only: {reason}. Close it and open it again once that is done.")
        self.statusBar().showMessage(f"Read-only: {reason}")
        for action in self._writing_actions:
            action.setEnabled(False)
        self._update_title()

    def _connect_document(self) -> None:
        document, data = self.document, self.data
        document.undo_stack.canUndoChanged.connect(self.undo_action.setEnabled)
        document.undo_stack.canRedoChanged.connect(self.redo_action.setEnabled)
        document.undo_stack.undoTextChanged.connect(self._undo_text_changed)
        document.undo_stack.redoTextChanged.connect(self._redo_text_changed)
        document.dirtyChanged.connect(self._update_title)
        document.offsetsChanged.connect(self._offsets_changed)
        document.pianoFrameChanged.connect(self._piano_frame_changed)
        data.triangulationChanged.connect(self._triangulation_changed)
        data.motionChanged.connect(self._motion_changed)
        data.statusChanged.connect(self._update_stage_label)
        data.loadedChanged.connect(self._data_loaded)
        data.warning.connect(self.log)

    def _undo_text_changed(self, text: str) -> None:
        self.undo_action.setText(f"&Undo {text}".strip())

    def _redo_text_changed(self, text: str) -> None:
        self.redo_action.setText(f"&Redo {text}".strip())

    def _close_session(self) -> None:
        self.playback.pause()
        if self.frame_source is not None:
            self.camera_grid.set_frame_source(None)
            self.frame_source.close()
            self.frame_source = None
        if self.data is not None:
            self.data.stop_loading()
        if self.document is not None:
            if not self._keep_autosave:
                self.document.discard_autosave()
            self._keep_autosave = False
            self.document.release_lock()
            self.document.deleteLater()
            self.data.deleteLater()
        self.document = self.data = None

    def _fill_views(self) -> None:
        document, data = self.document, self.data
        for action in self._session_actions:
            action.setEnabled(document is not None)
        self.summary.set_capture(None if document is None else document.capture)
        self._update_title()
        if document is None:
            self.centre.setCurrentWidget(self.empty_label)
            self._update_stage_label()
            return
        session = document.session
        self.centre.setCurrentWidget(self.camera_grid)
        sizes = {camera.name: camera.size for camera in document.capture.calibration}
        self._replace_camera_grid(session.cameras, sizes)
        videos = {camera: session.video_path(camera) for camera in session.cameras}
        self.frame_source = FrameSource(videos, parent=self)
        self.frame_source.failed.connect(lambda camera, line: self.log(line))
        self.camera_grid.set_frame_source(self.frame_source)
        frames = max(data.frame_count, 1)
        self.playback.set_fps(session.fps)
        self.playback.set_frame_count(frames)
        self.timeline.set_timeline(frames, session.fps)
        notes = document.capture.performance.notes
        self.timeline.set_notes(notes)
        self.sync_panel.set_cameras(session.cameras, session.fps)
        self.sync_panel.set_notes(notes)
        self._offsets_changed()
        self._show_sync_result()
        self._triangulation_changed(None)
        self._motion_changed()
        report = data.evaluation()
        self.quality_panel.set_report(report)
        self._show_registration()
        self.scene3d.set_calibration(document.capture.calibration)
        self.camera_grid.set_keyboard_outlines(keyboard_outlines(document.capture.calibration))
        self.statusBar().showMessage(
            f"Opened {session.name}: {len(session.cameras)} cameras at {session.fps:g} fps, "
            f"{frames} frames"
        )
        self.playback.set_frame(self._first_note_frame())
        self.show_frame(self.playback.frame)

    def _replace_camera_grid(self, cameras: list[str], sizes: dict) -> None:
        old = self.camera_grid
        self.camera_grid = CameraGrid(cameras, sizes)
        self.camera_grid.overrideRequested.connect(self._override_requested)
        self.camera_grid.detectionClicked.connect(self._detection_clicked)
        for name, action in self.overlay_actions.items():
            setter = {
                "Detections": self.camera_grid.set_detections_visible,
                "Skeleton": self.camera_grid.set_skeleton_visible,
                "Reprojected 3D": self.camera_grid.set_reprojection_visible,
                "Keyboard": self.camera_grid.set_keyboard_visible,
            }[name]
            action.toggled.disconnect()
            action.toggled.connect(setter)
            setter(action.isChecked())
        self.centre.addWidget(self.camera_grid)
        self.centre.setCurrentWidget(self.camera_grid)
        self.centre.removeWidget(old)
        old.deleteLater()

    def _first_note_frame(self) -> int:
        notes = self.document.capture.performance.notes
        if len(notes) == 0:
            return 0
        t = float(np.min(notes.onset_s)) + self.document.offsets.midi_offset_s
        return int(np.clip(round(t * self.document.session.fps), 0, self.playback.last_frame))

    def open_session(self, path: str | os.PathLike[str]) -> bool:
        """Load the session at ``path``; on bad input show the one-line reason and keep the old."""
        if not self._maybe_save():
            return False
        self.statusBar().showMessage(f"Opening {path}…")
        try:
            with _busy():
                document = SessionDocument.open(path)
        except InputError as error:
            self.statusBar().clearMessage()
            QMessageBox.warning(self, "Cannot open session", str(error))
            return False
        self.set_capture(document.capture)
        return True

    def choose_session(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Open a capture session folder")
        if folder:
            self.open_session(folder)

    def _offer_recovery(self) -> None:
        document = self.document
        if not recovery_available(document.root):
            return
        if not self.offer_recovery:
            self._keep_autosave = True  # not ours to discard: nobody was asked
            print(
                f"{document.root}: unsaved edits from an earlier run are waiting; not offered "
                f"(open the session in the application to recover them)",
                file=sys.stderr,
            )
            return
        answer = QMessageBox.question(
            self,
            "Recover unsaved edits?",
            f"{document.session.name} has edits that were not saved when the application "
            "last closed. Recover them? (Recovering is one step you can undo.)",
        )
        if answer == QMessageBox.StandardButton.Yes:
            self.recover()
        else:
            document.discard_autosave()

    def recover(self) -> bool:
        try:
            recovered = self.document.recover()
        except InputError as error:
            QMessageBox.warning(self, "Cannot recover", str(error))
            return False
        if recovered:
            self.log("Recovered the unsaved edits of the last session")
        return recovered

    def save(self) -> bool:
        if self.document is None:
            return False
        try:
            path = self.document.save()
        except (InputError, OSError) as error:
            QMessageBox.warning(self, "Cannot save", str(error))
            return False
        self.statusBar().showMessage(f"Saved {path}", 5000)
        return True

    def save_as(self) -> bool:
        if self.document is None:
            return False
        folder = QFileDialog.getExistingDirectory(self, "Save the session into a folder")
        if not folder:
            return False
        try:
            path = self.document.save_as(folder)
        except (InputError, OSError) as error:
            QMessageBox.warning(self, "Cannot save", str(error))
            return False
        self._add_recent(folder)
        self.summary.set_capture(self.document.capture)
        self.statusBar().showMessage(f"Saved {path}", 5000)
        return True

    def autosave(self) -> None:
        if self.document is not None:
            try:
                self.document.autosave()
            except OSError as error:
                self.log(f"autosave failed: {error}")

    def _maybe_save(self) -> bool:
        """Ask about unsaved edits; ``False`` when the user cancels."""
        if self.document is None or not self.document.dirty:
            return True
        answer = QMessageBox.question(
            self,
            "Unsaved edits",
            f"Save the edits to {self.document.session.name}?",
            QMessageBox.StandardButton.Save
            | QMessageBox.StandardButton.Discard
            | QMessageBox.StandardButton.Cancel,
        )
        if answer == QMessageBox.StandardButton.Save:
            return self.save()
        return answer == QMessageBox.StandardButton.Discard

    def closeEvent(self, event: QCloseEvent) -> None:
        if not self._maybe_save():
            event.ignore()
            return
        if self.jobs.busy:
            self.jobs.cancel()
            self.jobs.wait(10)
        self.settings.setValue("window/geometry", self.saveGeometry())
        self.settings.setValue("window/state", self.saveState())
        self._close_session()
        self.scene3d.close()  # the 3D view's render window goes with it
        super().closeEvent(event)

    # ------------------------------------------------------------------------------------------
    # Layout and recent sessions

    def _restore_layout(self) -> None:
        geometry = self.settings.value("window/geometry")
        state = self.settings.value("window/state")
        if geometry is not None:
            self.restoreGeometry(geometry)
        if state is not None:
            self.restoreState(state)

    def reset_layout(self) -> None:
        self.restoreState(self._default_state)
        for dock in self.docks.values():
            dock.show()

    def recent_sessions(self) -> list[str]:
        value = self.settings.value("recent", []) or []
        return [value] if isinstance(value, str) else list(value)

    def _add_recent(self, folder: str) -> None:
        folder = str(Path(folder).resolve())
        recent = [folder] + [f for f in self.recent_sessions() if f != folder]
        self.settings.setValue("recent", recent[:MAX_RECENT])
        self._update_recent_menu()

    def _update_recent_menu(self) -> None:
        self.recent_menu.clear()
        recent = self.recent_sessions()
        for folder in recent:
            action = self.recent_menu.addAction(folder)
            action.triggered.connect(lambda checked=False, f=folder: self.open_session(f))
        self.recent_menu.setEnabled(bool(recent))

    # ------------------------------------------------------------------------------------------
    # Showing a frame

    def is_loaded(self) -> bool:
        """Whether every view shows the current frame (the session's arrays and the videos'
        frames have arrived)."""
        if self.document is None:
            return True
        return self.loaded and self.camera_grid.is_frame_shown()

    def _data_loaded(self, loaded: bool) -> None:
        """The session's arrays arrived (or a read started): frame counts and overlays follow."""
        if loaded and self.data is not None and self.document is not None:
            self._fill_after_results()
            self.show_frame(self.playback.frame)

    def show_frame(self, frame: int) -> None:
        """Every view at common frame ``frame``."""
        if self.data is None:
            return
        data, cameras = self.data, self.document.cameras
        video_frames = {camera: video_frame_of(data, camera, frame) for camera in cameras}
        overlays = {camera: overlay_for(data, camera, frame) for camera in cameras}
        prefetch = 8 if self.playback.playing else 0
        self.camera_grid.show_frame(frame, video_frames, overlays, prefetch=prefetch)
        self.timeline.set_frame(frame)
        t = frame / self.document.session.fps
        self.sync_panel.set_current_time(t)
        if data.motion is not None:
            self._scene_frame = min(frame, len(data.motion.joints) - 1)
            if not self._scene_timer.isActive():
                self._scene_timer.start()
        self.fingering_view.set_current_time(t)

    def _render_scene_soon(self) -> None:
        """Draw the 3D view in a moment, once for every request made until then."""
        self._scene_frame = self.playback.frame
        if not self._scene_timer.isActive():
            self._scene_timer.start()

    def _render_scene(self) -> None:
        if self.data is not None and self.data.motion is not None:
            self.scene3d.set_frame(self._scene_frame)

    def _offsets_changed(self) -> None:
        offsets = self.document.offsets
        self.sync_panel.set_offsets(offsets)
        self.timeline.set_midi_offset(offsets.midi_offset_s)
        self.timeline.set_camera_offsets(offsets.camera_offsets)
        self.summary.set_capture(self.document.capture)
        if self._fingering_offset_s != offsets.midi_offset_s:
            self._midi_offset_changed(offsets.midi_offset_s)
        self._update_stage_label()
        self.show_frame(self.playback.frame)

    def load_piano_pose(self, path: str | None = None) -> bool:
        """Set the keyboard's pose from a JSON file (``world_to_piano`` 4x4, optionally
        ``units``: a ``registration.json`` serves), as one undoable edit kept by the register
        stage. Returns whether a pose was set."""
        from pipeline.core.errors import InputError
        from pipeline.data.session import PianoFrame, pose_rows
        from pipeline.reconstruction.registration import read_pose_file

        if path is None:
            path, _ = QFileDialog.getOpenFileName(
                self, "Load the piano's pose", str(self.document.root), "Pose (*.json)"
            )
            if not path:
                return False
        try:
            pose, units = read_pose_file(path)
        except InputError as error:
            self.log(str(error))
            self.statusBar().showMessage(str(error))
            return False
        units = units or self.document.session.units
        frame = PianoFrame(units, pose_rows(pose), "manual")
        self.document.set_piano_frame(frame, "Load Piano Pose")
        self.statusBar().showMessage(f"Piano pose loaded from {path}")
        return True

    def register_by_hand(self):
        """Open the dialog that fits the pose to key corners clicked in the views; while it is
        open, a click in a view picks the chosen corner there."""
        from app.piano_registration import ManualRegistrationDialog

        dialog = ManualRegistrationDialog(self.document, parent=self)
        self.camera_grid.set_picking(True)
        self.camera_grid.imageClicked.connect(dialog.add_click)
        dialog.marksChanged.connect(self.camera_grid.set_marks)

        def closed() -> None:
            self.camera_grid.set_picking(False)
            self.camera_grid.set_marks({})
            self.camera_grid.imageClicked.disconnect(dialog.add_click)

        dialog.finished.connect(closed)
        dialog.show()
        return dialog

    def choose_units(self, units: str | None = None) -> None:
        """Say the calibration's unit (mm, cm, m): one undoable edit, which forgets a pose
        found in another unit (the register stage finds it again)."""
        from PySide6.QtWidgets import QInputDialog

        from pipeline.data.calibration import METRES_PER_UNIT
        from pipeline.data.session import PianoFrame

        session = self.document.session
        if units is None:
            choices = list(METRES_PER_UNIT)
            current = choices.index(session.units or "m")
            units, ok = QInputDialog.getItem(
                self, "Calibration units", "The calibration's length unit:", choices, current, False
            )
            if not ok:
                return
        if units != (session.units or "m"):
            self.document.set_piano_frame(PianoFrame(units, None, None), "Set Calibration Units")

    def clear_piano_pose(self) -> None:
        """Forget the keyboard's pose (the register stage then finds it again)."""
        from pipeline.data.session import PianoFrame

        units = self.document.session.units
        self.document.set_piano_frame(PianoFrame(units, None, None), "Clear Piano Pose")

    def _show_registration(self) -> None:
        from pipeline.core.errors import InputError
        from pipeline.reconstruction.registration import read_registration

        try:
            self.quality_panel.set_registration(read_registration(self.document.root))
        except InputError as error:
            self.log(str(error))
            self.quality_panel.set_registration(None)

    def _piano_frame_changed(self) -> None:
        """The keyboard moved in the cameras' world: redraw it in the views, the 3D view's
        cameras with it."""
        calibration = self.document.capture.calibration
        self.camera_grid.set_keyboard_outlines(keyboard_outlines(calibration))
        self.scene3d.set_calibration(calibration)
        self._update_stage_label()

    def _midi_offset_changed(self, midi_offset_s: float) -> None:
        """The notes move on the timeline, so each note's finger is read from the motion again
        (once the offset stops changing: a nudge comes as a stream of changes)."""
        self._fingering_offset_s = midi_offset_s
        notes = self.document.capture.performance.notes
        self.fingering_view.set_notes(notes, midi_offset_s)
        self._fingering_timer.start()

    def _triangulation_changed(self, frames) -> None:
        """Show a new triangulation (``frames`` ``None``) or the edit of some of its frames, in
        steps a few milliseconds apart (each a pass over a long session's detections)."""
        if self.document is None or self.data is None:
            return  # a read that ended after its session closed
        data, result = self.data, self.data.triangulation
        steps = [self._show_rejected_rows, self._show_rejection_figures]
        if frames is not None:
            steps.insert(0, lambda: self.show_frame(self.playback.frame))  # the edit, seen first
        elif result is not None:
            steps.append(lambda: self.show_frame(self.playback.frame))
        self._run_spaced(steps, lambda: self.data is data and data.triangulation is result)

    def _show_rejected_rows(self) -> None:
        rows = self.data.detection_rows()
        if rows is None:
            self.ransac_inspector.clear()
        else:
            self.ransac_inspector.set_rows(self.document.cameras, rows, self.document.session.fps)

    def _show_rejection_figures(self) -> None:
        figures = self.data.rejection_figures() if self.data.detection_rows() else None
        if figures is None:
            return
        self.quality_panel.set_reprojection_errors(figures.inlier_errors_px, figures.threshold_px)
        self.quality_panel.set_rejection_rates(figures.rates)
        frames_with = np.flatnonzero(figures.per_frame)
        self.timeline.set_markers("rejections", frames_with, figures.per_frame[frames_with])

    def _run_spaced(self, steps: list, still: Callable[[], bool]) -> None:
        """Run ``steps`` a few milliseconds apart while ``still()`` holds and the session is
        open; :attr:`loaded` is false until they are done."""
        self._showing += 1
        run_spaced(
            self,
            steps,
            wanted=lambda: self.document is not None and still(),
            finished=self._shown,
        )

    def _motion_changed(self) -> None:
        """Show the new motion in steps a few milliseconds apart (each well under 100 ms even
        with software rendering), so that the window answers while a long session arrives."""
        if self.document is None or self.data is None:
            return  # a read that ended after its session closed
        data, motion = self.data, self.data.motion
        meshes: list = []  # the hand meshes, once made
        steps = [
            lambda: self._show_motion(motion),
            self._render_scene_soon,
            self._update_fingering,
        ]
        if motion is not None:
            # The hand models are made once, one step each (about 50 ms each at the first open).
            steps += [built_in_models_step(side) for side in SIDES]
            steps += [
                lambda: meshes.append(data.hand_meshes()),
                lambda: _pose_first(meshes[0], self.playback.frame),
                lambda: self._show_hand_meshes(meshes[0]),
                self._render_scene_soon,
            ]
            if motion.stage == "ik":
                steps.append(self._mark_ik_corrections)
        # A motion changed since has steps of its own.
        self._run_spaced(steps, lambda: self.data is data and data.motion is motion)

    def _shown(self, _completed: bool) -> None:
        self._showing -= 1

    @property
    def loaded(self) -> bool:
        """Whether the session's arrays have arrived and every view shows them (no background
        read, no update in steps still under way)."""
        return (self.data is None or self.data.loaded) and self._showing == 0

    def _show_motion(self, motion) -> None:
        if motion is None:
            self.scene3d.set_motion(None, render=False)
        else:
            fps = self.document.session.fps
            self.scene3d.set_motion(motion.joints, motion.pressed, fps, render=False)

    def _show_hand_meshes(self, meshes) -> None:
        """The fitted hands as meshes, in the style the user last chose (mesh at first)."""
        had_meshes = self.scene3d.has_hand_meshes
        style = self.scene3d.hand_style if had_meshes else "mesh"
        faces = None if meshes is None else meshes.faces
        self.scene3d.set_hand_meshes(meshes, faces, render=False)
        if meshes is not None:
            self.scene3d.set_hand_style(style, render=False)

    def _mark_ik_corrections(self) -> None:
        per_frame = self.data.ik_corrections()
        if per_frame is not None:
            frames = np.flatnonzero(per_frame)
            self.timeline.set_markers("IK corrections", frames, per_frame[frames])

    def _update_fingering(self) -> None:
        from pipeline.reconstruction.fingering import fingering_from_motion, fingering_statistics

        self._fingering_timer.stop()
        if self.data is None or self.document is None:
            return
        motion, document = self.data.motion, self.document
        notes = document.capture.performance.notes
        if motion is None:
            self.fingering = None
            self.fingering_view.set_fingering(None)
            return
        midi_offset_s = document.offsets.midi_offset_s
        read = self.data.fingering_at(midi_offset_s)
        if read is None:
            fingering = fingering_from_motion(
                motion.joints, notes, document.session.fps, midi_offset_s
            )
            read = fingering, fingering_statistics(fingering, notes)
        self.fingering = read[0]
        self.fingering_view.set_fingering(read[0])
        self.fingering_view.set_statistics(read[1])

    def _show_sync_result(self) -> None:
        result = self.data.sync_result()
        if result is None:
            return
        self.sync_panel.show_sync_result(result)
        self.timeline.set_envelopes(
            {
                name: (camera.envelope, camera.envelope_rate_hz, 0.0)
                for name, camera in result.cameras.items()
                if len(camera.envelope)
            }
        )

    def _update_title(self, *_args) -> None:
        document = self.document
        if document is None:
            self.setWindowTitle(APP_NAME)
            return
        mark = "*" if document.dirty else ""
        if document.read_only:
            mark += " [read-only]"
        self.setWindowTitle(f"{document.session.name}{mark} — {APP_NAME}")

    def _update_stage_label(self) -> None:
        if self.data is None:
            self.stage_label.setText("")
            return
        statuses = self.data.statuses()
        self.stage_label.setText(
            "  ".join(f"{stage} {STATUS_MARKS[status]}" for stage, status in statuses.items())
        )
        for stage, action in self.stage_actions.items():
            stale = statuses.get(stage) == Freshness.STALE
            action.setText(f"&{self.stage_menus[stage]}" + ("  (stale)" if stale else ""))

    # ------------------------------------------------------------------------------------------
    # Edits from the views

    def _undo(self) -> None:
        if self.document is not None:
            self.document.undo_stack.undo()

    def _redo(self) -> None:
        if self.document is not None:
            self.document.undo_stack.redo()

    def _camera_offset_edited(self, camera: str, frames: float) -> None:
        try:
            self.document.set_camera_offset(camera, frames)
        except ValueError as error:
            self.log(str(error))
            self.sync_panel.set_offsets(self.document.offsets)

    def _midi_offset_edited(self, seconds: float) -> None:
        self.document.set_midi_offset(seconds)

    def _override_requested(self, camera: str, hand: int, joint: int, verdict: str) -> None:
        chosen = None if verdict == "clear" else verdict
        self.document.set_override(camera, self.playback.frame, hand, joint, chosen)

    def _detection_clicked(self, camera: str, hand: int, joint: int) -> None:
        view = self.camera_grid.view(camera)
        self.statusBar().showMessage(view.joint_description(hand, joint), 8000)

    def _go_to_detection(self, frame: int, camera: str, hand: int, joint: int) -> None:
        self.playback.pause()
        self.playback.set_frame(frame)
        self.camera_grid.focus_camera(camera)
        if joint >= 0:
            self.camera_grid.view(camera).select_joint(hand, joint)

    def _note_clicked(self, index: int, onset_common_s: float) -> None:
        self.playback.set_frame(round(onset_common_s * self.document.session.fps))

    def annotate(self) -> None:
        frame = self.playback.frame
        text, ok = QInputDialog.getText(
            self, "Note", f"Note at frame {frame}:", text=self.document.annotations.get(frame, "")
        )
        if ok:
            self.document.set_annotation(frame, text)

    # ------------------------------------------------------------------------------------------
    # Jobs

    def _start(self, name: str, function, *args, on_success=None) -> None:
        """Run ``function(snapshot, *args, progress)`` in the worker process (every job writes
        into the session folder: none on a read-only document)."""
        if self.document is not None and self.document.read_only:
            self.statusBar().showMessage(f"Read-only: {self.document.read_only_reason}", 5000)
            return
        if self.jobs.busy:
            self.statusBar().showMessage(f"{self.jobs.current.name} is still running", 5000)
            return
        self.jobs.run_in_process(
            name, function, (self.document.snapshot(), *args), on_success or self._apply_result
        )

    def run_sync(self) -> None:
        self._start("Auto-sync", pipeline_actions.sync)

    def run_stage(self, stage: str, keep_sync: bool = False) -> None:
        name = self.stage_menus[stage]
        self._start(
            name,
            pipeline_actions.stages,
            [stage],
            True,
            keep_sync,
            on_success=lambda result: self._apply_or_ask(
                result, lambda: self.run_stage(stage, True)
            ),
        )

    def run_evaluate(self) -> None:
        self._start("Evaluate", pipeline_actions.evaluate)

    def run_all(self, keep_sync: bool = False) -> None:
        self._start(
            "Run All",
            pipeline_actions.run_all,
            keep_sync,
            on_success=lambda result: self._apply_or_ask(result, lambda: self.run_all(True)),
        )

    def _apply_or_ask(self, result: ActionResult, again) -> str:
        """Apply a job's result; when triangulation was refused for unsynced cameras, say why
        (the sync panel shows it too) and offer to go on with the offsets as they are."""
        line = self._apply_result(result)
        if not result.unsynced:
            return line
        self._show_sync_result()
        answer = QMessageBox.question(
            self,
            "Cameras not synced",
            "\n\n".join(result.unsynced)
            + "\n\nTriangulate with the offsets as they are now in the sync panel?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.Cancel,
            QMessageBox.StandardButton.Cancel,
        )
        if answer == QMessageBox.StandardButton.Yes:
            QTimer.singleShot(0, again)  # once this job's bookkeeping is done
        return line

    def run_detect(self) -> None:
        import onnxruntime

        session = self.document.session
        dialog = dialogs.DetectDialog(
            self.document.cameras,
            {camera: session.video_path(camera) is not None for camera in self.document.cameras},
            model=str(self.settings.value("detect/model", "")),
            detector=str(self.settings.value("detect/detector", "")),
            cuda_available="CUDAExecutionProvider" in onnxruntime.get_available_providers(),
            parent=self,
        )
        if not dialogs.accepted(dialog):
            return
        options = dialog.options()
        self.settings.setValue("detect/model", options.model or "")
        self.settings.setValue("detect/detector", options.detector or "")
        self._start(
            "Detect",
            pipeline_actions.detect,
            options.model,
            options.detector,
            list(options.cameras),
            options.device,
            on_success=self._apply_detection,
        )

    def run_import_keypoints(self) -> None:
        dialog = dialogs.ImportKeypointsDialog(
            self.document.cameras,
            has_keypoints=self.document.session.keypoints2d_path is not None
            and self.document.session.keypoints2d_path.is_file(),
            parent=self,
        )
        if not dialogs.accepted(dialog):
            return
        options = dialog.options()
        self._start(
            "Import Keypoints",
            pipeline_actions.import_keypoints,
            options.sources,
            options.format,
            options.swap_handedness,
            on_success=self._apply_detection,
        )

    def _apply_detection(self, result: ActionResult) -> str:
        self.document.name_keypoints2d()
        if result.detectors:
            self.document.record_detectors(result.detectors)
        self.data.reload_keypoints()
        return self._apply_result(result)

    def _apply_result(self, result: ActionResult) -> str:
        for line in result.lines:
            self.log(line)
        if result.offsets is not None:
            self.document.set_offsets(result.offsets)
            self._show_sync_result()
        if result.piano_frame is not None:
            self.document.set_piano_frame(result.piano_frame)
        if result.results_changed:
            self.data.reload_results(background=True)
            self._update_stage_label()
            self._show_registration()
        if result.report is not None:
            self.quality_panel.set_report(result.report)
        return result.lines[0] if result.lines else ""

    def _fill_after_results(self) -> None:
        frames = max(self.data.frame_count, 1)
        if frames != self.playback.frame_count:
            self.playback.set_frame_count(frames)
            self.timeline.set_timeline(frames, self.document.session.fps)
        self._update_stage_label()

    def _job_started(self, name: str) -> None:
        self.progress_bar.setValue(0)
        self.progress_bar.show()
        self.cancel_button.show()
        self.cancel_action.setEnabled(True)
        self.statusBar().showMessage(f"{name}…")
        self.log(f"{name} started")

    def _job_progressed(self, name: str, fraction: float, message: str) -> None:
        self.progress_bar.setValue(int(fraction * 1000))
        self.statusBar().showMessage(f"{name}: {message}")

    def _job_finished(self, name: str, status: str, message: str) -> None:
        self.progress_bar.hide()
        self.cancel_button.hide()
        self.cancel_action.setEnabled(False)
        self.statusBar().showMessage(message, 15000)
        if status != JobStatus.DONE:  # a finished job's lines were logged as its result was applied
            self.log(message)
        if status == JobStatus.FAILED:
            QMessageBox.warning(self, f"{name} failed", message)

    # ------------------------------------------------------------------------------------------
    # Import, export

    def import_piece(self, piece: str | None = None, out: str | None = None) -> bool:
        """Make a session of a dataset piece (motion.pkl + midi.mid) and open it."""
        from pipeline.synthetic.piece_import import session_from_piece

        if piece is None:
            piece = QFileDialog.getExistingDirectory(
                self, "Choose a FürElise piece folder (motion.pkl and midi.mid)"
            )
        if not piece:
            return False
        if out is None:
            out = QFileDialog.getExistingDirectory(
                self, "Choose an empty folder for the new session"
            )
        if not out or not self._maybe_save():
            return False
        try:
            folder = session_from_piece(piece, out)
        except InputError as error:
            QMessageBox.warning(self, "Cannot import the piece", str(error))
            return False
        return self.open_session(folder)

    def export_pig(self, path: str | None = None) -> bool:
        if self.document is None or self.fingering is None:
            QMessageBox.information(
                self,
                "Export fingering",
                "There is no motion to read the fingering from yet: run the pipeline first.",
            )
            return False
        if path is None:
            path, _ = QFileDialog.getSaveFileName(
                self,
                "Export the fingering",
                str(self.document.root / "fingering.txt"),
                "PIG fingering files (*.txt)",
            )
        if not path:
            return False
        from pipeline.reconstruction.pig import midi_key_signatures, write_pig

        write_pig(
            path,
            self.document.capture.performance.notes,
            self.fingering,
            key_signatures=midi_key_signatures(self.document.session.midi_path),
        )
        self.statusBar().showMessage(f"Exported the fingering to {path}", 8000)
        return True

    def export_joints(self, path: str | None = None) -> bool:
        motion = None if self.data is None else self.data.motion
        if motion is None:
            return False
        if path is None:
            path, _ = QFileDialog.getSaveFileName(
                self, "Export the 3D joints", str(self.document.root / "joints.csv"), "CSV (*.csv)"
            )
        if not path:
            return False
        from app.export import write_joints_csv

        write_joints_csv(path, motion.joints, self.document.session.fps)
        self.statusBar().showMessage(f"Exported {motion.stage} joints to {path}", 8000)
        return True

    # ------------------------------------------------------------------------------------------

    def log(self, line: str) -> None:
        self.log_view.appendPlainText(line)

    def _about(self) -> None:
        QMessageBox.about(
            self,
            f"About {APP_NAME}",
            f"{APP_NAME}: capture, curate and physically synthesize the hand motion of piano "
            "performance.",
        )


def _offscreen() -> bool:
    return QGuiApplication.platformName() in ("offscreen", "minimal")


@contextmanager
def _busy():
    """A wait cursor while the GUI thread loads (a long session takes seconds)."""
    QGuiApplication.setOverrideCursor(Qt.CursorShape.WaitCursor)
    try:
        yield
    finally:
        QGuiApplication.restoreOverrideCursor()


def _make_scene3d() -> QWidget:
    """The 3D view, or its placeholder where the platform cannot host OpenGL (no display)."""
    if _offscreen():
        from widgets.scene3d_placeholder import Scene3DPlaceholder

        return Scene3DPlaceholder("The 3D view needs a display (run under a desktop or xvfb-run).")
    from widgets.view3d import Scene3D

    return Scene3D()
