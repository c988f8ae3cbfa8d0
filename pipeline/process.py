"""``main.py process``: the reconstruction stages in order, each skipped when it is up to date.

Stages and what each reads and writes (files under ``results/``, see :mod:`pipeline.data.results`):

=============  ==========================================  ================================
stage          reads                                       writes
=============  ==========================================  ================================
sync           the videos' audio, the MIDI                 ``sync.json``; ``session.json``
triangulate    ``keypoints2d.npz``, calibration, offsets    ``keypoints3d.npz``
filter         ``keypoints3d.npz``                          ``filtered.npz``
fit            ``filtered.npz``                             ``fit.npz``
ik             ``fit.npz``, the MIDI, the MIDI offset       ``ik.npz``
=============  ==========================================  ================================

A stage runs when its record (the fingerprints of its inputs and its parameters) differs from
now, or when asked to with ``force``; otherwise it is skipped. Each stage computes everything
before writing, so a cancelled or failed stage leaves the session as it was.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.data.capture import Capture, load_capture
from pipeline.data.results import (
    STAGES,
    file_fingerprint,
    is_stale,
    result_path,
    value_fingerprint,
    write_record,
)
from pipeline.data.session import save_session


@dataclass(frozen=True)
class StageOutcome:
    """What one stage did: ``status`` is ``"ran"``, ``"up to date"`` or ``"kept"``."""

    stage: str
    status: str
    seconds: float
    lines: tuple[str, ...] = ()


@dataclass
class _Context:
    root: Path
    capture: Capture
    force: bool
    outcomes: list[StageOutcome] = field(default_factory=list)
    keypoints: Any = None  # the session's checked 2D keypoints, when triangulation is asked for
    keep_sync: bool = False  # triangulate even where sync could not trust an offset
    sync_problems: list[str] | None = None  # one line per unsynced camera (None: not checked)

    def reload(self) -> None:
        self.capture = load_capture(self.root)


def parse_stages(text: str) -> list[str]:
    """``"sync,triangulate"`` -> the stages in pipeline order; unknown names are refused."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in STAGES]
    if unknown or not names:
        raise InputError(
            None, f"unknown stage {', '.join(unknown) or '(none)'}: choose from {', '.join(STAGES)}"
        )
    return [stage for stage in STAGES if stage in names]


def process_session(
    path: str | os.PathLike[str],
    stages: Sequence[str] = STAGES,
    *,
    force: bool = False,
    keep_sync: bool = False,
    progress: Progress | None = None,
    report: Callable[[StageOutcome], None] | None = None,
    capture: Capture | None = None,
    lock: bool = True,
) -> list[StageOutcome]:
    """Run ``stages`` (in pipeline order) on the session at ``path``.

    ``capture``, when given, is the session as it is being edited (its offsets and overrides
    may differ from ``session.json``): the stages run on it instead of on the saved file.
    Cancelling (through ``progress``) raises :class:`~pipeline.core.progress.Cancelled` between
    writes: the stages that finished keep their results, the one running writes nothing.

    Triangulation is refused (:class:`~pipeline.reconstruction.sync.UnsyncedError`, one line per
    camera) while
    a camera's offset could not be trusted: the sync stage could not measure it, or, in a
    session without audio, the keypoints contradict it. ``keep_sync`` goes on with the
    session's offsets as they are.

    The session's write lock (:func:`~pipeline.data.session_lock.session_lock`) is held throughout,
    and the session is read under it, so a second writer waits for nothing stale; ``lock=False``
    when the caller holds it already (the app's open document).
    """
    from pipeline.data.session_lock import session_lock

    if not lock:
        return _process_locked(path, stages, force, keep_sync, progress, report, capture)
    with session_lock(path, "main.py process"):
        return _process_locked(path, stages, force, keep_sync, progress, report, capture)


def _process_locked(path, stages, force, keep_sync, progress, report, capture):
    progress = progress or no_progress()
    capture = load_capture(path) if capture is None else capture
    check_videos(capture)
    context = _Context(root=Path(path), capture=capture, force=force, keep_sync=keep_sync)
    context.root = context.capture.session.root
    chosen = [stage for stage in STAGES if stage in stages]
    if "triangulate" in chosen:
        # Bad keypoints are refused before sync writes anything.
        context.keypoints = _load_keypoints(capture)
    for index, stage in enumerate(chosen):
        part = _part(progress, index / len(chosen), (index + 1) / len(chosen), stage)
        start = time.perf_counter()
        status, lines = _RUNNERS[stage](context, part)
        outcome = StageOutcome(stage, status, time.perf_counter() - start, tuple(lines))
        context.outcomes.append(outcome)
        if report is not None:
            report(outcome)
    progress(1.0, "done")
    return context.outcomes


