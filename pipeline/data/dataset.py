"""The FürElise dataset layout: reading it (published data or ours) and writing it (corpus mode).

Layout (the contract's)::

    <root>/metadata.json          list of {"name", "composer", "piece_id", "subject_id", ...}
    <root>/<piece id>/motion.pkl  {"left": H, "right": H, ...extra keys}
    <root>/<piece id>/midi.mid

The piece id is three digits (``"001"``). Each hand ``H`` is a dict with ``joints`` (N, 21, 3) in
the contract's MediaPipe order and ``mano_params``, a dict with ``global_translation`` (N, 3),
``global_rotation`` (N, 3, 3), ``pose`` (N, 45; axis-angle of MANO's 15 joints in MANO's order),
``shape`` (10,) and optionally ``verts`` (N, V, 3). Frames are at :data:`FPS` and frame 0 is time 0
of ``midi.mid``. Metres and radians.

``motion.pkl`` is read with :func:`pipeline.core.safe_pickle.safe_load` (plain data and numpy arrays
only), and every key and shape is checked: a bad file gives one :class:`InputError` naming the file,
the key and the problem. Arrays come back as float32. Keys beyond the contract's are kept (top-level
ones in :attr:`DatasetPiece.extra`); the corpus mode writes its own under ``"furelise_studio"``.

World frame: the published data's is not documented. :func:`read_piece` maps the motion with a rigid
transform ``to_piano`` (4x4, identity by default) and says which in :attr:`DatasetPiece.frame_note`.
Files that this project wrote say they are in the piano frame (``extra["furelise_studio"]
["world_frame"] == "piano"``).
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from pipeline.core.atomic import atomic_path, atomic_write_text, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.hand_model import HandModel
from pipeline.core.midi import Notes, Pedal, read_midi, write_midi
from pipeline.core.safe_pickle import safe_load, safe_loads

__all__ = [
    "FPS",
    "HANDS",
    "METADATA_FILE",
    "MIDI_FILE",
    "MOTION_FILE",
    "STUDIO_KEY",
    "DatasetPiece",
    "ManoParams",
    "PieceInfo",
    "piece_folder_name",
    "read_dataset",
    "read_metadata",
    "read_piece",
    "write_metadata",
    "write_piece",
]

FPS = 59.94
"""Frame rate of the dataset's motion (frames per second)."""

HANDS = ("left", "right")
"""The motion's hand keys; index 0 left, 1 right (the contract's hand order)."""

METADATA_FILE = "metadata.json"
MOTION_FILE = "motion.pkl"
MIDI_FILE = "midi.mid"

STUDIO_KEY = "furelise_studio"
"""Top-level key of ``motion.pkl`` under which this project stores what the contract lacks."""

_METADATA_KEYS = ("name", "composer", "piece_id", "subject_id")
_ROTATION_TOLERANCE = 1e-3
_PICKLE_PROTOCOL = 4  # readable by every Python 3 and numpy 1 or 2


# ----------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True, eq=False)
class ManoParams:
    """One hand's MANO-style parameters over N frames (float32).

    Attributes
    ----------
    global_translation
        (N, 3) metres: MANO's ``transl``, added after the global rotation about the shaped rest
        wrist ``J0(shape)`` (the wrist lands at ``J0 + transl``; ``J0`` is the origin for the
        built-in template, about 10 cm away for the official MANO model).
    global_rotation
        (N, 3, 3) the wrist's orientation (model frame to world).
    pose
        (N, 45) axis-angle of MANO joints 1-15 (index, middle, pinky, ring, thumb; three each),
        each relative to its parent.
    shape
        (10,) shape coefficients (betas).
    verts
        (N, V, 3) metres, the skinned mesh, or ``None``.
    """

    global_translation: NDArray[np.float32]
    global_rotation: NDArray[np.float32]
    pose: NDArray[np.float32]
    shape: NDArray[np.float32]
    verts: NDArray[np.float32] | None = None

    @property
    def frames(self) -> int:
        return int(self.pose.shape[0])

    def as_dict(self, *, with_verts: bool = False) -> dict[str, NDArray[np.float32]]:
        """The ``mano_params`` dict of ``motion.pkl`` (``verts`` only with ``with_verts``)."""
        data = {
            "global_translation": np.asarray(self.global_translation, dtype=np.float32),
            "global_rotation": np.asarray(self.global_rotation, dtype=np.float32),
            "pose": np.asarray(self.pose, dtype=np.float32),
            "shape": np.asarray(self.shape, dtype=np.float32),
        }
        if with_verts:
            if self.verts is None:
                raise ValueError("with_verts needs ManoParams.verts")
            data["verts"] = np.asarray(self.verts, dtype=np.float32)
        return data


