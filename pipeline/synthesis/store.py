"""The motion store: a dataset's rolls and motion as memory-mapped arrays, built once, reused.

Retrieval and the diffusion prior read every frame of a dataset many times; unpickling its
``motion.pkl`` files each time would cost more than the work. :func:`build_store` reads a folder in
the FürElise layout once (:func:`pipeline.data.dataset.read_dataset`: the published data, the
corpus mode's output or reconstructed sessions exported as pieces) and writes one folder of ``.npy``
files, the pieces one after the other on one frame axis at :data:`~pipeline.data.dataset.FPS`:

=================  ======================  ==================================================
file               shape, type             what
=================  ======================  ==================================================
``roll.npy``       (T, 88) bool            binary roll (:func:`pipeline.core.midi.piano_roll`)
``weighted.npy``   (T, 88) float32         eq.-3 roll (``duration_weighted_roll``)
``joints.npy``     (T, 2, 21, 3) float32   both hands' joints, metres, piano frame
``translation.npy`` (T, 2, 3) float32      MANO ``global_translation``
``rotation.npy``   (T, 2, 3, 3) float32    MANO ``global_rotation``
``pose.npy``       (T, 2, 45) float32      MANO ``pose`` (axis-angle)
``shape.npy``      (P, 2, 10) float32      each piece's hand shapes
``piece_start.npy`` (P + 1,) int64         piece ``p`` holds frames ``[start[p], start[p + 1])``
``index_*.npy``                            the search index (:class:`~.search.FrameIndex`)
=================  ======================  ==================================================

``store.json`` names the format and version, the pieces (id, name, composer, subject, frames),
the source folder and its **fingerprint** (SHA-256 over ``metadata.json`` and every listed piece's
``motion.pkl`` and ``midi.mid``), and each array's shape, type and SHA-256. :func:`open_store`
maps the arrays read-only and refuses the store in one line (:class:`InputError`) when
``store.json`` is missing or of another format or version, an array is missing, truncated, of
another shape or type or its bytes changed (corrupt), or, given the source folder, when the
source's fingerprint is no longer the one it was built from (stale).

Each piece's roll has as many frames as its motion; notes beyond the motion's end are cut there.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_write_text, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.midi import duration_weighted_roll, piano_roll
from pipeline.core.progress import Progress, no_progress
from pipeline.data.dataset import (
    FPS,
    METADATA_FILE,
    MIDI_FILE,
    MOTION_FILE,
    DatasetPiece,
    read_dataset,
    read_metadata,
)
from pipeline.synthesis.manifest import read_manifest
from pipeline.synthesis.search import FrameIndex, build_frame_index, pack_roll

__all__ = [
    "FORMAT",
    "STORE_FILE",
    "VERSION",
    "MotionStore",
    "StorePiece",
    "build_store",
    "dataset_fingerprint",
    "is_store",
    "open_store",
]

FORMAT = "furelise-motion-store"
VERSION = 1
STORE_FILE = "store.json"

#: The per-frame arrays, their trailing shapes and types, in the order they are written.
_FRAME_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "roll": ((88,), "bool"),
    "weighted": ((88,), "float32"),
    "joints": ((2, 21, 3), "float32"),
    "translation": ((2, 3), "float32"),
    "rotation": ((2, 3, 3), "float32"),
    "pose": ((2, 45), "float32"),
}
_INDEX_ARRAYS = ("codes", "window_ok", "vocab", "mass_start", "frame_ids", "postings")
_HASH_CHUNK = 1 << 22


@dataclass(frozen=True)
class StorePiece:
    """One piece of a store: its ``metadata.json`` entry and where its frames lie."""

    piece_id: str
    name: str
    composer: str
    subject_id: int | str
    start: int
    frames: int

    def as_json(self) -> dict[str, Any]:
        return {
            "piece_id": self.piece_id,
            "name": self.name,
            "composer": self.composer,
            "subject_id": self.subject_id,
            "start": self.start,
            "frames": self.frames,
        }


@dataclass(frozen=True, eq=False)
class MotionStore:
    """An open store: read-only memory-mapped arrays (see the module docstring for shapes).

    Attributes
    ----------
    folder
        The store's folder.
    pieces
        The pieces in frame order.
    source, fingerprint
        The folder it was built from (as given then) and that folder's fingerprint.
    roll, weighted, joints, translation, rotation, pose, shape, piece_start
        The arrays.
    index
        The search index over ``roll``.
    """

    folder: Path
    pieces: tuple[StorePiece, ...]
    source: str
    fingerprint: str
    roll: NDArray[np.bool_]
    weighted: NDArray[np.float32]
    joints: NDArray[np.float32]
    translation: NDArray[np.float32]
    rotation: NDArray[np.float32]
    pose: NDArray[np.float32]
    shape: NDArray[np.float32]
    piece_start: NDArray[np.int64]
    index: FrameIndex

    @property
    def frames(self) -> int:
        return len(self.roll)

    @property
    def hours(self) -> float:
        return self.frames / FPS / 3600.0

    def piece_of(self, frames: NDArray[np.int64]) -> NDArray[np.int64]:
        """(k,) the piece holding each of the store's frames."""
        return np.searchsorted(self.piece_start, frames, side="right") - 1