def check_videos(capture: Capture) -> None:
    """Refuse, before any stage starts, a video that cannot be read or whose frame size is not
    its camera's in the calibration (its keypoints' pixels would not be the calibration's)."""
    from pipeline.data.video import probe_video

    session = capture.session
    for camera in capture.calibration:
        video = session.video_path(camera.name)
        if video is None:
            continue
        size = tuple(probe_video(video).size)
        if size != tuple(camera.size):
            raise InputError(
                video,
                f"is {size[0]}x{size[1]} but {session.calibration} gives {camera.name} "
                f"{camera.size[0]}x{camera.size[1]}: the calibration does not belong to this video",
            )


def _part(progress: Progress, start: float, end: float, stage: str) -> Progress:
    return Progress(lambda f, message: progress(start + (end - start) * f, f"{stage}: {message}"))


def _fresh(context: _Context, stage: str, inputs: dict[str, str], parameters: dict) -> bool:
    return not context.force and not is_stale(context.root, stage, inputs, parameters)


# ----------------------------------------------------------------------------------------------
# What each stage depends on (also used to show stale results)


def stage_inputs(capture: Capture, stage: str) -> dict[str, str]:
    """The fingerprints of what ``stage`` reads, for ``capture`` as it is now.

    An earlier stage's result that does not exist yet has the fingerprint ``"missing"``.
    """
    session = capture.session
    root = session.root
    if stage == "sync":
        videos = [session.video_path(c) for c in session.cameras if session.video_path(c)]
        inputs = {str(p.name): file_fingerprint(p) for p in videos}
        inputs["midi"] = file_fingerprint(session.midi_path)
        inputs["calibration"] = file_fingerprint(session.calibration_path)
        return inputs
    if stage == "triangulate":
        keypoints = session.keypoints2d_path
        return {
            "keypoints2d": "missing" if keypoints is None else file_fingerprint(keypoints),
            "calibration": file_fingerprint(session.calibration_path),
            "offsets": value_fingerprint(session.sync.camera_offsets),
            "overrides": value_fingerprint(session.extra.get("overrides")),
        }
    if stage == "filter":
        return {"keypoints3d": file_fingerprint(result_path(root, "triangulate"))}
    if stage == "fit":
        return {"filtered": file_fingerprint(result_path(root, "filter"))}
    if stage == "ik":
        return {
            "fit": file_fingerprint(result_path(root, "fit")),
            "midi": file_fingerprint(session.midi_path),
            "midi_offset": value_fingerprint(session.sync.midi_offset_s),
        }
    raise ValueError(f"unknown stage {stage!r}")


def stage_parameters(capture: Capture, stage: str) -> dict[str, Any]:
    """The settings ``stage`` runs with by default (what its record holds)."""
    if stage == "sync":
        from pipeline.reconstruction.sync import SyncOptions

        return SyncOptions().to_json_dict()
    if stage == "filter":
        from pipeline.reconstruction.filtering import filter_parameters

        return filter_parameters(capture.session.fps)
    if stage == "fit":
        from pipeline.reconstruction.fitting import FitOptions

        return FitOptions().as_dict()
    if stage == "ik":
        return dict(IK_PARAMETERS)
    return {}


# The IK stage's settings (appendix A.2): the record holds them, so a change makes it stale.
IK_PARAMETERS = {"max_move_m": 0.01, "smooth_lambda": 0.0005, "iterations": 100, "passes": 2}


def stage_status(capture: Capture, stage: str) -> str:
    """``"missing"`` (never ran), ``"stale"`` (its inputs or settings changed) or ``"fresh"``."""
    root = capture.session.root
    if not result_path(root, stage).exists():
        return "missing"
    inputs = stage_inputs(capture, stage)
    parameters = stage_parameters(capture, stage)
    return "stale" if is_stale(root, stage, inputs, parameters) else "fresh"


# ----------------------------------------------------------------------------------------------
# The stages: each returns (status, lines) and records what it ran on.