@dataclass(frozen=True)
class PieceInfo:
    """One entry of ``metadata.json``.

    Attributes
    ----------
    name, composer
        The piece.
    piece_id
        Three digits, the piece's folder name.
    subject_id
        Who played it (an int or a string, as the file has it).
    extra
        Any other keys of the entry, kept as they are.
    """

    name: str
    composer: str
    piece_id: str
    subject_id: int | str
    extra: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        """The entry as written to ``metadata.json``."""
        return {
            "name": self.name,
            "composer": self.composer,
            "piece_id": self.piece_id,
            "subject_id": self.subject_id,
            **self.extra,
        }


@dataclass(frozen=True, eq=False)
class DatasetPiece:
    """One piece of the dataset, its motion in the piano frame (as far as ``to_piano`` is right).

    Attributes
    ----------
    folder
        The piece's folder.
    piece_id
        Its three-digit id (the folder's name).
    joints
        (N, 2, 21, 3) float32 metres, left then right, MediaPipe order.
    mano
        ``(left, right)`` MANO parameters, mapped by ``to_piano`` like the joints.
    notes
        Every note of ``midi.mid`` (seconds; frame ``i`` is at ``i / fps``).
    sustain
        Sustain pedal presses of ``midi.mid``.
    fps
        Frames per second (:data:`FPS`).
    metadata
        The piece's ``metadata.json`` entry, or ``None`` when read without one.
    extra
        Top-level keys of ``motion.pkl`` other than ``left`` and ``right``, as stored.
    frame_note
        One line saying which world frame the motion was put in and how.
    warnings
        One line each about odd content (from the MIDI reader, motion and MIDI lengths).
    """

    folder: Path
    piece_id: str
    joints: NDArray[np.float32]
    mano: tuple[ManoParams, ManoParams]
    notes: Notes
    sustain: tuple[Pedal, ...]
    fps: float
    metadata: PieceInfo | None
    extra: dict[str, Any]
    frame_note: str
    warnings: tuple[str, ...]

    @property
    def frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def duration_s(self) -> float:
        """Seconds of motion."""
        return self.frames / self.fps

    @property
    def times_s(self) -> NDArray[np.float64]:
        """(N,) time of each frame on the MIDI clock, seconds."""
        return np.arange(self.frames) / self.fps


def piece_folder_name(piece_id: int | str) -> str:
    """The folder name of a piece id: ``7``, ``"7"`` and ``"007"`` all give ``"007"``."""
    text = str(piece_id).strip()
    if isinstance(piece_id, bool) or not re.fullmatch(r"\d{1,3}", text):
        raise ValueError(f"a piece id is a number 0..999, got {piece_id!r}")
    return text.zfill(3)


# ----------------------------------------------------------------------------------------------
# Reading


def read_metadata(root: str | os.PathLike[str]) -> list[PieceInfo]:
    """The entries of ``<root>/metadata.json``, in the file's order.

    Raises
    ------
    InputError
        The file is missing or not JSON, is not a list of objects, an entry lacks one of
        ``name``, ``composer``, ``piece_id``, ``subject_id``, has a piece id that is not 1-3
        digits, or two entries share a piece id.
    """
    path = Path(root) / METADATA_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "no such file (a FürElise dataset folder holds one)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"not readable JSON ({error})") from None
    if not isinstance(data, list):
        raise InputError(path, f"must hold a list of pieces, not a {type(data).__name__}")
    entries = [_metadata_entry(path, i, entry) for i, entry in enumerate(data)]
    seen: dict[str, int] = {}
    for i, entry in enumerate(entries):
        if entry.piece_id in seen:
            raise InputError(
                path, f"entries {seen[entry.piece_id]} and {i} share piece_id {entry.piece_id}"
            )
        seen[entry.piece_id] = i
    return entries


