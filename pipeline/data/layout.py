"""The names of a session folder's files (the contract's layout), declared once.

::

    SESSION/
      session.json                 SESSION_FILE
      calibration.toml             CALIBRATION_FILE (the name session.json gives wins)
      performance.mid              MIDI_FILE (idem)
      keypoints2d.npz              KEYPOINTS2D_FILE (idem)
      results/                     RESULTS_DIR: one file per stage and its record
        sync.json, registration.json, keypoints3d.npz, filtered.npz, fit.npz, ik.npz,
        evaluation.json
      ground_truth/                GROUND_TRUTH_DIR (synthetic sessions)
        joints3d.npz, sync.json, outliers.npz, registration.json (demo --world board)
      .furelise.lock               LOCK_FILE: held by the session's one writer
"""

from __future__ import annotations

from pathlib import Path

SESSION_FILE = "session.json"
CALIBRATION_FILE = "calibration.toml"
MIDI_FILE = "performance.mid"
KEYPOINTS2D_FILE = "keypoints2d.npz"
LOCK_FILE = ".furelise.lock"

RESULTS_DIR = "results"
SYNC_FILE = "sync.json"
REGISTRATION_FILE = "registration.json"
KEYPOINTS3D_FILE = "keypoints3d.npz"
FILTERED_FILE = "filtered.npz"
FIT_FILE = "fit.npz"
IK_FILE = "ik.npz"
EVALUATION_FILE = "evaluation.json"

GROUND_TRUTH_DIR = "ground_truth"
TRUE_JOINTS_FILE = "joints3d.npz"
TRUE_SYNC_FILE = "sync.json"
TRUE_REGISTRATION_FILE = "registration.json"
REGISTRATION_FILE = "registration.json"
PLANTED_OUTLIERS_FILE = "outliers.npz"


def results_file(session_root: str | Path, name: str) -> Path:
    """``SESSION/results/<name>``."""
    return Path(session_root) / RESULTS_DIR / name


def ground_truth_file(session_root: str | Path, name: str) -> Path:
    """``SESSION/ground_truth/<name>``."""
    return Path(session_root) / GROUND_TRUTH_DIR / name