def _sync(context: _Context, progress: Progress) -> tuple[str, list[str]]:
    from pipeline.reconstruction.sync import (
        SyncOptions,
        sync_session,
        synced_offsets,
        unsynced_lines,
        write_sync_result,
    )

    session = context.capture.session
    if not _has_videos(context.capture):
        problems, notes = _kept_offsets_check(context.capture)
        context.sync_problems = problems
        return "kept", [
            "no videos, so no audio to synchronise from: kept the session's offsets",
            *notes,
        ]
    inputs = stage_inputs(context.capture, "sync")
    options = SyncOptions()
    parameters = options.to_json_dict()
    if _fresh(context, "sync", inputs, parameters):
        _sync_problems(context)
        return "up to date", []
    result = sync_session(context.capture, options=options, progress=progress)
    write_sync_result(context.root, result)
    session.sync = synced_offsets(result, session.sync)
    save_session(session)
    write_record(context.root, "sync", inputs, parameters)
    context.reload()
    context.sync_problems = unsynced_lines(result, str(session.json_path))
    return "ran", _sync_lines(result)


def _has_videos(capture: Capture) -> bool:
    session = capture.session
    return any(session.video_path(c) for c in session.cameras)


def _kept_offsets_check(capture: Capture) -> tuple[list[str], list[str]]:
    """Without audio, the session's offsets checked against its keypoints."""
    from pipeline.reconstruction.sync import SyncInputs, check_kept_offsets, session_keypoints

    keypoints = session_keypoints(capture)
    if keypoints is None:
        return [], []
    return check_kept_offsets(SyncInputs.of(capture, keypoints))


def _sync_problems(context: _Context) -> list[str]:
    """The unsynced cameras' lines: from the sync result, or from the keypoints' check of a
    session without videos (computed once per run)."""
    from pipeline.reconstruction.sync import read_sync_result, unsynced_lines

    if context.sync_problems is None:
        capture = context.capture
        if not _has_videos(capture):
            context.sync_problems = _kept_offsets_check(capture)[0]
        elif result_path(context.root, "sync").is_file():
            result = read_sync_result(context.root)
            context.sync_problems = unsynced_lines(result, str(capture.session.json_path))
        else:
            context.sync_problems = [
                "the session has videos but was never synced: run the sync stage, or process "
                "with --keep-sync to use its offsets as they are"
            ]
    return context.sync_problems


def _check_sync(context: _Context) -> None:
    """Refuse to triangulate on offsets that could not be trusted (unless ``keep_sync``)."""
    from pipeline.reconstruction.sync import UnsyncedError

    if context.keep_sync:
        return
    problems = _sync_problems(context)
    if problems:
        raise UnsyncedError(context.capture.session.json_path, problems)


def _sync_lines(result) -> list[str]:
    lines = []
    for name, camera in result.cameras.items():
        text = f"{name}: {camera.offset_frames:+.3f} frames, {camera.method}"
        if camera.synced:
            text += f", confidence {camera.confidence:.2f}"
            others = _estimates_text(camera)
            text += f" ({others})" if others else ""
        else:
            text += f": NOT SYNCED, the session's offset stays ({camera.reason})"
        if camera.synced and camera.reason:
            text += f"; {camera.reason}"
        lines.append(text)
    midi = result.midi
    text = f"MIDI offset {midi.offset_s * 1000:+.1f} ms"
    if midi.method == "kept":
        text += f", kept the session's ({midi.reason})"
    else:
        text += f", {midi.matched_notes} of {midi.midi_notes} notes matched within 16 ms"
    lines.append(text)
    return lines


def _triangulate(context: _Context, progress: Progress) -> tuple[str, list[str]]:
    from pipeline.reconstruction.triangulation import run_triangulation, write_keypoints3d

    inputs = stage_inputs(context.capture, "triangulate")
    if _fresh(context, "triangulate", inputs, {}):
        return "up to date", []
    _check_sync(context)
    keypoints = context.keypoints
    if keypoints is None:
        keypoints = _load_keypoints(context.capture)
    result = run_triangulation(context.capture, keypoints, progress=progress)
    write_keypoints3d(context.root, result)
    write_record(context.root, "triangulate", inputs, {})
    return "ran", _triangulation_lines(result)


def _load_keypoints(capture: Capture):
    """The session's ``keypoints2d.npz``, checked against its cameras (``InputError`` if not)."""
    from pipeline.data.keypoints2d import load_keypoints2d

    session = capture.session
    if session.keypoints2d_path is None:
        raise InputError(session.json_path, "'keypoints2d' is not set: run detection first")
    keypoints = load_keypoints2d(session.keypoints2d_path, session.cameras)
    reference = session.cameras[0]
    if keypoints[reference].frame_count == 0:
        raise InputError(
            session.keypoints2d_path,
            f"the reference camera {reference} has no frames: the session has no timeline",
        )
    return keypoints


