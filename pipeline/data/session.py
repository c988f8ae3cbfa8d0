"""A capture session folder and its ``session.json`` (the contract's format, version 1).

A session names its files relative to its folder, fixes the camera order that every per-camera
array follows, and holds the sync offsets that map each video and the MIDI onto the common
timeline. Keys this module does not know are kept untouched on save, so that other tools (and newer
versions of this one) can add their own.

Timeline, as the contract fixes it: common frame ``f`` is frame ``f + camera_offsets[c]`` of camera
``c``'s video; a MIDI event at ``tau`` seconds into the file happens at common time
``tau + midi_offset_s``; common time ``t = f / fps``.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core import json_limits
from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.rigid import rigid_problem
from pipeline.data.calibration import MAX_CAMERAS, MAX_TRANSLATION, METRES_PER_UNIT
from pipeline.data.layout import GROUND_TRUTH_DIR, RESULTS_DIR, SESSION_FILE

FORMAT = "furelise-session"
VERSION = 1
FILENAME = SESSION_FILE

# What a session may hold (docs/reliability.md): values outside are refused when it is read.
#: Frames per second (inclusive): a film's 1 fps up to a high-speed camera's.
FPS_RANGE = (1.0, 1000.0)
#: A camera's offset (frames): about four and a half hours at 59.94 fps either way.
OFFSET_FRAMES_RANGE = (-1e6, 1e6)
#: The MIDI offset (s): a day either way.
MIDI_OFFSET_S_RANGE = (-86_400.0, 86_400.0)

_KNOWN_KEYS = (
    "format",
    "version",
    "fps",
    "cameras",
    "videos",
    "midi",
    "calibration",
    "keypoints2d",
    "sync",
    "units",
    "piano_pose",
    "piano_registration",
    "detectors",
)

#: How the session's ``piano_pose`` was found: by the register stage from the capture, or set by
#: a person (clicked, loaded); the register stage keeps a manual pose.
REGISTRATION_SOURCES = ("auto", "manual")


@dataclass
class SyncOffsets:
    """Where each camera and the MIDI sit on the common timeline.

    Attributes
    ----------
    camera_offsets
        Video frame of each camera at common frame 0 (frames, may be fractional); the reference
        camera (``cameras[0]``) is 0. Every camera of the session has an entry.
    midi_offset_s
        Common time (s) of the MIDI file's time 0.
    """

    camera_offsets: dict[str, float]
    midi_offset_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def video_frame(self, camera: str, common_frame: float) -> float:
        """Frame of ``camera``'s video shown at ``common_frame`` (may be fractional)."""
        return common_frame + self.camera_offsets[camera]

    def midi_to_common_s(self, midi_time_s: float) -> float:
        """Common time (s) of an event ``midi_time_s`` seconds into the MIDI file."""
        return midi_time_s + self.midi_offset_s


@dataclass(frozen=True)
class PianoFrame:
    """The session's ``units``, ``piano_pose`` and ``piano_registration`` together: what the
    register stage finds and a person may set (one undoable edit in the application)."""

    units: str | None = None
    piano_pose: tuple[tuple[float, ...], ...] | None = None
    piano_registration: str | None = None


