"""A person's verdicts on single detections, as ``session.json`` keeps them: one parser.

Layout: ``{"overrides": {camera: [[frame, hand, joint, "in" | "out"], ...]}}``, ``frame`` a frame
of the common timeline. ``"in"``: use the detection even where RANSAC rejects it; ``"out"``:
never use it. The application edits them (:mod:`app.document`), the triangulation obeys them
(:func:`pipeline.reconstruction.triangulation.overrides_from_session`); both read them here, so
a malformed entry is refused the same way, in one line naming ``session.json``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from enum import StrEnum
from typing import Any

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.session import Session

OVERRIDES_KEY = "overrides"
ENTRY_LAYOUT = '[frame, hand, joint, "in" | "out"]'

#: ``(camera, common frame, hand, joint)``.
DetectionKey = tuple[str, int, int, int]


class Verdict(StrEnum):
    IN = "in"
    OUT = "out"


def checked_entry(
    entry: Any, cameras: Sequence[str], source: str | os.PathLike[str] | None, number: int
) -> tuple[DetectionKey, Verdict]:
    """``[camera, frame, hand, joint, verdict]`` checked; ``InputError`` naming ``source``."""

    def refuse(problem: str) -> InputError:
        text = repr(entry)
        shown = text if len(text) <= 40 else text[:37] + "..."
        return InputError(source, f"override {number} ({shown}): {problem}")

    if not isinstance(entry, list | tuple) or len(entry) != 5:
        raise refuse(f"must be [camera, {ENTRY_LAYOUT[1:]}")
    camera, frame, hand, joint, verdict = entry
    if camera not in cameras:
        raise refuse(f"names a camera that is not in the session ({', '.join(cameras)})")
    for name, value, high in (
        ("frame", frame, None),
        ("hand", hand, HANDS - 1),
        ("joint", joint, JOINTS - 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise refuse(f"{name} must be a whole number")
        if high is not None and not 0 <= value <= high:
            raise refuse(f"{name} must lie in 0..{high}")
    if verdict not in tuple(Verdict):
        raise refuse('the verdict must be "in" or "out"')
    return (camera, int(frame), int(hand), int(joint)), Verdict(verdict)


def session_entries(session: Session) -> list[list[Any]]:
    """The session's overrides as ``[camera, frame, hand, joint, verdict]`` entries, unchecked
    (``InputError`` when the key's shape is not the layout's)."""
    value = session.extra.get(OVERRIDES_KEY, {})
    source = session.json_path
    if not isinstance(value, dict):
        raise InputError(
            source, f"'{OVERRIDES_KEY}' must map camera names to lists of {ENTRY_LAYOUT}"
        )
    entries = []
    for camera, items in value.items():
        if not isinstance(items, list):
            raise InputError(source, f"'{OVERRIDES_KEY}.{camera}' must be a list of {ENTRY_LAYOUT}")
        entries += [[camera, *item] if isinstance(item, list) else [camera, item] for item in items]
    return entries


def read_overrides(session: Session) -> dict[DetectionKey, Verdict]:
    """The session's verdicts, checked (a later entry for a detection replaces an earlier one)."""
    return dict(checked_entries(session_entries(session), session.cameras, session.json_path))


def checked_entries(
    entries: Iterable[Sequence[Any]], cameras: Sequence[str], source
) -> list[tuple[DetectionKey, Verdict]]:
    cameras = list(cameras)
    return [checked_entry(entry, cameras, source, number) for number, entry in enumerate(entries)]


def overrides_to_json(
    overrides: Mapping[DetectionKey, str], cameras: Sequence[str]
) -> dict[str, list[list[Any]]]:
    """The ``overrides`` value of ``session.json``: cameras in session order, entries sorted."""
    cameras = list(cameras)
    table: dict[str, list[list[Any]]] = {}
    for (camera, frame, hand, joint), verdict in sorted(
        overrides.items(), key=lambda item: (cameras.index(item[0][0]), *item[0][1:])
    ):
        table.setdefault(camera, []).append([frame, hand, joint, str(verdict)])
    return table