def _estimates_text(camera) -> str:
    """The other estimates of a synced camera, as ``midi +10.06, keypoints +10.02``."""
    shown = [
        f"{e.source} {e.offset_frames:+.2f}" + ("" if e.trusted else " untrusted")
        for e in camera.estimates
        if e.source != camera.method and e.offset_frames is not None
    ]
    return ", ".join(shown)


def _triangulation_lines(result) -> list[str]:
    xyz = np.asarray(result.xyz)
    inliers = np.asarray(result.inliers)
    error = np.asarray(result.reproj_error)
    detected = np.isfinite(error)
    lines = [
        f"{np.isfinite(xyz[..., 0]).mean():.1%} of joints triangulated, "
        f"{inliers[detected].mean():.1%} of detections used as inliers, median "
        f"reprojection error {np.nanmedian(np.where(inliers, error, np.nan)):.2f} px"
    ]
    lines += list(getattr(result, "warnings", ()) or ())
    return lines


def _filter(context: _Context, progress: Progress) -> tuple[str, list[str]]:
    from pipeline.reconstruction.filtering import run_filter, write_filtered

    _need(context, "triangulate")
    inputs = stage_inputs(context.capture, "filter")
    parameters = stage_parameters(context.capture, "filter")
    if _fresh(context, "filter", inputs, parameters):
        return "up to date", []
    result = run_filter(context.root, fps=context.capture.session.fps, progress=progress)
    write_filtered(context.root, result)
    write_record(context.root, "filter", inputs, result.parameters)
    return "ran", [
        f"Butterworth order {result.order}, cutoff {result.cutoff_hz:g} Hz, gaps up to "
        f"{result.max_gap_frames} frames bridged"
    ]


def _fit(context: _Context, progress: Progress) -> tuple[str, list[str]]:
    from pipeline.reconstruction.fitting import run_fit, write_fit

    _need(context, "filter")
    inputs = stage_inputs(context.capture, "fit")
    parameters = stage_parameters(context.capture, "fit")
    if _fresh(context, "fit", inputs, parameters):
        return "up to date", []
    result = run_fit(context.root, progress=progress)
    write_fit(context.root, result)
    write_record(context.root, "fit", inputs, result.parameters)
    return "ran", list(getattr(result, "summary_lines", lambda: [])())


def _ik(context: _Context, progress: Progress) -> tuple[str, list[str]]:
    from pipeline.reconstruction.midi_ik import read_fit, run_ik, write_ik

    session = context.capture.session
    _need(context, "fit")
    inputs = stage_inputs(context.capture, "ik")
    if _fresh(context, "ik", inputs, IK_PARAMETERS):
        return "up to date", []
    notes = context.capture.performance.notes
    notes = notes[notes.on_keyboard].shifted(session.sync.midi_offset_s)
    fit = read_fit(result_path(context.root, "fit"))
    frames = len(fit["joints"])
    inside = (notes.offset_s > 0) & (notes.onset_s < frames / session.fps)
    if not np.any(inside):
        return "kept", [
            f"{session.midi}: no notes in the captured span "
            f"(0 to {frames / session.fps:.1f} s with the MIDI offset "
            f"{session.sync.midi_offset_s:+.3f} s): IK skipped"
        ]
    result = run_ik(fit, notes, session.fps, progress=progress, **IK_PARAMETERS)
    write_ik(context.root, result)
    write_record(context.root, "ik", inputs, IK_PARAMETERS)
    return "ran", list(getattr(result, "summary_lines", lambda: [])())


def _need(context: _Context, stage: str) -> None:
    """Refuse to go on without an earlier stage's result."""
    path = result_path(context.root, stage)
    if not path.is_file():
        raise InputError(path, f"missing: run the {stage} stage first")


_RUNNERS: dict[str, Callable[[_Context, Progress], tuple[str, list[str]]]] = {
    "sync": _sync,
    "triangulate": _triangulate,
    "filter": _filter,
    "fit": _fit,
    "ik": _ik,
}


def describe(outcomes: Sequence[StageOutcome]) -> list[str]:
    """Lines for a terminal: one per stage, then its details indented."""
    lines: list[str] = []
    for outcome in outcomes:
        lines.append(f"{outcome.stage}: {outcome.status} ({outcome.seconds:.1f} s)")
        lines += [f"  {line}" for line in outcome.lines]
    return lines


def summary(outcomes: Sequence[StageOutcome]) -> dict[str, Any]:
    return {o.stage: {"status": o.status, "seconds": o.seconds} for o in outcomes}
