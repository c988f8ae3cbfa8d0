"""The session document: the open session as it is being edited, with undo, save and autosave.

The document wraps the pipeline's :class:`~pipeline.data.capture.Capture` with what the user
changes:
the sync offsets, per-detection overrides and annotations. Every change is a command on the
document's :class:`QUndoStack` (see :mod:`app.commands`), so that undo and redo work everywhere,
and the stack's clean state is the saved state.

Files
-----
``session.json``
    Written by :meth:`SessionDocument.save`, atomically. Overrides go under ``overrides``
    (``{camera: [[frame, hand, joint, "in" | "out"], ...]}``, common frames) and annotations
    under ``annotations`` (``[{"frame": f, "text": "..."}]``): keys that other tools keep.
``.session.json.autosave``
    The unsaved state, written now and then while there are unsaved changes and removed on
    save. Finding one newer than ``session.json`` on open means the application did not close
    cleanly: :func:`recovery_available` tells, and :meth:`SessionDocument.recover` takes it up.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoStack

from app.commands import (
    RecoverEdits,
    SetAnnotation,
    SetCameraOffset,
    SetMidiOffset,
    SetOffsets,
    SetOverrides,
    SetPianoFrame,
)
from pipeline.core import json_limits
from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.capture import Capture, in_piano_frame, load_capture
from pipeline.data.detector_sources import record_detectors
from pipeline.data.keypoints2d import name_keypoints2d
from pipeline.data.layout import KEYPOINTS2D_FILE
from pipeline.data.overrides import OVERRIDES_KEY, DetectionKey, overrides_to_json, read_overrides
from pipeline.data.session import (
    FILENAME,
    PianoFrame,
    SyncOffsets,
    save_session,
    session_from_dict,
)
from pipeline.data.session_lock import SessionLock, SessionLocked

AUTOSAVE_NAME = f".{FILENAME}.autosave"
ANNOTATIONS_KEY = "annotations"

# (camera, common frame, hand, joint)


def autosave_path(session_root: str | os.PathLike[str]) -> Path:
    """The side file that holds a session's unsaved state."""
    return Path(session_root) / AUTOSAVE_NAME


def recovery_available(session_root: str | os.PathLike[str]) -> bool:
    """Whether unsaved edits from a session that did not close cleanly are waiting."""
    side = autosave_path(session_root)
    saved = Path(session_root) / FILENAME
    if not side.is_file():
        return False
    return not saved.is_file() or side.stat().st_mtime_ns >= saved.stat().st_mtime_ns


