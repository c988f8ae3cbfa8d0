"""A capture session loaded whole: ``session.json`` with its calibration and MIDI, checked."""

from __future__ import annotations

import os
from dataclasses import dataclass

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
        Exactly the session's cameras, in the session's order.
    performance
        The piano's MIDI recording.
    """

    session: Session
    calibration: Calibration
    performance: Performance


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
    calibration = load_calibration(session.calibration_path, session.cameras)
    performance = read_midi(session.midi_path)
    return Capture(session=session, calibration=calibration, performance=performance)
