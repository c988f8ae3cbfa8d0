"""The Pipeline menu's work: each action as a function run by a job, and what its result changes.

Every function takes a snapshot of the document (:meth:`SessionDocument.snapshot`, so that edits
made while it runs cannot mix into it) and a progress sink, and writes results the way the
pipeline's stages do: everything computed first, then one atomic write. What changes the document
(auto-sync's offsets) comes back in the :class:`ActionResult`, to be applied on the GUI thread as
an undoable command. The functions import no Qt: they run in the worker process
(:mod:`app.jobs`), and their arguments and results are pickled to get there and back.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_write_text
from pipeline.core.progress import Progress
from pipeline.data.capture import Capture
from pipeline.data.layout import EVALUATION_FILE, results_file
from pipeline.data.session import PianoFrame, SyncOffsets


def stage_actions() -> dict[str, str]:
    """The Pipeline menu's stage entries: menu text -> the stage it runs (the registry's)."""
    from pipeline.stages import STAGES

    return {stage.menu: stage.name for stage in STAGES if stage.menu}


@dataclass(frozen=True)
class ActionResult:
    """What a job found, for the GUI thread to apply.

    Attributes
    ----------
    lines
        What to tell the user (the first goes to the status bar, all to the log).
    offsets
        New sync offsets to apply as one undoable command, or ``None``.
    report
        A new evaluation report, or ``None``.
    results_changed
        Whether result files were written (the views reload them).
    unsynced
        One line per camera whose offset could not be trusted, when triangulation was refused
        for them (the window asks whether to go on with the offsets as they are).
    piano_frame
        The unit and keyboard pose the register stage found, to apply as one undoable command,
        or ``None``.
    detectors
        Camera -> what made its new keypoints (``session.json``'s ``detectors``), or ``None``.
    """

    lines: tuple[str, ...]
    offsets: SyncOffsets | None = None
    piano_frame: PianoFrame | None = None
    detectors: dict[str, str] | None = None
    report: dict[str, Any] | None = None
    results_changed: bool = False
    unsynced: tuple[str, ...] = ()


def sync(capture: Capture, progress: Progress) -> ActionResult:
    """Auto-sync from the videos' audio; the offsets found come back to be applied."""
    from pipeline.stages import run_sync

    run = run_sync(capture, progress)
    return ActionResult(_sync_lines(run), offsets=run.offsets, results_changed=True)


def _sync_lines(run) -> tuple[str, ...]:
    """The MIDI's line first (for the status bar), then one per camera."""
    *cameras, midi = run.summary_lines()
    return (f"Auto-sync: {midi}", *cameras)


def stages(
    capture: Capture, names: list[str], force: bool, keep_sync: bool, progress: Progress
) -> ActionResult:
    """Run pipeline stages on the document as edited (``force``: even when up to date;
    ``keep_sync``: triangulate even where an offset could not be trusted)."""
    from pipeline.data.results import file_fingerprint
    from pipeline.process import describe, process_session
    from pipeline.reconstruction.sync import UnsyncedError
    from pipeline.stages import Outcome

    before = file_fingerprint(capture.session.json_path)
    try:
        outcomes = process_session(
            capture.session.root,
            names,
            force=force,
            keep_sync=keep_sync,
            progress=progress,
            capture=capture,
            lock=False,  # the open document holds the session's lock
        )
    except UnsyncedError as refused:
        return _refused(refused)
    ran = any(outcome.status == Outcome.RAN for outcome in outcomes)
    # A stage that saved session.json (the register stage: the unit and the pose it found)
    # saved the snapshot with its own changes: the document takes the piano frame from there.
    saved = file_fingerprint(capture.session.json_path) != before
    frame = _saved_piano_frame(capture) if saved else None
    return ActionResult(tuple(describe(outcomes)), results_changed=ran, piano_frame=frame)


def _saved_piano_frame(capture: Capture) -> PianoFrame:
    """The unit and pose the register stage saved into ``session.json``."""
    from pipeline.data.session import load_session

    return load_session(capture.session.root).piano_frame


def _refused(refused) -> ActionResult:
    lines = ("Triangulation refused: a camera's offset could not be trusted", *refused.lines)
    return ActionResult(lines, unsynced=refused.lines)


def evaluate(capture: Capture, progress: Progress) -> ActionResult:
    """Every quality figure (the contract's ``evaluate --json``), kept in ``results/``."""
    from pipeline.reconstruction.evaluation import evaluate_session

    progress(0.1, "scoring the results")
    report = evaluate_session(capture.session.root, capture=capture)
    write_evaluation(capture.session.root, report)
    progress(1.0, "done")
    return ActionResult((_evaluation_line(report),), report=report)


def run_all(capture: Capture, keep_sync: bool, progress: Progress) -> ActionResult:
    """Sync (when never synced and there are videos), every stage that is not up to date, and
    the evaluation, in one job (``keep_sync``: see :func:`stages`)."""
    from pipeline.process import describe, process_session
    from pipeline.reconstruction.evaluation import evaluate_session
    from pipeline.reconstruction.sync import UnsyncedError
    from pipeline.stages import STAGES, has_videos, run_sync

    session = capture.session
    lines: list[str] = []
    offsets = None
    if has_videos(capture) and not STAGES["sync"].result_path(session.root).is_file():
        run = run_sync(capture, progress.part(0.0, 0.2))
        offsets = run.offsets
        session.sync = copy.deepcopy(offsets)
        lines += _sync_lines(run)
    stages = [name for name in STAGES.names if name != "sync"]
    try:
        outcomes = process_session(
            session.root,
            stages,
            keep_sync=keep_sync,
            progress=progress.part(0.2, 0.95),
            capture=capture,
            lock=False,  # the open document holds the session's lock
        )
    except UnsyncedError as refused:
        result = _refused(refused)
        return ActionResult(
            tuple(lines) + result.lines,
            offsets=offsets,
            results_changed=offsets is not None,
            unsynced=result.unsynced,
        )
    lines += describe(outcomes)
    report = evaluate_session(session.root, capture=capture)
    write_evaluation(session.root, report)
    lines.insert(0, _evaluation_line(report))
    return ActionResult(tuple(lines), offsets=offsets, report=report, results_changed=True)


def write_evaluation(session_root: Path, report: dict[str, Any]) -> Path:
    path = results_file(session_root, EVALUATION_FILE)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(report, indent=2) + "\n")
    return path