@dataclass
class Session:
    """A loaded ``session.json`` and the folder it lives in.

    Paths (``videos``, ``midi``, ...) are kept as written, relative to ``root``; use
    :meth:`resolve` or the ``*_path`` properties to get files.
    """

    root: Path
    fps: float
    cameras: list[str]
    midi: str
    calibration: str
    sync: SyncOffsets
    videos: dict[str, str] = field(default_factory=dict)
    keypoints2d: str | None = None
    units: str | None = None
    #: ``(4, 4)`` rows, world (metres) to piano; ``None``: the identity. Tuples keep the
    #: session comparable and hashable field by field.
    piano_pose: tuple[tuple[float, ...], ...] | None = None
    piano_registration: str | None = None
    #: Camera -> what made its 2D keypoints (:mod:`pipeline.data.detector_sources`); a camera
    #: not named: not told.
    detectors: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def piano_frame(self) -> PianoFrame:
        return PianoFrame(self.units, self.piano_pose, self.piano_registration)

    def set_piano_frame(self, frame: PianoFrame) -> None:
        self.units = frame.units
        self.piano_pose = frame.piano_pose
        self.piano_registration = frame.piano_registration

    @property
    def metres_per_unit(self) -> float:
        """Metres per unit of the calibration's translations (``units`` absent: metres)."""
        return METRES_PER_UNIT[self.units or "m"]

    @property
    def world_to_piano(self) -> np.ndarray:
        """``(4, 4)`` from the calibration's world (in metres) to the piano frame."""
        return np.eye(4) if self.piano_pose is None else np.array(self.piano_pose)

    @property
    def json_path(self) -> Path:
        return self.root / FILENAME

    @property
    def name(self) -> str:
        """The session's display name: its ``name`` key, else the folder's name."""
        name = self.extra.get("name")
        return name if isinstance(name, str) and name.strip() else self.root.name

    @property
    def notes(self) -> str:
        """Free text kept under the ``notes`` key ('' when absent)."""
        notes = self.extra.get("notes")
        return notes if isinstance(notes, str) else ""

    def resolve(self, relative: str) -> Path:
        """A file named in the session, as a path."""
        return self.root / relative

    @property
    def midi_path(self) -> Path:
        return self.resolve(self.midi)

    @property
    def calibration_path(self) -> Path:
        return self.resolve(self.calibration)

    @property
    def keypoints2d_path(self) -> Path | None:
        return None if self.keypoints2d is None else self.resolve(self.keypoints2d)

    def video_path(self, camera: str) -> Path | None:
        """The video of ``camera``, or ``None`` when the session has none for it."""
        relative = self.videos.get(camera)
        return None if relative is None else self.resolve(relative)

    @property
    def results_dir(self) -> Path:
        return self.root / RESULTS_DIR

    @property
    def ground_truth_dir(self) -> Path:
        return self.root / GROUND_TRUTH_DIR

    def missing_files(self) -> list[str]:
        """One line per file the session names that does not exist (empty when all are there)."""
        named = [("midi", self.midi), ("calibration", self.calibration)]
        if self.keypoints2d is not None:
            named.append(("keypoints2d", self.keypoints2d))
        named += [(f"videos.{camera}", path) for camera, path in self.videos.items()]
        return [
            f"{self.resolve(path)}: does not exist (named by '{key}' in {self.json_path})"
            for key, path in named
            if not self.resolve(path).is_file()
        ]

    def to_json_dict(self) -> dict[str, Any]:
        """The ``session.json`` content, unknown keys included."""
        data: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "fps": self.fps,
            "cameras": list(self.cameras),
            "videos": dict(self.videos),
            "midi": self.midi,
            "calibration": self.calibration,
        }
        if self.keypoints2d is not None:
            data["keypoints2d"] = self.keypoints2d
        if self.units is not None:
            data["units"] = self.units
        if self.piano_pose is not None:
            data["piano_pose"] = [list(row) for row in self.piano_pose]
        if self.piano_registration is not None:
            data["piano_registration"] = self.piano_registration
        if self.detectors:
            data["detectors"] = {c: self.detectors[c] for c in self.cameras if c in self.detectors}
        sync = dict(copy.deepcopy(self.sync.extra))
        sync["camera_offsets"] = {c: float(self.sync.camera_offsets[c]) for c in self.cameras}
        sync["midi_offset_s"] = float(self.sync.midi_offset_s)
        data["sync"] = sync
        data.update(copy.deepcopy(self.extra))
        return data


def load_session(path: str | os.PathLike[str]) -> Session:
    """Read a session from its folder or its ``session.json``.

    Raises
    ------
    InputError
        Naming ``session.json``, the key and the problem, when the file is missing, is not JSON,
        is of another format or of a newer version, or a key has the wrong type or value.
    """
    json_path = Path(path)
    if json_path.is_dir():
        json_path = json_path / FILENAME
    data = _read_json(json_path)
    return session_from_dict(data, json_path.parent, source=json_path)


def save_session(session: Session, path: str | os.PathLike[str] | None = None) -> Path:
    """Write ``session.json`` atomically into ``path`` (a folder) or ``session.root``.

    Returns the file written. The file is replaced in one rename, so a reader never sees a
    partial file and a failed write leaves the previous one intact.
    """
    folder = session.root if path is None else Path(path)
    target = folder / FILENAME
    text = json.dumps(session.to_json_dict(), indent=2, ensure_ascii=False, allow_nan=False)
    atomic_write_text(target, text + "\n")
    return target


