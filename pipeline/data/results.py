"""How a later run tells a stage's result is stale: the record beside it.

Every stage writes one result file under ``results/`` (names in :mod:`pipeline.data.layout`;
the stages in :mod:`pipeline.stages`) and a record ``<stage>.record.json`` beside it: the
parameters it ran with and a fingerprint of each input (files by size and modification time;
session values by a hash of their JSON). A stage is stale when its record is missing or any
fingerprint differs from the current one.

Files (arrays float32 unless said; NaN where missing; F frames of the common timeline):

===================  =========================================================================
``keypoints3d.npz``  contract: ``xyz`` (F, 2, 21, 3), ``inliers`` (C, F, 2, 21) bool,
                     ``reproj_error`` (C, F, 2, 21) px
``filtered.npz``     ``xyz`` (F, 2, 21, 3) after the Butterworth filter
``fit.npz``          ``joints`` (F, 2, 21, 3); ``global_orient`` (F, 2, 3), ``pose`` (F, 2, 45),
                     ``transl`` (F, 2, 3), ``betas`` (2, 10): the hand model's parameters
``ik.npz``           the same keys as ``fit.npz``, after MIDI-based IK
``sync.json``        written by the sync stage: what it found and its confidence per camera
===================  =========================================================================
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_write_text
from pipeline.data.layout import results_file


def record_path(session_root: Path, stage: str) -> Path:
    """``SESSION/results/<stage>.record.json``."""
    return results_file(session_root, f"{stage}.record.json")


def file_fingerprint(path: Path) -> str:
    """A file's size and modification time (``"missing"`` when it does not exist).

    Not a content hash: capture videos run to gigabytes, and every writer here replaces files by
    renaming, which always gives a new modification time.
    """
    try:
        status = Path(path).stat()
    except FileNotFoundError:
        return "missing"
    return f"{status.st_size}:{status.st_mtime_ns}"


def value_fingerprint(value: Any) -> str:
    """A hash of a JSON-serialisable value."""
    text = json.dumps(value, sort_keys=True, default=str)
    return hashlib.blake2b(text.encode("utf-8"), digest_size=16).hexdigest()


def write_record(
    session_root: Path,
    stage: str,
    result: Path,
    inputs: dict[str, str],
    parameters: dict[str, Any],
    summary: dict[str, Any] | None = None,
) -> None:
    """Record what ``stage`` ran on (``inputs``: name -> fingerprint) and with what, and the
    fingerprint of the ``result`` file it wrote (call it after the result is in place)."""
    record = {
        "stage": stage,
        "inputs": inputs,
        "parameters": _as_json(parameters),
        "summary": summary or {},
        "output": file_fingerprint(result),
    }
    path = record_path(session_root, stage)
    os.makedirs(path.parent, exist_ok=True)
    atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True) + "\n")


def read_record(session_root: Path, stage: str) -> dict[str, Any] | None:
    """The stage's record, or ``None`` when it is missing or damaged (the stage then reruns)."""
    path = record_path(session_root, stage)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return record if isinstance(record, dict) else None


def is_stale(
    session_root: Path,
    stage: str,
    result: Path,
    inputs: dict[str, str],
    parameters: dict[str, Any],
) -> bool:
    """Whether ``stage`` must run again for these inputs and parameters.

    A result that is not the file its record saw written (truncated, replaced, touched) is
    stale too: the stage writes it again rather than the next stage failing on it. Records
    written before results had fingerprints are taken at their word.
    """
    record = read_record(session_root, stage)
    if record is None or not result.exists():
        return True
    if "output" in record and record["output"] != file_fingerprint(result):
        return True
    return record.get("inputs") != inputs or record.get("parameters") != _as_json(parameters)


def _as_json(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples become lists), to compare with a record."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))