def _evaluation_line(report: dict[str, Any]) -> str:
    def shown(value) -> str:
        return "n/a" if value is None else f"{value:.3f}"

    return (
        f"Evaluated {report['frames']} frames: F1 before IK {shown(report['f1_before_ik'])}, "
        f"after IK {shown(report['f1_after_ik'])}"
    )


def detect(
    capture: Capture,
    model_path: str | None,
    detector_path: str | None,
    cameras: list[str] | None,
    device: str | None,
    progress: Progress,
) -> ActionResult:
    """Detect 2D hand keypoints in the videos of ``cameras`` (all: ``None``) with an ONNX model
    (``None``: the built-in MediaPipe Hands); the other cameras keep theirs."""
    from pipeline.data.detector_sources import BUILTIN, model_source
    from pipeline.data.keypoints2d import merge_keypoints2d
    from pipeline.reconstruction.detect import run_detection

    arrays = run_detection(
        capture,
        model_path,
        detector_path=detector_path,
        cameras=cameras,
        device=device,
        progress=progress,
    )
    target = merge_keypoints2d(capture.session, arrays)
    frames = sum(len(xy) for xy, _ in arrays.values())
    source = BUILTIN if model_path is None else model_source(model_path)
    return ActionResult(
        (f"Detected hands in {frames} frames of {len(arrays)} cameras: {target.name}",),
        results_changed=True,
        detectors=dict.fromkeys(arrays, source),
    )


def import_keypoints(
    capture: Capture,
    sources: dict[str, str],
    format: str,
    swap_handedness: bool | None,
    progress: Progress,
) -> ActionResult:
    """Import the 2D keypoints another tool wrote, camera -> file in ``sources``; the other
    cameras keep theirs."""
    from pipeline.data.detector_sources import imported_source
    from pipeline.data.keypoints2d import merge_keypoints2d
    from pipeline.reconstruction.keypoint_import import import_capture_keypoints

    arrays = import_capture_keypoints(
        capture, sources, format, swap_handedness=swap_handedness, progress=progress
    )
    target = merge_keypoints2d(capture.session, arrays)
    frames = sum(len(xy) for xy, _ in arrays.values())
    return ActionResult(
        (f"Imported keypoints of {frames} frames of {len(arrays)} cameras: {target.name}",),
        results_changed=True,
        detectors=dict.fromkeys(arrays, imported_source(format)),
    )