def _metadata_entry(path: Path, index: int, entry: Any) -> PieceInfo:
    if not isinstance(entry, dict):
        raise InputError(path, f"entry {index} is a {type(entry).__name__}, not an object")
    missing = [key for key in _METADATA_KEYS if key not in entry]
    if missing:
        raise InputError(path, f"entry {index} lacks {', '.join(repr(k) for k in missing)}")
    try:
        piece_id = piece_folder_name(entry["piece_id"])
    except ValueError as error:
        raise InputError(path, f"entry {index}: {error}") from None
    subject = entry["subject_id"]
    if isinstance(subject, bool) or not isinstance(subject, int | str):
        raise InputError(path, f"entry {index}: subject_id must be a number or a string")
    extra = {k: v for k, v in entry.items() if k not in _METADATA_KEYS}
    return PieceInfo(
        name=str(entry["name"]),
        composer=str(entry["composer"]),
        piece_id=piece_id,
        subject_id=subject,
        extra=extra,
    )


def read_dataset(
    root: str | os.PathLike[str],
    *,
    to_piano: ArrayLike | None = None,
    hand_models: tuple[HandModel, HandModel] | None = None,
) -> Iterator[DatasetPiece]:
    """The pieces of a dataset folder, one at a time, in ``metadata.json``'s order.

    ``metadata.json`` is read and every listed folder checked for before this returns; each
    piece is read (and checked) when the iteration reaches it. ``to_piano`` and ``hand_models``
    are those of :func:`read_piece`.

    Raises
    ------
    InputError
        ``metadata.json`` is bad or a listed piece has no folder (now); a piece's files are bad
        (when the iteration reaches it).
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "no such folder")
    entries = read_metadata(root)
    for entry in entries:
        folder = root / entry.piece_id
        if not folder.is_dir():
            raise InputError(folder, f"listed in {METADATA_FILE} but there is no such folder")
    return _pieces(root, entries, to_piano, hand_models)


def _pieces(root: Path, entries, to_piano, hand_models) -> Iterator[DatasetPiece]:
    for entry in entries:
        yield read_piece(
            root / entry.piece_id, to_piano=to_piano, hand_models=hand_models, metadata=entry
        )


def read_piece(
    folder: str | os.PathLike[str],
    *,
    to_piano: ArrayLike | None = None,
    hand_models: tuple[HandModel, HandModel] | None = None,
    metadata: PieceInfo | None = None,
) -> DatasetPiece:
    """Read one piece folder (``motion.pkl`` and ``midi.mid``).

    Parameters
    ----------
    folder
        ``<root>/<piece id>``.
    to_piano
        (4, 4) rigid transform (rotation and translation, metres) from the file's world frame to
        the piano frame; ``None`` is the identity. The published data's frame is undocumented,
        so the identity is a guess for it; files written by this project are in the piano frame.
    hand_models
        The ``(left, right)`` models the MANO parameters belong to, used only to move
        ``global_translation`` with ``to_piano`` (it depends on the model's rest wrist
        ``J0(shape)``). ``None``: the built-in template, whose rest wrist is the origin.
    metadata
        The piece's ``metadata.json`` entry, to attach to the result.

    Returns
    -------
    DatasetPiece

    Raises
    ------
    InputError
        Naming the file and the problem: a file is missing, the pickle asks for anything but
        plain data and arrays, a key is missing, an array has the wrong shape or holds NaN or
        infinity, a rotation is not a rotation, the hands' (or a hand's joints' and parameters')
        frame counts disagree, or ``midi.mid`` is not a MIDI file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "no such folder")
    transform = _rigid_transform(to_piano)
    motion_path = folder / MOTION_FILE
    data = safe_load(motion_path)
    joints, mano = _check_motion(data, motion_path)
    extra = {k: v for k, v in data.items() if k not in HANDS}
    performance = read_midi(folder / MIDI_FILE)
    joints, mano = _to_piano_frame(joints, mano, transform, hand_models)
    warnings = list(performance.warnings)
    motion_end = len(joints) / FPS
    if len(performance.notes) and performance.notes.end_s > motion_end + 0.5:
        warnings.append(
            f"{folder / MIDI_FILE}: notes run to {performance.notes.end_s:.2f} s but the motion "
            f"ends at {motion_end:.2f} s"
        )
    return DatasetPiece(
        folder=folder,
        piece_id=folder.name,
        joints=joints,
        mano=mano,
        notes=performance.notes,
        sustain=performance.sustain,
        fps=FPS,
        metadata=metadata,
        extra=extra,
        frame_note=_frame_note(transform, extra),
        warnings=tuple(warnings),
    )