def is_store(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` holds a ``store.json`` (a store, maybe a bad one)."""
    return (Path(folder) / STORE_FILE).is_file()


# ----------------------------------------------------------------------------------------------
# Fingerprint


def dataset_fingerprint(root: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) over ``metadata.json`` and each listed piece's ``motion.pkl`` and
    ``midi.mid``, in the metadata's order: it changes when any of them changes.

    Raises
    ------
    InputError
        ``metadata.json`` is bad, or a listed file is missing.
    """
    root = Path(root)
    digest = hashlib.sha256()
    _hash_file(digest, root / METADATA_FILE)
    for entry in read_metadata(root):
        for name in (MOTION_FILE, MIDI_FILE):
            digest.update(f"\0{entry.piece_id}/{name}\0".encode())
            _hash_file(digest, root / entry.piece_id / name)
    return digest.hexdigest()


def _hash_file(digest, path: Path) -> None:
    try:
        with open(path, "rb") as handle:
            while chunk := handle.read(_HASH_CHUNK):
                digest.update(chunk)
    except FileNotFoundError:
        raise InputError(path, "no such file (listed in the dataset's metadata.json)") from None
    except OSError as error:
        raise InputError(path, f"cannot read: {error.strerror or error}") from None


def _hash_array_file(path: Path) -> str:
    digest = hashlib.sha256()
    _hash_file(digest, path)
    return digest.hexdigest()


# ----------------------------------------------------------------------------------------------
# Building


def build_store(
    dataset: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    label: str | None = None,
    progress: Progress | None = None,
) -> MotionStore:
    """Read a FürElise-layout folder once and write its store to ``out`` (atomically).

    Parameters
    ----------
    dataset
        The dataset folder (``metadata.json`` and piece folders).
    out
        The store folder to create, or a store to replace (any other non-empty folder is refused).
    label
        What ``store.json`` names as the source, in place of the dataset's path (a shipped
        store says what it holds; staleness is checked only where the source is a folder).
    progress
        One report per piece read; cancelling leaves nothing written.

    Returns
    -------
    MotionStore
        The new store, opened.

    Raises
    ------
    InputError
        The dataset is bad (naming the file), it holds no piece of 30 frames or more, or ``out``
        is a folder with other files.
    """
    progress = progress or no_progress()
    dataset, out = Path(dataset), Path(out)
    _check_target(out)
    progress(0.0, "fingerprinting the dataset")
    fingerprint = dataset_fingerprint(dataset)
    entries = read_metadata(dataset)
    if not entries:
        raise InputError(dataset / METADATA_FILE, "lists no pieces")
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o777 & ~umask)  # mkdtemp makes it private
    try:
        pieces = _write_arrays(temporary, read_dataset(dataset), len(entries), progress)
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "fps": FPS,
            "frames": pieces[-1].start + pieces[-1].frames,
            "source": str(dataset) if label is None else label,
            "fingerprint": fingerprint,
            "pieces": [piece.as_json() for piece in pieces],
            "arrays": _describe_arrays(temporary),
        }
        atomic_write_text(temporary / STORE_FILE, json.dumps(manifest, indent=1) + "\n")
        replace_folder(temporary, out)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    progress(1.0, f"store written: {len(pieces)} pieces")
    return open_store(out, verify=False)


def _check_target(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not is_store(out):
        raise InputError(out, "is a folder with other files (give a new folder or a store)")


def _write_arrays(folder: Path, pieces: Iterator[DatasetPiece], count: int, progress: Progress):
    """Stream each piece's arrays to raw files, then write them as ``.npy`` files."""
    written: list[StorePiece] = []
    shapes: list[NDArray[np.float32]] = []
    with contextlib.ExitStack() as stack:
        raw = {
            name: stack.enter_context(open(folder / f"{name}.raw", "wb")) for name in _FRAME_ARRAYS
        }
        start = 0
        for k, piece in enumerate(pieces):
            progress(0.05 + 0.85 * k / count, f"reading piece {piece.piece_id}")
            for name, array in _piece_arrays(piece).items():
                raw[name].write(np.ascontiguousarray(array, dtype=_FRAME_ARRAYS[name][1]).data)
            shapes.append(np.stack([piece.mano[0].shape, piece.mano[1].shape]))
            written.append(_store_piece(piece, start))
            start += piece.frames
    for name, (tail, dtype) in _FRAME_ARRAYS.items():
        _raw_to_npy(folder / f"{name}.raw", folder / f"{name}.npy", (start, *tail), dtype)
    np.save(folder / "shape.npy", np.stack(shapes).astype(np.float32))
    starts = np.array([p.start for p in written] + [start], dtype=np.int64)
    np.save(folder / "piece_start.npy", starts)
    progress(0.92, "indexing the roll")
    roll = np.load(folder / "roll.npy", mmap_mode="r")
    index = build_frame_index(pack_roll(roll), starts)
    if not index.window_ok.any():
        raise InputError(None, "the dataset has no piece of 30 frames or more")
    for name in _INDEX_ARRAYS + ("posting_start",):
        np.save(folder / f"index_{name}.npy", getattr(index, name))
    return written


def _piece_arrays(piece: DatasetPiece) -> dict[str, NDArray]:
    frames = piece.frames
    left, right = piece.mano
    return {
        "roll": piano_roll(piece.notes, FPS, frames),
        "weighted": duration_weighted_roll(piece.notes, FPS, frames),
        "joints": piece.joints,
        "translation": np.stack([left.global_translation, right.global_translation], axis=1),
        "rotation": np.stack([left.global_rotation, right.global_rotation], axis=1),
        "pose": np.stack([left.pose, right.pose], axis=1),
    }


def _store_piece(piece: DatasetPiece, start: int) -> StorePiece:
    info = piece.metadata
    return StorePiece(
        piece_id=piece.piece_id,
        name=info.name if info else piece.piece_id,
        composer=info.composer if info else "",
        subject_id=info.subject_id if info else "",
        start=start,
        frames=piece.frames,
    )


def _raw_to_npy(raw: Path, target: Path, shape: tuple[int, ...], dtype: str) -> None:
    with open(target, "wb") as out:
        np.lib.format.write_array_header_1_0(
            out, {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": shape}
        )
        with open(raw, "rb") as source:
            shutil.copyfileobj(source, out, _HASH_CHUNK)
    raw.unlink()


def _describe_arrays(folder: Path) -> dict[str, dict[str, Any]]:
    described = {}
    for path in sorted(folder.glob("*.npy")):
        array = np.load(path, mmap_mode="r")
        described[path.stem] = {
            "shape": list(array.shape),
            "dtype": array.dtype.str,
            "sha256": _hash_array_file(path),
        }
        del array
    return described


# ----------------------------------------------------------------------------------------------
# Opening


def open_store(
    folder: str | os.PathLike[str],
    *,
    source: str | os.PathLike[str] | None = None,
    verify: bool = True,
) -> MotionStore:
    """Map a store's arrays read-only, after checking it.

    Parameters
    ----------
    folder
        The store.
    source
        The dataset folder it should have been built from: refused as stale when that folder's
        fingerprint differs from the store's. ``None``: not checked.
    verify
        Hash every array and compare with ``store.json`` (about 1 s per GB); without it only the
        shapes, types and file sizes are checked.

    Raises
    ------
    InputError
        One line naming the file: missing or unreadable ``store.json``, another format or
        version, a missing, truncated or changed array, or a stale store.
    """
    folder = Path(folder)
    manifest = _read_manifest(folder)
    if source is not None:
        now = dataset_fingerprint(source)
        if now != manifest["fingerprint"]:
            raise InputError(
                folder,
                f"stale: built from a version of {source} whose fingerprint was "
                f"{manifest['fingerprint'][:12]}, now {now[:12]} (build the store again)",
            )
    arrays = {
        name: _open_array(folder, name, spec, verify) for name, spec in manifest["arrays"].items()
    }
    missing = [
        name
        for name in (*_FRAME_ARRAYS, "shape", "piece_start", *(f"index_{n}" for n in _INDEX_ARRAYS))
        if name not in arrays
    ]
    if missing or "index_posting_start" not in arrays:
        raise InputError(
            folder / STORE_FILE, f"lists no array {', '.join(missing) or 'index_posting_start'}"
        )
    frames = int(manifest["frames"])
    for name in _FRAME_ARRAYS:
        if arrays[name].shape[:1] != (frames,):
            raise InputError(
                folder / f"{name}.npy", f"has {arrays[name].shape[0]} frames, not {frames}"
            )
    index = FrameIndex(
        **{name: arrays[f"index_{name}"] for name in _INDEX_ARRAYS},
        posting_start=arrays["index_posting_start"],
    )
    return MotionStore(
        folder=folder,
        pieces=tuple(_piece_from_json(folder, entry) for entry in manifest["pieces"]),
        source=str(manifest["source"]),
        fingerprint=str(manifest["fingerprint"]),
        roll=arrays["roll"],
        weighted=arrays["weighted"],
        joints=arrays["joints"],
        translation=arrays["translation"],
        rotation=arrays["rotation"],
        pose=arrays["pose"],
        shape=arrays["shape"],
        piece_start=arrays["piece_start"],
        index=index,
    )


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / STORE_FILE
    if not folder.is_dir():
        raise InputError(folder, "no such folder")
    manifest = read_manifest(folder, STORE_FILE, "motion store", FORMAT, VERSION)
    for key in ("frames", "source", "fingerprint", "pieces", "arrays"):
        if key not in manifest:
            raise InputError(path, f"lacks {key!r}")
    if not isinstance(manifest["arrays"], dict) or not isinstance(manifest["pieces"], list):
        raise InputError(path, "'arrays' must be an object and 'pieces' a list")
    return manifest


def _open_array(folder: Path, name: str, spec: Any, verify: bool) -> np.ndarray:
    path = folder / f"{name}.npy"
    if not isinstance(spec, dict) or not {"shape", "dtype", "sha256"} <= set(spec):
        raise InputError(folder / STORE_FILE, f"array {name!r}: needs shape, dtype and sha256")
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise InputError(path, "missing (the store is incomplete: build it again)") from None
    except (OSError, ValueError) as error:
        raise InputError(path, f"corrupt or truncated ({error}): build the store again") from None
    if list(array.shape) != list(spec["shape"]) or array.dtype.str != spec["dtype"]:
        raise InputError(
            path,
            f"shape {array.shape} {array.dtype.str}, store.json says {tuple(spec['shape'])} "
            f"{spec['dtype']} (corrupt: build the store again)",
        )
    if verify and _hash_array_file(path) != spec["sha256"]:
        raise InputError(
            path, "its bytes changed since the store was built (corrupt: build it again)"
        )
    return array


def _piece_from_json(folder: Path, entry: Any) -> StorePiece:
    try:
        return StorePiece(**{key: entry[key] for key in StorePiece.__dataclass_fields__})
    except (KeyError, TypeError):
        raise InputError(folder / STORE_FILE, f"a piece entry is malformed: {entry!r}") from None
