"""A FürElise dataset piece as a session, so that the application shows and refines it.

A piece (``motion.pkl`` + ``midi.mid``, see :mod:`pipeline.data.dataset`) has motion and MIDI but no
videos, detections or calibration. The session made from it holds:

- ``performance.mid``: the piece's MIDI, byte for byte (the motion's frame 0 is its time 0, so
  the MIDI offset is 0);
- ``calibration.toml``: a virtual five-camera rig around the keys the hands use (the 3D view
  draws it; no stage needs it, as there are no detections);
- ``results/fit.npz``: the piece's joints and MANO parameters as the fit stage writes them, with
  a record that makes them the up-to-date fit, so that *Refine with MIDI (IK)*, the fingering,
  the 3D view and the evaluation work on it at once.

The IK stage moves the built-in hand model's joints; for a piece whose MANO parameters belong to
the official MANO model (the published data) the joints it starts from are the model's, not the
file's, so run it on pieces written by this project, or read its change with that in mind.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from pipeline.core.atomic import atomic_path, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.rotations import matrix_to_axis_angle
from pipeline.data.calibration import save_calibration
from pipeline.data.capture import load_capture
from pipeline.data.dataset import DatasetPiece, read_piece
from pipeline.data.layout import FIT_FILE, results_file
from pipeline.data.results import write_record
from pipeline.data.session import FILENAME, Session, SyncOffsets, save_session
from pipeline.synthetic.cameras import camera_names, synthetic_calibration

RIG_SIZE = (1920, 1080)


def session_from_piece(
    piece_folder: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    to_piano: ArrayLike | None = None,
    cameras: int = 5,
) -> Path:
    """Write a session folder at ``out`` (new or empty) holding the piece; returns it.

    Raises
    ------
    InputError
        The piece cannot be read (one line naming its file), or ``out`` is a non-empty folder.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "already exists and is not an empty folder")
    if not out.parent.is_dir():
        raise InputError(out, f"cannot be made: folder {out.parent} does not exist")
    piece = read_piece(piece_folder, to_piano=to_piano)
    # Built beside its place and renamed in: a failure leaves nothing half written.
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as scratch:
        folder = Path(scratch) / "session"
        folder.mkdir()
        _write_session(piece, folder, cameras)
        replace_folder(folder, out)
    return out


def _write_session(piece: DatasetPiece, folder: Path, cameras: int) -> None:
    shutil.copyfile(piece.folder / "midi.mid", folder / "performance.mid")
    wrists = piece.joints[:, :, 0, 0]
    focus_x = float(np.nanmedian(wrists)) if np.isfinite(wrists).any() else 0.0
    save_calibration(
        folder / "calibration.toml", synthetic_calibration(cameras, RIG_SIZE, 0, focus_x=focus_x)
    )
    names = camera_names(cameras)
    title = piece.metadata.name if piece.metadata is not None else f"piece {piece.piece_id}"
    session = Session(
        root=folder,
        fps=piece.fps,
        cameras=names,
        midi="performance.mid",
        calibration="calibration.toml",
        sync=SyncOffsets(dict.fromkeys(names, 0.0), 0.0),
        extra={
            "name": title,
            "notes": f"Imported from the FürElise dataset piece {piece.piece_id} "
            f"({piece.folder.name}): motion and MIDI, no videos. {piece.frame_note}.",
            "imported_piece": {"piece_id": piece.piece_id, "frames": piece.frames},
        },
    )
    save_session(session)
    _write_fit(piece, folder)


def _write_fit(piece: DatasetPiece, folder: Path) -> None:
    left, right = piece.mano
    rotations = np.stack([left.global_rotation, right.global_rotation], axis=1)
    orient = matrix_to_axis_angle(torch.from_numpy(rotations.astype(np.float64))).numpy()
    arrays = {
        "joints": piece.joints.astype(np.float32),
        "global_orient": orient.astype(np.float32),
        "pose": np.stack([left.pose, right.pose], axis=1).astype(np.float32),
        "transl": np.stack([left.global_translation, right.global_translation], axis=1),
        "betas": np.stack([left.shape, right.shape]).astype(np.float32),
        "fitted": np.isfinite(piece.joints).all(axis=(2, 3)),
    }
    target = results_file(folder, FIT_FILE)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    from pipeline.stages import STAGES

    capture = load_capture(folder / FILENAME)
    fit = STAGES["fit"]
    write_record(
        folder,
        fit.name,
        target,
        fit.inputs(capture),
        fit.parameters(capture),
        {"imported_from": str(piece.folder)},
    )