def session_from_dict(data: Any, root: Path, *, source: Path | None = None) -> Session:
    """Validate a parsed ``session.json`` and build a :class:`Session` rooted at ``root``."""
    source = source if source is not None else root / FILENAME
    check = _Checker(source)
    if not isinstance(data, dict):
        raise InputError(source, "must hold a JSON object")
    _check_format(data, check)
    fps = check.number_in(data, "fps", FPS_RANGE)
    cameras = _check_cameras(data, check)
    videos = _check_videos(data, cameras, check)
    midi = check.relative_path(data, "midi")
    calibration = check.relative_path(data, "calibration")
    keypoints2d = check.inside_path(data, "keypoints2d") if "keypoints2d" in data else None
    sync = _check_sync(data.get("sync", {}), cameras, check)
    units = check.choice(data, "units", tuple(METRES_PER_UNIT)) if "units" in data else None
    piano_pose = _check_piano_pose(data, check) if "piano_pose" in data else None
    registration = (
        check.choice(data, "piano_registration", REGISTRATION_SOURCES)
        if "piano_registration" in data
        else None
    )
    detectors = _check_detectors(data.get("detectors", {}), cameras, check)
    extra = {k: copy.deepcopy(v) for k, v in data.items() if k not in _KNOWN_KEYS}
    return Session(
        root=Path(root),
        fps=fps,
        cameras=cameras,
        videos=videos,
        midi=midi,
        calibration=calibration,
        keypoints2d=keypoints2d,
        sync=sync,
        units=units,
        piano_pose=piano_pose,
        piano_registration=registration,
        detectors=detectors,
        extra=extra,
    )


