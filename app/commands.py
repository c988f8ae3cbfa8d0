"""Undoable edits of a :class:`~app.document.SessionDocument`, one class per kind of edit.

Each command stores what it needs to undo itself. Successive nudges of one offset merge into a
single step (as a text editor merges typing), so that undo takes back the whole adjustment.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from PySide6.QtGui import QUndoCommand

from pipeline.data.session import PianoFrame, SyncOffsets

if TYPE_CHECKING:
    from app.document import SessionDocument
    from pipeline.data.overrides import DetectionKey

_CAMERA_OFFSET_ID = 1
_MIDI_OFFSET_ID = 2


class SetCameraOffset(QUndoCommand):
    def __init__(self, document: SessionDocument, camera: str, old: float, new: float) -> None:
        super().__init__()
        self.document, self.camera, self.old, self.new = document, camera, old, new
        self._label()

    def _label(self) -> None:
        self.setText(f"{self.camera} offset {self.new:+.2f} frames")

    def id(self) -> int:
        return _CAMERA_OFFSET_ID

    def mergeWith(self, other: QUndoCommand) -> bool:
        if not isinstance(other, SetCameraOffset) or other.camera != self.camera:
            return False
        self.new = other.new
        self._label()
        return True

    def redo(self) -> None:
        self.document.apply_camera_offset(self.camera, self.new)

    def undo(self) -> None:
        self.document.apply_camera_offset(self.camera, self.old)


class SetMidiOffset(QUndoCommand):
    def __init__(self, document: SessionDocument, old: float, new: float) -> None:
        super().__init__()
        self.document, self.old, self.new = document, old, new
        self._label()

    def _label(self) -> None:
        self.setText(f"MIDI offset {self.new * 1000:+.1f} ms")

    def id(self) -> int:
        return _MIDI_OFFSET_ID

    def mergeWith(self, other: QUndoCommand) -> bool:
        if not isinstance(other, SetMidiOffset):
            return False
        self.new = other.new
        self._label()
        return True

    def redo(self) -> None:
        self.document.apply_midi_offset(self.new)

    def undo(self) -> None:
        self.document.apply_midi_offset(self.old)


class SetOffsets(QUndoCommand):
    """Every offset at once (auto-sync)."""

    def __init__(
        self, document: SessionDocument, old: SyncOffsets, new: SyncOffsets, text: str
    ) -> None:
        super().__init__(text)
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document.apply_offsets(self.new)

    def undo(self) -> None:
        self.document.apply_offsets(self.old)


class SetPianoFrame(QUndoCommand):
    """The calibration's unit and the keyboard's pose at once (registered, loaded or clicked)."""

    def __init__(self, document: SessionDocument, old: PianoFrame, new: PianoFrame, text: str):
        super().__init__(text)
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document.apply_piano_frame(self.new)

    def undo(self) -> None:
        self.document.apply_piano_frame(self.old)


class SetOverrides(QUndoCommand):
    """One verdict for some detections; undo restores each one's previous verdict."""

    def __init__(
        self,
        document: SessionDocument,
        before: dict[DetectionKey, str | None],
        verdict: str | None,
    ) -> None:
        super().__init__()
        self.document, self.before, self.verdict = document, before, verdict
        (camera, frame, hand, joint), *rest = before
        what = {"in": "Force in", "out": "Force out", None: "Clear override of"}[verdict]
        where = f"{camera} frame {frame} {'LR'[hand]} joint {joint}"
        self.setText(f"{what} {where}" + (f" and {len(rest)} more" if rest else ""))

    def redo(self) -> None:
        self.document.apply_overrides(dict.fromkeys(self.before, self.verdict))

    def undo(self) -> None:
        self.document.apply_overrides(self.before)


class SetAnnotation(QUndoCommand):
    def __init__(
        self, document: SessionDocument, frame: int, old: str | None, new: str | None
    ) -> None:
        super().__init__("Remove note" if new is None else f"Note at frame {frame}")
        self.document, self.frame, self.old, self.new = document, frame, old, new

    def redo(self) -> None:
        self.document.apply_annotation(self.frame, self.new)

    def undo(self) -> None:
        self.document.apply_annotation(self.frame, self.old)


class RecoverEdits(QUndoCommand):
    """The edits found in an autosave file, taken up at once."""

    def __init__(self, document: SessionDocument, old: dict[str, Any], new: dict[str, Any]) -> None:
        super().__init__("Recover unsaved edits")
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document.apply_state(self.new)

    def undo(self) -> None:
        self.document.apply_state(self.old)
