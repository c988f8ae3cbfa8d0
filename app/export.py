"""Exports of a session's results for other tools."""

from __future__ import annotations

import io
import os

import numpy as np
from numpy.typing import ArrayLike

from pipeline.core.atomic import atomic_write_text
from pipeline.core.skeleton import JOINT_NAMES


def write_joints_csv(path: str | os.PathLike[str], joints: ArrayLike, fps: float) -> None:
    """Write ``(F, 2, 21, 3)`` joints (metres) as CSV, one row per frame, atomically.

    Columns: ``frame``, ``time_s``, then ``<hand>_<joint>_<x|y|z>`` for the left hand's 21 joints
    and the right's, in millimetres (empty where missing), in the piano frame.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 4 or joints.shape[1:] != (2, 21, 3):
        raise ValueError(f"joints must be (F, 2, 21, 3), got {joints.shape}")
    header = ["frame", "time_s"] + [
        f"{hand}_{name}_{axis}"
        for hand in ("left", "right")
        for name in JOINT_NAMES
        for axis in "xyz"
    ]
    frames = len(joints)
    table = np.column_stack(
        [np.arange(frames), np.arange(frames) / fps, joints.reshape(frames, -1) * 1000.0]
    )
    buffer = io.StringIO()
    buffer.write(",".join(header) + "\n")
    for row in table:
        cells = [str(int(row[0])), f"{row[1]:.5f}"]
        cells += ["" if not np.isfinite(v) else f"{v:.3f}" for v in row[2:]]
        buffer.write(",".join(cells) + "\n")
    atomic_write_text(path, buffer.getvalue())
