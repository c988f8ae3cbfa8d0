"""The synthesis result folder (the contract's "Synthesis results"): writing and reading it.

::

    OUT/synthesis.json                   format, version, score, method, references, section,
                                         seed, fps, steps (name, parameters, seconds), and per
                                         method what it adds under its own key
    OUT/score.mid                        the section played, its time 0 at frame 0
    OUT/reference/<name>/motion.pkl      each kinematic reference, FürElise layout
    OUT/motion.pkl                       the result's motion, FürElise layout

The motion files are written by :func:`pipeline.data.dataset.write_piece` (so they read back with
the dataset reader) and carry, under ``"furelise_studio"``, that they are in the piano frame plus
what the method adds (retrieval: each frame's source). The folder is written beside its place
and moved there in one step; an existing result folder is replaced, any other non-empty folder is
refused.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pipeline.core.atomic import atomic_write_text, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, Pedal, read_midi, write_midi
from pipeline.data.dataset import (
    FPS,
    MOTION_FILE,
    STUDIO_KEY,
    DatasetPiece,
    ManoParams,
    read_piece,
    write_piece,
)
from pipeline.synthesis.manifest import read_manifest

__all__ = [
    "FORMAT",
    "RESULT_FILE",
    "SCORE_FILE",
    "VERSION",
    "Reference",
    "SynthesisResult",
    "check_target",
    "read_result",
    "reference_path",
    "write_result",
]

FORMAT = "furelise-synthesis"
VERSION = 1
RESULT_FILE = "synthesis.json"
SCORE_FILE = "score.mid"
REFERENCE_FOLDER = "reference"


@dataclass(frozen=True, eq=False)
class Reference:
    """One kinematic reference to write: joints (F, 2, 21, 3), both hands' parameters, and
    plain data or arrays to store beside them under ``"furelise_studio"``."""

    joints: ArrayLike
    mano: Sequence[ManoParams]
    extra: Mapping[str, Any]


def reference_path(out: str | os.PathLike[str], name: str) -> Path:
    """``OUT/reference/<name>/motion.pkl``."""
    return Path(out) / REFERENCE_FOLDER / name / MOTION_FILE


def write_result(
    out: str | os.PathLike[str],
    *,
    method: str,
    notes: Notes,
    sustain: Sequence[Pedal],
    references: Mapping[str, Reference],
    motion: str,
    manifest: Mapping[str, Any],
) -> Path:
    """Write a synthesis result folder in one step.

    Parameters
    ----------
    out
        The folder: new, empty, or a result folder to replace.
    method
        ``synthesis.json``'s method.
    notes, sustain
        The section played (``score.mid``).
    references
        The kinematic references by name.
    motion
        The reference that is also the result's ``motion.pkl``.
    manifest
        More keys of ``synthesis.json`` (``start_s``, ``seconds``, ``seed``, ``steps``, ...).
    """
    out = Path(out)
    check_target(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o777 & ~umask)  # mkdtemp makes it private
    try:
        write_midi(temporary / SCORE_FILE, notes, sustain=list(sustain))
        for name, reference in references.items():
            _write_motion(reference_path(temporary, name), reference)
        shutil.copyfile(reference_path(temporary, motion), temporary / MOTION_FILE)
        document = {
            "format": FORMAT,
            "version": VERSION,
            "score": SCORE_FILE,
            "method": method,
            "reference": list(references),
            "fps": FPS,
            **manifest,
        }
        atomic_write_text(temporary / RESULT_FILE, json.dumps(document, indent=2) + "\n")
        replace_folder(temporary, out)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return out


def check_target(out: str | os.PathLike[str]) -> None:
    """Refuse (:class:`InputError`) an ``out`` that is a file or a folder holding other files."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / RESULT_FILE).is_file():
        raise InputError(out, "is a folder with other files (give a new folder or a result)")


def _write_motion(target: Path, reference: Reference) -> None:
    """``motion.pkl`` at ``target`` through the dataset writer (which writes piece folders)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as root:
        extra = {STUDIO_KEY: {"world_frame": "piano", **reference.extra}}
        folder = write_piece(root, 0, reference.joints, reference.mano, Notes.empty(), extra=extra)
        os.replace(folder / MOTION_FILE, target)


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """A result folder read back: its manifest, the section's notes and each motion."""

    folder: Path
    manifest: dict[str, Any]
    notes: Notes
    motion: DatasetPiece
    references: dict[str, DatasetPiece]


def read_result(folder: str | os.PathLike[str]) -> SynthesisResult:
    """Read a synthesis result folder (``synthesis.json``, ``score.mid``, the motions).

    Raises
    ------
    InputError
        A file is missing or bad, naming it.
    """
    folder = Path(folder)
    path = folder / RESULT_FILE
    manifest = read_manifest(folder, RESULT_FILE, "synthesis result", FORMAT, VERSION)
    names = manifest.get("reference", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(path, "'reference' must be a list of names")
    score = folder / str(manifest.get("score", SCORE_FILE))
    notes = read_midi(score).notes
    return SynthesisResult(
        folder=folder,
        manifest=manifest,
        notes=notes,
        motion=_read_motion(folder / MOTION_FILE, score),
        references={name: _read_motion(reference_path(folder, name), score) for name in names},
    )


def _read_motion(path: Path, score: Path) -> DatasetPiece:
    """A ``motion.pkl`` outside a piece folder, with the result's score as its MIDI."""
    if not path.is_file():
        raise InputError(path, "no such file")
    with tempfile.TemporaryDirectory() as root:
        piece = Path(root) / "000"
        piece.mkdir()
        os.symlink(path.resolve(), piece / MOTION_FILE)
        os.symlink(score.resolve(), piece / "midi.mid")
        try:
            read = read_piece(piece)
        except InputError as error:
            named = path if error.path and error.path.endswith(MOTION_FILE) else score
            raise InputError(named, error.problem) from None
    return DatasetPiece(
        folder=path.parent,
        piece_id=path.parent.name,
        joints=read.joints,
        mano=read.mano,
        notes=read.notes,
        sustain=read.sustain,
        fps=read.fps,
        metadata=None,
        extra=read.extra,
        frame_note=read.frame_note,
        warnings=tuple(w.replace(str(piece), str(path.parent)) for w in read.warnings),
    )


def frames_for(seconds: float) -> int:
    """Frames of motion for a section of ``seconds`` (frame ``i`` at ``i / FPS < seconds``)."""
    return max(1, int(np.ceil(seconds * FPS - 1e-9)))
