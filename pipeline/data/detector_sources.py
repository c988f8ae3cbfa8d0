"""What made each camera's 2D keypoints, and which detector profile that calls for.

``session.json``'s ``detectors`` names, per camera, the source of its keypoints: the built-in
detector, a user's model, an imported format or the synthetic generator's model. The
reconstruction reads it to undo a known detector's landmark offsets
(:mod:`pipeline.reconstruction.landmarks`), and ``evaluate`` says it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from pipeline.data.detector_profile import BUILTIN_PROFILE, DetectorProfile, read_profile
from pipeline.data.session import Session

#: The built-in detector (MediaPipe Hands' models, :mod:`pipeline.reconstruction.mediapipe_hands`).
BUILTIN = "mediapipe_hands"
#: The synthetic generator's detector models (``demo --detections``).
SYNTHETIC_NOISE = "synthetic:noise"
SYNTHETIC_REALISTIC = "synthetic:realistic"

#: Sources whose landmarks are MediaPipe Hands' and so sit where its profile says. The
#: realistic synthetic model is drawn from that profile.
_PROFILES = {
    BUILTIN: BUILTIN_PROFILE,
    "imported:mediapipe": BUILTIN_PROFILE,
    SYNTHETIC_REALISTIC: BUILTIN_PROFILE,
}


def model_source(model_path: str | Path) -> str:
    """The source name of keypoints from a user's ONNX model."""
    return f"model:{Path(model_path).name}"


def imported_source(format_name: str) -> str:
    """The source name of keypoints imported in ``format_name``."""
    return f"imported:{format_name}"


def record_detectors(session_root: str | os.PathLike[str], detectors: Mapping[str, str]) -> None:
    """Record camera -> source in ``session.json``'s ``detectors``, changing nothing else of the
    file (read again here)."""
    from pipeline.data.session import load_session, save_session

    saved = load_session(session_root)
    saved.detectors.update(detectors)
    save_session(saved)


def profile_path(session: Session) -> Path | None:
    """The detector profile every camera's keypoints share, or ``None`` (a camera not told, a
    detector without a profile, or cameras of different detectors)."""
    paths = {_PROFILES.get(session.detectors.get(camera, "")) for camera in session.cameras}
    return paths.pop() if len(paths) == 1 else None


def session_profile(session: Session) -> DetectorProfile | None:
    """:func:`profile_path`'s profile, read and checked (``InputError`` naming a bad file)."""
    path = profile_path(session)
    return None if path is None else read_profile(path)


def detectors_line(session: Session) -> str:
    """One line saying what made the keypoints, camera by camera where they differ."""
    sources = {camera: session.detectors.get(camera, "not told") for camera in session.cameras}
    if len(set(sources.values())) == 1:
        return f"keypoints of every camera: {next(iter(sources.values()))}"
    return "keypoints: " + ", ".join(f"{camera} {source}" for camera, source in sources.items())