def _read_json(json_path: Path) -> Any:
    try:
        text = json_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(json_path, "no such session file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(json_path, f"cannot be read ({error})") from None
    return json_limits.loads(text, json_path)


def _check_format(data: dict[str, Any], check: _Checker) -> None:
    if data.get("format") != FORMAT:
        check.fail("format", f'must be "{FORMAT}" (got {_show(data.get("format"))})')
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        check.fail("version", f"must be a positive whole number (got {_show(version)})")
    if version > VERSION:
        check.fail(
            "version",
            f"the session is version {version}, newer than this program reads (up to {VERSION});"
            " update FürElise Studio",
        )


def _check_cameras(data: dict[str, Any], check: _Checker) -> list[str]:
    cameras = data.get("cameras")
    if not isinstance(cameras, list) or not cameras:
        check.fail("cameras", "must be a non-empty list of camera names")
    for name in cameras:
        if not isinstance(name, str) or not name.strip():
            check.fail(
                "cameras", f"every camera name must be a non-empty string (got {_show(name)})"
            )
    if len(cameras) > MAX_CAMERAS:
        check.fail("cameras", f"lists {len(cameras):,} cameras (at most {MAX_CAMERAS})")
    seen: set[str] = set()
    duplicates = sorted({name for name in cameras if name in seen or seen.add(name)})
    if duplicates:
        check.fail("cameras", f"names must be unique ({', '.join(duplicates)} repeated)")
    return list(cameras)


def _check_videos(data: dict[str, Any], cameras: list[str], check: _Checker) -> dict[str, str]:
    videos = data.get("videos", {})
    if not isinstance(videos, dict):
        check.fail("videos", "must be an object mapping camera names to video files")
    for camera in videos:
        if camera not in cameras:
            check.fail(
                f"videos.{camera}", f"names a camera that is not in 'cameras' ({_list(cameras)})"
            )
        check.relative_path(videos, camera, key_name=f"videos.{camera}")
    return dict(videos)


def _check_detectors(detectors: Any, cameras: list[str], check: _Checker) -> dict[str, str]:
    if not isinstance(detectors, dict):
        check.fail("detectors", "must be an object of camera name -> detector")
    for camera, source in detectors.items():
        if camera not in cameras:
            check.fail("detectors", f"names {camera!r}, which is not one of 'cameras'")
        if not isinstance(source, str) or not source or len(source) > 200:
            check.fail(f"detectors.{camera}", "must be a short non-empty string")
    return dict(detectors)


def _check_sync(sync: Any, cameras: list[str], check: _Checker) -> SyncOffsets:
    if not isinstance(sync, dict):
        check.fail("sync", "must be an object with 'camera_offsets' and 'midi_offset_s'")
    offsets = sync.get("camera_offsets", {})
    if not isinstance(offsets, dict):
        check.fail("sync.camera_offsets", "must be an object mapping camera names to frames")
    camera_offsets = {camera: 0.0 for camera in cameras}
    for camera in offsets:
        key = f"sync.camera_offsets.{camera}"
        if camera not in cameras:
            check.fail(key, f"names a camera that is not in 'cameras' ({_list(cameras)})")
        camera_offsets[camera] = check.number_in(offsets, camera, OFFSET_FRAMES_RANGE, key)
    if camera_offsets[cameras[0]] != 0.0:
        check.fail(
            f"sync.camera_offsets.{cameras[0]}",
            f"the reference camera's offset must be 0 (got {camera_offsets[cameras[0]]:g})",
        )
    midi_offset_s = (
        check.number_in(sync, "midi_offset_s", MIDI_OFFSET_S_RANGE, "sync.midi_offset_s")
        if "midi_offset_s" in sync
        else 0.0
    )
    extra = {
        k: copy.deepcopy(v) for k, v in sync.items() if k not in ("camera_offsets", "midi_offset_s")
    }
    return SyncOffsets(camera_offsets=camera_offsets, midi_offset_s=midi_offset_s, extra=extra)


def pose_rows(matrix: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """A ``(4, 4)`` array as the session's ``piano_pose`` rows."""
    return tuple(tuple(float(v) for v in row) for row in np.asarray(matrix, dtype=np.float64))


def _check_piano_pose(data: dict[str, Any], check: _Checker) -> tuple[tuple[float, ...], ...]:
    value = data["piano_pose"]
    nested = isinstance(value, list) and all(isinstance(row, list) for row in value)
    problem = rigid_problem(value) if nested else "must be a 4x4 matrix (a list of 4 rows)"
    if problem is None and np.abs(np.asarray(value, dtype=float)[:3, 3]).max() > MAX_TRANSLATION:
        problem = f"has a translation beyond {MAX_TRANSLATION:g} m"
    if problem is not None:
        check.fail("piano_pose", f"{problem} (world to piano, metres)")
    return pose_rows(np.asarray(value, dtype=np.float64))


class _Checker:
    """Raises :class:`InputError` naming the file and key; keeps the checks above short."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def fail(self, key: str, problem: str) -> None:
        raise InputError(self.source, f"'{key}' {problem}")

    def finite_number(self, table: dict[str, Any], key: str, key_name: str | None = None) -> float:
        value = table.get(key)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            self.fail(key_name or key, f"must be a finite number (got {_show(value)})")
        return float(value)

    def number_in(
        self,
        table: dict[str, Any],
        key: str,
        bounds: tuple[float, float],
        key_name: str | None = None,
    ) -> float:
        """A finite number within ``bounds`` (inclusive; a lower bound of 0 is exclusive)."""
        value = self.finite_number(table, key, key_name)
        low, high = bounds
        if not (low < value <= high if low == 0 else low <= value <= high):
            self.fail(key_name or key, f"must lie in {_bounds(bounds)} (got {value:g})")
        return value

    def choice(self, table: dict[str, Any], key: str, choices: tuple[str, ...]) -> str:
        value = table.get(key)
        if value not in choices:
            self.fail(key, f"must be one of {', '.join(choices)} (got {_show(value)})")
        return value

    def positive_number(self, table: dict[str, Any], key: str) -> float:
        value = self.finite_number(table, key)
        if value <= 0:
            self.fail(key, f"must be positive (got {value:g})")
        return value

    def inside_path(self, table: dict[str, Any], key: str) -> str:
        """A relative path that stays inside the session folder: for files the pipeline writes
        (a ``..`` would let it write elsewhere)."""
        value = self.relative_path(table, key)
        if os.path.normpath(value).split(os.sep)[0] == os.pardir:
            self.fail(
                key, f"must lie inside the session folder, since it is written there (got {value})"
            )
        return value

    def relative_path(self, table: dict[str, Any], key: str, key_name: str | None = None) -> str:
        key_name = key_name or key
        value = table.get(key)
        if not isinstance(value, str) or not value.strip():
            self.fail(
                key_name, f"must be a file name relative to the session folder (got {_show(value)})"
            )
        if os.path.isabs(value):
            self.fail(
                key_name, f"must be relative to the session folder (got the absolute path {value})"
            )
        return value


def _bounds(bounds: tuple[float, float]) -> str:
    low, high = bounds
    return f"({low:g}, {high:g}]" if low == 0 else f"[{low:g}, {high:g}]"


def _show(value: Any) -> str:
    text = "nothing" if value is None else json.dumps(value, ensure_ascii=False, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def _list(names: list[str]) -> str:
    return ", ".join(names)