def _frame_note(transform: NDArray[np.float64], extra: Mapping[str, Any]) -> str:
    identity = bool(np.array_equal(transform, np.eye(4)))
    studio = extra.get(STUDIO_KEY)
    ours = isinstance(studio, dict) and studio.get("world_frame") == "piano"
    if ours and identity:
        return "motion in the piano frame (written by FürElise Studio)"
    if ours:
        return "motion written in the piano frame by FürElise Studio, then moved by to_piano"
    if identity:
        return (
            "world frame of the data is undocumented: taken as the piano frame as it is "
            "(identity transform; pass to_piano to change it)"
        )
    return "world frame of the data is undocumented: mapped to the piano frame by to_piano"


def _rigid_transform(to_piano: ArrayLike | None) -> NDArray[np.float64]:
    if to_piano is None:
        return np.eye(4)
    transform = np.asarray(to_piano, dtype=np.float64)
    if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
        raise InputError(None, f"to_piano must be a finite 4x4 matrix, got shape {transform.shape}")
    rotation = transform[:3, :3]
    orthonormal = np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
    if not (orthonormal and np.linalg.det(rotation) > 0):
        raise InputError(None, "to_piano must be rigid: its 3x3 block is not a rotation")
    if not np.allclose(transform[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(None, "to_piano's last row must be 0 0 0 1")
    return transform


def _to_piano_frame(
    joints: NDArray[np.float32],
    mano: tuple[ManoParams, ManoParams],
    transform: NDArray[np.float64],
    hand_models: tuple[HandModel, HandModel] | None,
) -> tuple[NDArray[np.float32], tuple[ManoParams, ManoParams]]:
    """Apply ``x -> R x + t`` to every point, and the same motion to the MANO parameters."""
    if np.array_equal(transform, np.eye(4)):
        return joints, mano
    rotation, shift = transform[:3, :3], transform[:3, 3]

    def move(points: NDArray) -> NDArray[np.float32]:
        return (points.astype(np.float64) @ rotation.T + shift).astype(np.float32)

    moved = []
    for h, params in enumerate(mano):
        rest_wrist = _rest_wrist(hand_models, h, params.shape)
        # The wrist sits at J0 + transl; moving it moves transl by R (J0 + transl) + t - J0.
        transl = (params.global_translation.astype(np.float64) + rest_wrist) @ rotation.T
        transl = transl + shift - rest_wrist
        moved.append(
            ManoParams(
                global_translation=transl.astype(np.float32),
                global_rotation=(rotation @ params.global_rotation.astype(np.float64)).astype(
                    np.float32
                ),
                pose=params.pose,
                shape=params.shape,
                verts=None if params.verts is None else move(params.verts),
            )
        )
    return move(joints), (moved[0], moved[1])


def _rest_wrist(hand_models, hand: int, shape: NDArray) -> NDArray[np.float64]:
    if hand_models is None:
        return np.zeros(3)
    model = hand_models[hand]
    with torch.no_grad():
        wrist = model.rest_joints(torch.as_tensor(shape, dtype=model.dtype))[0]
    return wrist.cpu().numpy().astype(np.float64)


# ----------------------------------------------------------------------------------------------
# Checking the motion dict (shared by the reader and the writer)


def _check_motion(
    data: Any, path: Path
) -> tuple[NDArray[np.float32], tuple[ManoParams, ManoParams]]:
    """(N, 2, 21, 3) joints and both hands' parameters, or an InputError naming the problem."""
    if not isinstance(data, dict):
        raise InputError(path, f"must hold a dict with 'left' and 'right', not {_kind(data)}")
    hands = [_check_hand(_child(data, side, path, ""), side, path) for side in HANDS]
    (left_joints, left), (right_joints, right) = hands
    if len(left_joints) != len(right_joints):
        raise InputError(
            path,
            f"the hands' frame counts disagree: left has {len(left_joints)} frames, "
            f"right {len(right_joints)}",
        )
    if len(left_joints) == 0:
        raise InputError(path, "the motion has no frames")
    return np.stack([left_joints, right_joints], axis=1), (left, right)


def _check_hand(hand: Any, side: str, path: Path) -> tuple[NDArray[np.float32], ManoParams]:
    if not isinstance(hand, dict):
        raise InputError(path, f"{side}: must be a dict, not {_kind(hand)}")
    joints = _array(hand, "joints", (None, 21, 3), path, side)
    frames = len(joints)
    mano = _child(hand, "mano_params", path, side)
    where = f"{side}.mano_params"
    if not isinstance(mano, dict):
        raise InputError(path, f"{where}: must be a dict, not {_kind(mano)}")
    params = ManoParams(
        global_translation=_array(mano, "global_translation", (frames, 3), path, where),
        global_rotation=_array(mano, "global_rotation", (frames, 3, 3), path, where),
        pose=_array(mano, "pose", (frames, 45), path, where),
        shape=_array(mano, "shape", (10,), path, where),
        verts=(_array(mano, "verts", (frames, None, 3), path, where) if "verts" in mano else None),
    )
    _check_rotations(params.global_rotation, path, f"{where}.global_rotation")
    return joints, params


def _child(parent: dict, key: str, path: Path, where: str) -> Any:
    if key not in parent:
        name = f"{where}.{key}" if where else key
        raise InputError(path, f"missing key {name!r}")
    return parent[key]


def _array(
    parent: dict, key: str, shape: tuple[int | None, ...], path: Path, where: str
) -> NDArray[np.float32]:
    """``parent[key]`` as a float32 array of ``shape`` (``None``: any length), all finite.

    A dimension of the frame count that disagrees with the joints' is reported as such.
    """
    name = f"{where}.{key}"
    value = _child(parent, key, path, where)
    try:
        array = np.asarray(value)
    except ValueError:
        array = np.asarray(value, dtype=object)  # ragged lists
    if array.dtype.kind not in "fiub":
        raise InputError(path, f"{name}: not a numeric array ({_kind(value)})")
    dims = ["N" if n is None else str(n) for n in shape]
    expected = f"({', '.join(dims)}{',' * (len(dims) == 1)})"
    if array.ndim != len(shape) or not _dims_fit(shape[1:], array.shape[1:]):
        raise InputError(path, f"{name}: shape {array.shape}, expected {expected}")
    if shape[0] is not None and array.shape[0] != shape[0]:
        if len(shape) == 1:
            raise InputError(path, f"{name}: shape {array.shape}, expected {expected}")
        raise InputError(
            path,
            f"{name}: {array.shape[0]} frames but the hand's joints have {shape[0]} "
            "(the frame counts of joints and MANO parameters disagree)",
        )
    array = array.astype(np.float32)
    if not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        raise InputError(path, f"{name}: holds {bad} NaN or infinite value{'s' * (bad != 1)}")
    return array


def _dims_fit(expected: tuple[int | None, ...], actual: tuple[int, ...]) -> bool:
    return all(n is None or n == m for n, m in zip(expected, actual, strict=True))


def _check_rotations(rotations: NDArray[np.float32], path: Path, name: str) -> None:
    r = rotations.astype(np.float64)
    error = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = np.flatnonzero((error > _ROTATION_TOLERANCE) | (det < 0))
    if len(bad):
        raise InputError(
            path, f"{name}: frame {int(bad[0])} is not a rotation matrix ({len(bad)} frames)"
        )


def _kind(value: Any) -> str:
    return f"a {type(value).__name__}"


# ----------------------------------------------------------------------------------------------
# Writing


def write_piece(
    root: str | os.PathLike[str],
    piece_id: int | str,
    joints: ArrayLike,
    mano_params: Sequence[ManoParams],
    notes: Notes,
    *,
    sustain: Iterable[Pedal] = (),
    extra: Mapping[str, Any] | None = None,
    with_verts: bool = False,
) -> Path:
    """Write ``<root>/<piece id>/`` (``motion.pkl`` and ``midi.mid``) as one atomic step.

    The folder is built beside its final place and moved there at the end; a piece folder
    already there (holding only ``motion.pkl`` and ``midi.mid``) is replaced.

    Parameters
    ----------
    root
        The dataset folder; it must exist.
    piece_id
        0..999; the folder is its three digits.
    joints
        (N, 2, 21, 3) metres, left then right, MediaPipe order; frame ``i`` at ``i / FPS`` on
        the notes' clock.
    mano_params
        ``(left, right)``, N frames each.
    notes
        The MIDI to write (onsets >= 0 s, velocities 1..127).
    sustain
        Sustain pedal presses.
    extra
        More top-level keys of ``motion.pkl`` (not ``left`` or ``right``): plain data (dicts,
        lists, numbers, strings) and numpy arrays, which
        :func:`~pipeline.core.safe_pickle.safe_load`
        admits; checked before anything is written.
    with_verts
        Also store each hand's ``verts`` (``ManoParams.verts`` must be set).

    Returns
    -------
    Path
        The piece's folder.

    Raises
    ------
    ValueError
        The arrays do not have the layout's shapes, hold NaN, ``extra`` reuses a hand key or
        holds something the restricted unpickler refuses, or the notes cannot go in a MIDI file.
    InputError
        ``root`` is not a folder, or the target is a folder holding other files.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "no such folder (make the dataset folder first)")
    target = root / piece_folder_name(piece_id)
    _check_replaceable(target)
    data = _motion_dict(joints, mano_params, extra, with_verts)
    payload = pickle.dumps(data, protocol=_PICKLE_PROTOCOL)
    try:
        safe_loads(payload, where=str(target / MOTION_FILE))
    except InputError as error:
        raise ValueError(f"extra holds what the dataset reader refuses: {error.problem}") from None
    temporary = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=root))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o777 & ~umask)  # mkdtemp makes it private
    try:
        with atomic_path(temporary / MOTION_FILE) as tmp:
            tmp.write_bytes(payload)
        write_midi(temporary / MIDI_FILE, notes, sustain=list(sustain))
        replace_folder(temporary, target)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return target


def _motion_dict(joints, mano_params, extra, with_verts: bool) -> dict[str, Any]:
    joints = np.asarray(joints, dtype=np.float32)
    if joints.ndim != 4 or joints.shape[1:] != (2, 21, 3):
        raise ValueError(f"joints must have shape (N, 2, 21, 3), got {joints.shape}")
    if len(mano_params) != 2:
        raise ValueError("mano_params must be (left, right)")
    data: dict[str, Any] = {
        side: {
            "joints": np.ascontiguousarray(joints[:, h]),
            "mano_params": mano_params[h].as_dict(with_verts=with_verts),
        }
        for h, side in enumerate(HANDS)
    }
    for key, value in (extra or {}).items():
        if key in HANDS:
            raise ValueError(f"extra may not reuse the hand key {key!r}")
        data[str(key)] = value
    try:
        _check_motion(data, Path(MOTION_FILE))
    except InputError as error:
        raise ValueError(error.problem) from None
    return data


def _check_replaceable(target: Path) -> None:
    if not target.exists():
        return
    if not target.is_dir():
        raise InputError(target, "exists and is not a folder")
    others = [p.name for p in target.iterdir() if p.name not in (MOTION_FILE, MIDI_FILE)]
    if others:
        raise InputError(target, f"exists and holds other files ({', '.join(sorted(others))})")


def write_metadata(root: str | os.PathLike[str], entries: Iterable[PieceInfo]) -> Path:
    """Write ``<root>/metadata.json`` atomically (entries in the given order).

    Raises
    ------
    ValueError
        Two entries share a piece id, or an entry's extra keys are not JSON.
    """
    entries = list(entries)
    ids = [entry.piece_id for entry in entries]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ValueError(f"piece ids must be unique, repeated: {', '.join(duplicates)}")
    path = Path(root) / METADATA_FILE
    text = json.dumps([_finite_json(e.as_json()) for e in entries], indent=2, ensure_ascii=False)
    atomic_write_text(path, text + "\n")
    return path


def _finite_json(value: Any) -> Any:
    """``value`` with non-finite floats as ``None`` (JSON has no NaN) and numpy scalars plain."""
    if isinstance(value, dict):
        return {str(k): _finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