class SessionDocument(QObject):
    """An open session, its unsaved edits and their history.

    Views never change the document directly: they call the edit methods here
    (:meth:`set_camera_offset`, :meth:`set_override`, ...), each of which pushes one undoable
    command. The commands call the ``apply_*`` methods, which change the state and emit.

    Signals
    -------
    offsetsChanged()
        A camera's or the MIDI's offset changed.
    pianoFrameChanged()
        The calibration's unit or the keyboard's pose changed (``capture.calibration`` with it).
    overridesChanged(object frames)
        Overrides changed at these common frames (a sorted list of int).
    annotationsChanged()
    dirtyChanged(bool dirty)
    saved(str path)
    """

    offsetsChanged = Signal()
    pianoFrameChanged = Signal()
    overridesChanged = Signal(object)
    annotationsChanged = Signal()
    dirtyChanged = Signal(bool)
    saved = Signal(str)

    def __init__(self, capture: Capture, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._capture = dataclasses.replace(capture, session=copy.deepcopy(capture.session))
        self._overrides = read_overrides(self._capture.session)
        self._annotations = _annotations_from_session(self._capture.session.extra)
        self.undo_stack = QUndoStack(self)
        self.undo_stack.cleanChanged.connect(self._clean_changed)
        self._lock = SessionLock(self._capture.session.root, "the app")
        self.read_only_reason = ""

    def take_lock(self) -> str:
        """Hold the session's write lock while the document is open (one writer per session:
        the command line and a second window are refused while it is held).

        Returns
        -------
        str
            '' when held; otherwise who holds it, and the document is read-only: it can be
            viewed and edited but not saved, and no job may write to it.
        """
        try:
            self._lock.acquire()
        except SessionLocked as locked:
            self.read_only_reason = f"it is being written by {locked.holder}"
        except InputError as error:  # a read-only folder
            self.read_only_reason = error.problem
        return self.read_only_reason

    def release_lock(self) -> None:
        self._lock.release()

    @property
    def read_only(self) -> bool:
        return bool(self.read_only_reason)

    def _clean_changed(self, clean: bool) -> None:
        self.dirtyChanged.emit(not clean)

    @classmethod
    def open(cls, path: str | os.PathLike[str], parent: QObject | None = None) -> SessionDocument:
        """Load the session at ``path`` (raises :class:`InputError` with one line)."""
        return cls(load_capture(path), parent)

    # ------------------------------------------------------------------------------------------
    # What it holds

    @property
    def capture(self) -> Capture:
        """The session as edited (offsets and overrides included), for the pipeline's stages."""
        return self._capture

    def snapshot(self) -> Capture:
        """The session as it is now, detached from later edits (for a job to work on)."""
        return dataclasses.replace(self._capture, session=copy.deepcopy(self._capture.session))

    @property
    def session(self):
        return self._capture.session

    @property
    def root(self) -> Path:
        return self._capture.session.root

    @property
    def cameras(self) -> list[str]:
        return list(self._capture.session.cameras)

    @property
    def offsets(self) -> SyncOffsets:
        return self._capture.session.sync

    @property
    def overrides(self) -> dict[DetectionKey, str]:
        """``(camera, frame, hand, joint) -> "in" | "out"`` (a copy)."""
        return dict(self._overrides)

    def override(self, camera: str, frame: int, hand: int, joint: int) -> str | None:
        return self._overrides.get((camera, int(frame), int(hand), int(joint)))

    @property
    def annotations(self) -> dict[int, str]:
        """Common frame -> text (a copy)."""
        return dict(self._annotations)

    @property
    def dirty(self) -> bool:
        return not self.undo_stack.isClean()

    def override_masks(self, frame_count: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """``(force_in, force_out)``, each ``(C, F, 2, 21)`` bool, for ``frame_count`` frames."""
        shape = (len(self.cameras), frame_count, HANDS, JOINTS)
        force_in, force_out = np.zeros(shape, bool), np.zeros(shape, bool)
        for (camera, frame, hand, joint), verdict in self._overrides.items():
            if 0 <= frame < frame_count:
                mask = force_in if verdict == "in" else force_out
                mask[self.cameras.index(camera), frame, hand, joint] = True
        return force_in, force_out

    # ------------------------------------------------------------------------------------------
    # Edits (each one undoable command)

    def set_camera_offset(self, camera: str, frames: float) -> None:
        """Put ``camera``'s video frame ``frames`` at common frame 0 (the reference stays 0)."""
        if camera not in self.cameras:
            raise KeyError(camera)
        if camera == self.cameras[0]:
            raise ValueError(f"{camera} is the reference camera: its offset is 0")
        old = self.offsets.camera_offsets[camera]
        if float(frames) != old:
            self.undo_stack.push(SetCameraOffset(self, camera, old, float(frames)))

    def set_midi_offset(self, seconds: float) -> None:
        old = self.offsets.midi_offset_s
        if float(seconds) != old:
            self.undo_stack.push(SetMidiOffset(self, old, float(seconds)))

    def set_offsets(self, offsets: SyncOffsets, text: str = "Auto-sync") -> None:
        """All offsets at once (what auto-sync found), as one command."""
        old = copy.deepcopy(self.offsets)
        same = old.camera_offsets == offsets.camera_offsets
        if not same or old.midi_offset_s != offsets.midi_offset_s:
            self.undo_stack.push(SetOffsets(self, old, copy.deepcopy(offsets), text))

    def set_piano_frame(self, frame: PianoFrame, text: str = "Register Piano") -> None:
        """The unit and the keyboard's pose at once, as one command (nothing when unchanged)."""
        old = self.session.piano_frame
        if frame != old:
            self.undo_stack.push(SetPianoFrame(self, old, frame, text))

    def set_override(
        self, camera: str, frame: int, hand: int, joint: int, verdict: str | None
    ) -> None:
        """Force one detection ``"in"`` or ``"out"`` of triangulation, or clear (``None``)."""
        self.set_overrides([(camera, frame, hand, joint)], verdict)

    def set_overrides(self, keys: list[DetectionKey], verdict: str | None) -> None:
        """The same verdict for many detections, as one command."""
        if verdict not in ("in", "out", None):
            raise ValueError(f'a verdict is "in", "out" or None, not {verdict!r}')
        keys = [self._checked_key(key) for key in keys]
        before = {key: self._overrides.get(key) for key in keys}
        if any(value != verdict for value in before.values()):
            self.undo_stack.push(SetOverrides(self, before, verdict))

    def set_annotation(self, frame: int, text: str | None) -> None:
        """A note at a common frame; empty text or ``None`` removes it."""
        text = (text or "").strip() or None
        old = self._annotations.get(int(frame))
        if old != text:
            self.undo_stack.push(SetAnnotation(self, int(frame), old, text))

    def _checked_key(self, key: DetectionKey) -> DetectionKey:
        camera, frame, hand, joint = key
        if camera not in self.cameras or not (
            0 <= hand < HANDS and 0 <= joint < JOINTS and frame >= 0
        ):
            raise ValueError(f"no such detection: {key}")
        return camera, int(frame), int(hand), int(joint)

    # ------------------------------------------------------------------------------------------
    # State changes (called by the commands only)

    def apply_camera_offset(self, camera: str, frames: float) -> None:
        self.offsets.camera_offsets[camera] = float(frames)
        self.offsetsChanged.emit()

    def apply_midi_offset(self, seconds: float) -> None:
        self.offsets.midi_offset_s = float(seconds)
        self.offsetsChanged.emit()

    def apply_offsets(self, offsets: SyncOffsets) -> None:
        self.session.sync = copy.deepcopy(offsets)
        self.offsetsChanged.emit()

    def apply_piano_frame(self, frame: PianoFrame) -> None:
        self.session.set_piano_frame(frame)
        source = self._capture.file_calibration or self._capture.calibration
        calibration = in_piano_frame(source, self.session)
        self._capture = dataclasses.replace(self._capture, calibration=calibration)
        self.pianoFrameChanged.emit()

    def apply_overrides(self, verdicts: dict[DetectionKey, str | None]) -> None:
        for key, verdict in verdicts.items():
            if verdict is None:
                self._overrides.pop(key, None)
            else:
                self._overrides[key] = verdict
        self.session.extra[OVERRIDES_KEY] = overrides_to_json(self._overrides, self.cameras)
        if not self.session.extra[OVERRIDES_KEY]:
            del self.session.extra[OVERRIDES_KEY]
        self.overridesChanged.emit(sorted({key[1] for key in verdicts}))

    def apply_annotation(self, frame: int, text: str | None) -> None:
        if text is None:
            self._annotations.pop(frame, None)
        else:
            self._annotations[frame] = text
        items = [{"frame": f, "text": t} for f, t in sorted(self._annotations.items())]
        if items:
            self.session.extra[ANNOTATIONS_KEY] = items
        else:
            self.session.extra.pop(ANNOTATIONS_KEY, None)
        self.annotationsChanged.emit()

    def name_keypoints2d(self) -> None:
        """Name the new ``keypoints2d.npz`` (detected or imported) as the session's, at once
        and in ``session.json`` too (that field alone): the stages read it there. Not undoable:
        the file exists whatever the user undoes."""
        if self.session.keypoints2d is None:
            name_keypoints2d(self.root, KEYPOINTS2D_FILE)
            self.session.keypoints2d = KEYPOINTS2D_FILE

    def record_detectors(self, detectors: dict[str, str]) -> None:
        """Record what made the new keypoints of some cameras, at once and in ``session.json``
        too (that field alone), as :meth:`name_keypoints2d` does: the triangulation reads it
        to apply the detector's profile."""
        record_detectors(self.root, detectors)
        self.session.detectors.update(detectors)

    # ------------------------------------------------------------------------------------------
    # Saving

    def save(self) -> Path:
        """Write ``session.json`` atomically; the document is then clean and the autosave gone.

        Raises
        ------
        InputError
            The document is read-only (another writer holds the session).
        """
        if self.read_only:
            raise InputError(self.root, f"is open read-only: {self.read_only_reason}")
        path = save_session(self.session)
        self.undo_stack.setClean()
        self.discard_autosave()
        self.saved.emit(str(path))
        return path

    def save_as(self, folder: str | os.PathLike[str]) -> Path:
        """Write the session into another folder, its files still found where they are.

        The paths it names (videos, MIDI, calibration, keypoints) are rewritten relative to the
        new folder; results are not copied (the new session starts without any).
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(folder, "is not a folder")
        if (folder / FILENAME).exists() and folder.resolve() != self.root.resolve():
            raise InputError(folder / FILENAME, "already exists: choose an empty folder")
        moved = _relocated(self.session, folder)
        path = save_session(moved)
        old_root = self.root
        self._capture = dataclasses.replace(self._capture, session=moved)
        self.undo_stack.setClean()
        autosave_path(old_root).unlink(missing_ok=True)
        self.saved.emit(str(path))
        return path

    def autosave(self) -> Path | None:
        """Write the unsaved state beside ``session.json`` (nothing when clean or read-only)."""
        if not self.dirty or self.read_only:
            return None
        path = autosave_path(self.root)
        text = json.dumps(self.session.to_json_dict(), indent=2, allow_nan=False) + "\n"
        atomic_write_text(path, text)
        return path

    def discard_autosave(self) -> None:
        if not self.read_only:  # the autosave is the holder's business then
            autosave_path(self.root).unlink(missing_ok=True)

    def recover(self) -> bool:
        """Take up the autosaved edits as one undoable command; ``False`` when there are none.

        Raises
        ------
        InputError
            The autosave file is unreadable or not a valid session (it is left in place).
        """
        path = autosave_path(self.root)
        if not path.is_file():
            return False
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise InputError(path, f"cannot be read ({error})") from None
        data = json_limits.loads(text, path)
        recovered = session_from_dict(data, self.root, source=path)
        if recovered.cameras != self.cameras:
            raise InputError(path, "holds other cameras than the session: not recovered")
        self.undo_stack.push(RecoverEdits(self, self._state(), _state_of(recovered)))
        return True

    def _state(self) -> dict[str, Any]:
        return _state_of(self.session)

    def apply_state(self, state: dict[str, Any]) -> None:
        """Offsets, overrides and annotations from :func:`_state_of` (for whole-state commands)."""
        self.session.sync = copy.deepcopy(state["sync"])
        for key in (OVERRIDES_KEY, ANNOTATIONS_KEY):
            if state[key] is None:
                self.session.extra.pop(key, None)
            else:
                self.session.extra[key] = copy.deepcopy(state[key])
        self._overrides = read_overrides(self.session)
        self._annotations = _annotations_from_session(self.session.extra)
        self.offsetsChanged.emit()
        self.overridesChanged.emit(None)
        self.annotationsChanged.emit()


# ----------------------------------------------------------------------------------------------
# Helpers


def _state_of(session) -> dict[str, Any]:
    return {
        "sync": copy.deepcopy(session.sync),
        OVERRIDES_KEY: copy.deepcopy(session.extra.get(OVERRIDES_KEY)),
        ANNOTATIONS_KEY: copy.deepcopy(session.extra.get(ANNOTATIONS_KEY)),
    }


def _annotations_from_session(extra: dict[str, Any]) -> dict[int, str]:
    items = extra.get(ANNOTATIONS_KEY) or []
    annotations = {}
    for item in items if isinstance(items, list) else []:
        if isinstance(item, dict) and isinstance(item.get("frame"), int):
            annotations[item["frame"]] = str(item.get("text", ""))
    return annotations


def _relocated(session, folder: Path):
    """A copy of ``session`` living in ``folder``, naming the same files."""

    def moved(relative: str) -> str:
        return os.path.relpath(session.resolve(relative).resolve(), folder.resolve())

    new = copy.deepcopy(session)
    new.root = folder
    new.midi = moved(session.midi)
    new.calibration = moved(session.calibration)
    new.videos = {camera: moved(path) for camera, path in session.videos.items()}
    if session.keypoints2d is not None:
        new.keypoints2d = moved(session.keypoints2d)
    return new
