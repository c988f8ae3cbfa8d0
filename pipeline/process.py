"""``main.py process``: the registered stages in order, each skipped when it is up to date.

The stages (:data:`pipeline.stages.STAGES`) and what each reads and writes (under ``results/``):

=============  ==========================================  ================================
stage          reads                                       writes
=============  ==========================================  ================================
sync           the videos' audio, the MIDI                 ``sync.json``; ``session.json``
register       ``keypoints2d.npz``, calibration, the MIDI   ``registration.json``;
                                                           ``session.json``
triangulate    ``keypoints2d.npz``, calibration, offsets    ``keypoints3d.npz``
filter         ``keypoints3d.npz``                          ``filtered.npz``
fit            ``filtered.npz``                             ``fit.npz``
ik             ``fit.npz``, the MIDI, the MIDI offset       ``ik.npz``
=============  ==========================================  ================================

A stage may make an earlier one stale (the register stage moves the sound source that sync
corrects the cameras' offsets for): the run then goes back once to the earliest such stage.

A stage runs when its record (the fingerprints of its inputs and its parameters) differs from
now, or when asked to with ``force``; otherwise it is skipped. Each stage computes everything
before writing, so a cancelled or failed stage leaves the session as it was.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.data.capture import Capture, load_capture
from pipeline.data.results import is_stale, write_record
from pipeline.stages import (
    STAGES,
    Freshness,
    Outcome,
    Stage,
    StageContext,
    StageReport,
    require_result,
)


@dataclass(frozen=True)
class StageOutcome:
    """What one stage did in a run."""

    stage: str
    status: Outcome
    seconds: float
    lines: tuple[str, ...] = ()


def parse_stages(text: str) -> list[str]:
    """``"sync,triangulate"`` -> the stages in running order; unknown names are refused."""
    return STAGES.parse(text)


def process_session(
    path: str | os.PathLike[str],
    stages: Sequence[str] | None = None,
    *,
    force: bool = False,
    keep_sync: bool = False,
    progress: Progress | None = None,
    report: Callable[[StageOutcome], None] | None = None,
    capture: Capture | None = None,
    lock: bool = True,
    units: str | None = None,
) -> list[StageOutcome]:
    """Run ``stages`` (all registered ones by default; in running order) on the session at ``path``.

    ``capture``, when given, is the session as it is being edited (its offsets and overrides
    may differ from ``session.json``): the stages run on it instead of on the saved file.
    Cancelling (through ``progress``) raises :class:`~pipeline.core.progress.Cancelled` between
    writes: the stages that finished keep their results, the one running writes nothing.

    Triangulation is refused (:class:`~pipeline.reconstruction.sync.UnsyncedError`, one line per
    camera) while a camera's offset could not be trusted: the sync stage could not measure it,
    or, in a session without audio, the keypoints contradict it. ``keep_sync`` goes on with the
    session's offsets as they are.

    The session's write lock (:func:`~pipeline.data.session_lock.session_lock`) is held
    throughout, and the session is read under it, so a second writer waits for nothing stale;
    ``lock=False`` when the caller holds it already (the app's open document).

    ``units`` ("m", "cm", "mm") states the calibration's unit: it is saved in ``session.json``
    before the stages run (and the registration runs again when it changed).
    """
    from pipeline.data.session_lock import session_lock

    chosen = [stage for stage in STAGES if stages is None or stage.name in stages]
    run = (chosen, force, keep_sync, progress or no_progress(), report, capture, units)
    if not lock:
        return _process_locked(path, *run)
    with session_lock(path, "main.py process"):
        return _process_locked(path, *run)


def _process_locked(path, chosen: list[Stage], force, keep_sync, progress, report, capture, units):
    capture = load_capture(path) if capture is None else capture
    capture = _with_units(capture, units)
    check_videos(capture)
    context = StageContext(capture, keep_sync=keep_sync)
    for stage in chosen:
        if stage.prepare is not None:
            stage.prepare(context)  # bad input is refused before any stage writes
    outcomes = []
    index, went_back = 0, False
    while index < len(chosen):
        stage = chosen[index]
        part = progress.part(index / len(chosen), (index + 1) / len(chosen), stage.name)
        start = time.perf_counter()
        done = _run_stage(stage, context, force and not went_back, part)
        outcome = StageOutcome(stage.name, done.outcome, time.perf_counter() - start, done.lines)
        outcomes.append(outcome)
        if report is not None:
            report(outcome)
        back = _earliest_made_stale(chosen[:index], outcomes, context) if not went_back else None
        if done.outcome == Outcome.RAN and back is not None:
            index, went_back = back, True
            continue
        index += 1
    progress(1.0, "done")
    return outcomes


def _with_units(capture: Capture, units: str | None) -> Capture:
    """``capture`` with the stated ``units`` saved in its ``session.json`` (reloaded)."""
    from pipeline.data.session import save_session

    session = capture.session
    if units is None or units == session.units:
        return capture
    session.units = units
    save_session(session)
    return load_capture(session.json_path)


def _earliest_made_stale(earlier: list[Stage], outcomes, context: StageContext) -> int | None:
    """The first of the stages run before that the last one made stale (``None``: none)."""
    ran = {o.stage for o in outcomes if o.status in (Outcome.RAN, Outcome.UP_TO_DATE)}
    for position, stage in enumerate(earlier):
        if stage.name not in ran:
            continue
        inputs = stage.inputs(context.capture)
        parameters = stage.parameters(context.capture)
        if is_stale(context.root, stage.name, stage.result_path(context.root), inputs, parameters):
            return position
    return None


def _run_stage(stage: Stage, context: StageContext, force: bool, progress: Progress):
    """Run one stage unless it is up to date, and record what it ran on."""
    verdict = stage.skip(context) if stage.skip is not None else None
    if verdict is not None:
        return verdict
    if stage.needs is not None:
        require_result(context, stage.needs)
    inputs = stage.inputs(context.capture)
    parameters = stage.parameters(context.capture)
    result = stage.result_path(context.root)
    if not force and not is_stale(context.root, stage.name, result, inputs, parameters):
        return StageReport(Outcome.UP_TO_DATE)
    done = stage.run(context, progress)
    if done.changed_inputs:
        inputs = stage.inputs(context.capture)
    if done.outcome == Outcome.RAN:
        used = parameters if done.parameters is None else done.parameters
        write_record(context.root, stage.name, result, inputs, used)
    return done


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


def stage_status(capture: Capture, stage: str) -> Freshness:
    """Whether ``stage``'s result is missing, stale or fresh for ``capture`` as it is now."""
    return STAGES[stage].freshness(capture)


def status_lines(capture: Capture) -> list[str]:
    """The staleness report: one line per registered stage."""
    return [f"{name}: {freshness}" for name, freshness in STAGES.freshness(capture).items()]


def describe(outcomes: Sequence[StageOutcome]) -> list[str]:
    """Lines for a terminal: one per stage, then its details indented."""
    lines: list[str] = []
    for outcome in outcomes:
        lines.append(f"{outcome.stage}: {outcome.status} ({outcome.seconds:.1f} s)")
        lines += [f"  {line}" for line in outcome.lines]
    return lines


def summary(outcomes: Sequence[StageOutcome]) -> dict[str, Any]:
    return {o.stage: {"status": str(o.status), "seconds": o.seconds} for o in outcomes}
