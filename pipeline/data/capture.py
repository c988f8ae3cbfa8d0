"""A capture session loaded whole: ``session.json`` with its calibration and MIDI, checked."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.midi import Performance, read_midi
from pipeline.data.calibration import Calibration, load_calibration
from pipeline.data.session import Session, load_session


@dataclass(frozen=True)
class Capture:
    """A session and the files every stage needs, validated against each other.

    Attributes
    ----------
    session
        The parsed ``session.json``.
    calibration
        Exactly the session's cameras, in the session's order, in the piano frame and in metres:
        the file's calibration moved by the session's ``units`` and ``piano_pose``. Every stage
        works in this frame.
    performance
        The piano's MIDI recording.
    file_calibration
        The same cameras as the file gives them (its world, its unit): what the piano
        registration reads.
    """

    session: Session
    calibration: Calibration
    performance: Performance
    file_calibration: Calibration | None = None

    @property
    def world_calibration(self) -> Calibration:
        """The file's cameras in their own world, scaled to metres by the session's ``units``."""
        source = self.file_calibration or self.calibration
        if self.file_calibration is None:
            return source
        return source.in_frame(np.eye(4), self.session.metres_per_unit)


def load_capture(path: str | os.PathLike[str]) -> Capture:
    """Load a session folder (or its ``session.json``) with its calibration and MIDI.

    Raises
    ------
    InputError
        One line naming the file at fault: the session file, a file it names that is missing,
        a calibration that does not hold the session's cameras, or a MIDI file that cannot be
        read.
    """
    session = load_session(path)
    missing = session.missing_files()
    if missing:
        raise InputError(None, missing[0])
    file_calibration = load_calibration(session.calibration_path, session.cameras)
    performance = read_midi(session.midi_path)
    return Capture(
        session=session,
        calibration=in_piano_frame(file_calibration, session),
        performance=performance,
        file_calibration=file_calibration,
    )


def in_piano_frame(calibration: Calibration, session: Session) -> Calibration:
    """The file's ``calibration`` in the piano frame, in metres (as it is when both the unit is
    metres and the pose the identity)."""
    if session.units in (None, "m") and session.piano_pose is None:
        return calibration
    return calibration.in_frame(session.world_to_piano, session.metres_per_unit)
