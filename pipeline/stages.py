"""The stage registry: every stage that ``process`` runs on a session, declared once.

A :class:`Stage` says what the stage reads (the fingerprints of its inputs), what it writes (one
file under ``results/``), the settings its record holds, how it runs, and how the application
shows it (its Pipeline menu entry, the array of its result that holds hand motion).
``main.py process``, the staleness report (``process --status``, the window's status bar), the
application's Pipeline menu and its session data all read :data:`STAGES`; a new stage is one
:meth:`StageRegistry.register` call.

Stages run in registration order. Each computes everything before writing, so a cancelled or
failed stage leaves the session as it was; :func:`pipeline.process.process_session` skips a stage
whose record matches its inputs and settings, and writes the record after a stage ran.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress
from pipeline.data.capture import Capture, load_capture
from pipeline.data.layout import (
    FILTERED_FILE,
    FIT_FILE,
    IK_FILE,
    KEYPOINTS3D_FILE,
    REGISTRATION_FILE,
    SYNC_FILE,
    results_file,
)
from pipeline.data.results import file_fingerprint, is_stale, value_fingerprint
from pipeline.data.session import SyncOffsets


class Outcome(StrEnum):
    """What one stage did in a run."""

    RAN = "ran"
    UP_TO_DATE = "up to date"
    #: Nothing to compute (no videos to sync, no notes to refine on): the session stays.
    KEPT = "kept"


class Freshness(StrEnum):
    """A stage's result against the session as it is now."""

    MISSING = "missing"
    #: Its inputs or settings changed since it ran (or the file is not the one it wrote).
    STALE = "stale"
    FRESH = "fresh"


class StageResult(Protocol):
    """What a stage's computation returns: its figures, as lines for a terminal."""

    def summary_lines(self) -> list[str]: ...


@dataclass
class StageContext:
    """One ``process`` run on a session, as the stages see it.

    Attributes
    ----------
    capture
        The session as it is being processed (reloaded after a stage changes ``session.json``).
    keep_sync
        Triangulate even where sync could not trust an offset.
    sync_problems
        One line per camera whose offset could not be trusted (``None``: not checked yet).
    cache
        What one stage loaded for another in the same run (the 2D keypoints).
    """

    capture: Capture
    keep_sync: bool = False
    sync_problems: list[str] | None = None
    cache: dict[str, Any] = field(default_factory=dict)

    @property
    def root(self) -> Path:
        return self.capture.session.root

    def reload(self) -> None:
        self.capture = load_capture(self.capture.session.json_path)


@dataclass(frozen=True)
class StageReport:
    """What a stage's run did: ``outcome``, lines for the user, and the settings it ran with
    (``None``: the declared ones) for its record."""

    outcome: Outcome
    lines: tuple[str, ...] = ()
    parameters: dict[str, Any] | None = None
    #: The run changed ``session.json`` in a way its own inputs read (the register stage sets
    #: the ``units`` it was asked about): its record takes the inputs as they are after it.
    changed_inputs: bool = False


def _no_parameters(_capture: Capture) -> dict[str, Any]:
    return {}


@dataclass(frozen=True)
class Stage:
    """One stage, declared once.

    Attributes
    ----------
    name
        What ``--stages`` and the records call it.
    result_file
        The file it writes under ``results/``.
    inputs
        ``capture -> {name: fingerprint}`` of what it reads (``"missing"`` for an absent file).
    run
        ``(context, progress) -> StageReport``; it writes the result file (atomically) and
        nothing else of the session unless its outcome says so.
    parameters
        ``capture -> settings`` its record holds: a change makes the result stale.
    needs
        The stage whose result it reads (refused, in one line, while that is missing).
    skip
        ``context -> StageReport | None``: a verdict without running and without looking at the
        record (sync without videos keeps the session's offsets), or ``None`` to go on.
    prepare
        ``context -> None``, called before any stage of the run writes: it refuses bad input
        early (the 2D keypoints are checked before sync changes the session).
    menu
        The application's Pipeline menu entry (``None``: not in the menu).
    motion_key
        The array of its result that holds ``(F, 2, 21, 3)`` joints in metres, when it does:
        the application shows the latest such stage's motion.
    hand_model
        Its result holds the hand model's parameters too (the views skin meshes with them).
    summary
        One line for ``--help`` and the documentation.
    """

    name: str
    result_file: str
    inputs: Callable[[Capture], dict[str, str]]
    run: Callable[[StageContext, Progress], StageReport]
    parameters: Callable[[Capture], dict[str, Any]] = _no_parameters
    needs: str | None = None
    skip: Callable[[StageContext], StageReport | None] | None = None
    prepare: Callable[[StageContext], None] | None = None
    menu: str | None = None
    motion_key: str | None = None
    hand_model: bool = False
    summary: str = ""

    def result_path(self, session_root: str | Path) -> Path:
        return results_file(session_root, self.result_file)

    def freshness(self, capture: Capture) -> Freshness:
        """Whether its result exists and matches the session as it is now."""
        root = capture.session.root
        result = self.result_path(root)
        if not result.exists():
            return Freshness.MISSING
        stale = is_stale(root, self.name, result, self.inputs(capture), self.parameters(capture))
        return Freshness.STALE if stale else Freshness.FRESH


class StageRegistry:
    """The stages in the order they run."""

    def __init__(self) -> None:
        self._stages: dict[str, Stage] = {}

    def register(self, stage: Stage) -> Stage:
        """Add ``stage`` after the others (its ``needs`` must be registered already)."""
        if stage.name in self._stages:
            raise ValueError(f"stage {stage.name!r} is registered already")
        if stage.needs is not None and stage.needs not in self._stages:
            raise ValueError(f"stage {stage.name!r} needs {stage.needs!r}, which is not registered")
        self._stages[stage.name] = stage
        return stage

    def unregister(self, name: str) -> None:
        del self._stages[name]

    def __getitem__(self, name: str) -> Stage:
        return self._stages[name]

    def __contains__(self, name: object) -> bool:
        return name in self._stages

    def __iter__(self) -> Iterator[Stage]:
        return iter(list(self._stages.values()))

    def __len__(self) -> int:
        return len(self._stages)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._stages)

    def parse(self, text: str) -> list[str]:
        """``"sync,triangulate"`` -> the stages in running order; unknown names are refused."""
        names = [name.strip() for name in text.split(",") if name.strip()]
        unknown = [name for name in names if name not in self._stages]
        if unknown or not names:
            raise InputError(
                None,
                f"unknown stage {', '.join(unknown) or '(none)'}: "
                f"choose from {', '.join(self._stages)}",
            )
        return [name for name in self._stages if name in names]

    def freshness(self, capture: Capture) -> dict[str, Freshness]:
        """Every stage's :class:`Freshness` for ``capture`` as it is now."""
        return {stage.name: stage.freshness(capture) for stage in self}

    def motion_stages(self) -> list[Stage]:
        """The stages whose result holds hand motion, latest first (the best motion first)."""
        return [stage for stage in reversed(list(self)) if stage.motion_key is not None]


#: The registry ``process``, the command line and the application use.
STAGES = StageRegistry()


def require_result(context: StageContext, stage: str) -> Path:
    """The result of an earlier ``stage``, refused in one line while it is missing."""
    path = STAGES[stage].result_path(context.root)
    if not path.is_file():
        raise InputError(path, f"missing: run the {stage} stage first")
    return path


# ----------------------------------------------------------------------------------------------
# sync


def sync_inputs(capture: Capture) -> dict[str, str]:
    session = capture.session
    videos = [session.video_path(c) for c in session.cameras if session.video_path(c)]
    inputs = {str(p.name): file_fingerprint(p) for p in videos}
    inputs["midi"] = file_fingerprint(session.midi_path)
    inputs["calibration"] = file_fingerprint(session.calibration_path)
    inputs["piano_frame"] = value_fingerprint(_piano_frame_state(capture))
    return inputs


def _piano_frame_state(capture: Capture) -> list[Any]:
    """What of the piano frame sync's travel-time correction depends on: the unit, and whether
    (and how) the keyboard was registered. Registering moves the sound source from wherever the
    board's frame put it to the keys, so sync runs again; a refinement by millimetres does not
    matter to it (0.003 ms a millimetre) and does not."""
    session = capture.session
    return [session.units or "m", session.piano_pose is not None, session.piano_registration]


def sync_parameters(_capture: Capture) -> dict[str, Any]:
    from pipeline.reconstruction.sync import SyncOptions

    return SyncOptions().to_json_dict()


@dataclass(frozen=True)
class SyncRun:
    """Sync's result, written with its record, and the session's offsets with its values.

    ``session.json`` is not written: ``process`` saves ``offsets``, the application applies them
    as one undoable command.
    """

    result: Any  # pipeline.reconstruction.sync.SyncResult
    offsets: SyncOffsets

    def summary_lines(self) -> list[str]:
        return self.result.summary_lines()


def run_sync(capture: Capture, progress: Progress) -> SyncRun:
    """Sync ``capture`` from its videos' audio (and MIDI, keypoints) and record the result."""
    from pipeline.data.results import write_record
    from pipeline.reconstruction.sync import sync_session, synced_offsets, write_sync_result

    session = capture.session
    if not has_videos(capture):
        raise InputError(session.json_path, "no videos: there is no audio to sync from")
    inputs = sync_inputs(capture)
    result = sync_session(capture, progress=progress)
    path = write_sync_result(session.root, result)
    write_record(session.root, "sync", path, inputs, sync_parameters(capture))
    return SyncRun(result, synced_offsets(result, session.sync))


def has_videos(capture: Capture) -> bool:
    session = capture.session
    return any(session.video_path(c) for c in session.cameras)


def _sync_without_videos(context: StageContext) -> StageReport | None:
    if has_videos(context.capture):
        return None
    problems, notes = _kept_offsets_check(context.capture)
    context.sync_problems = problems
    lines = ("no videos, so no audio to synchronise from: kept the session's offsets", *notes)
    return StageReport(Outcome.KEPT, lines)


def _run_sync_stage(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.data.session import save_session
    from pipeline.reconstruction.sync import unsynced_lines

    run = run_sync(context.capture, progress)
    session = context.capture.session
    session.sync = run.offsets
    save_session(session)
    context.reload()
    context.sync_problems = unsynced_lines(run.result, str(session.json_path))
    return StageReport(Outcome.RAN, tuple(run.summary_lines()))


def _kept_offsets_check(capture: Capture) -> tuple[list[str], list[str]]:
    """Without audio, the session's offsets checked against its keypoints."""
    from pipeline.reconstruction.sync import SyncInputs, check_kept_offsets, session_keypoints

    keypoints = session_keypoints(capture)
    if keypoints is None:
        return [], []
    return check_kept_offsets(SyncInputs.of(capture, keypoints))


def sync_problems(context: StageContext) -> list[str]:
    """The unsynced cameras' lines: from the sync result, or from the keypoints' check of a
    session without videos (computed once per run)."""
    from pipeline.reconstruction.sync import read_sync_result, unsynced_lines

    if context.sync_problems is None:
        capture = context.capture
        if not has_videos(capture):
            context.sync_problems = _kept_offsets_check(capture)[0]
        elif STAGES["sync"].result_path(context.root).is_file():
            result = read_sync_result(context.root)
            context.sync_problems = unsynced_lines(result, str(capture.session.json_path))
        else:
            context.sync_problems = [
                "the session has videos but was never synced: run the sync stage, or process "
                "with --keep-sync to use its offsets as they are"
            ]
    return context.sync_problems


# ----------------------------------------------------------------------------------------------
# register


def _detection_inputs(capture: Capture) -> dict[str, str]:
    """What any stage that triangulates reads: the 2D keypoints, the cameras, the offsets."""
    session = capture.session
    keypoints = session.keypoints2d_path
    return {
        "keypoints2d": "missing" if keypoints is None else file_fingerprint(keypoints),
        "calibration": file_fingerprint(session.calibration_path),
        "offsets": value_fingerprint(session.sync.camera_offsets),
    }


def register_inputs(capture: Capture) -> dict[str, str]:
    session = capture.session
    return {
        **_detection_inputs(capture),
        "midi": file_fingerprint(session.midi_path),
        "midi_offset": value_fingerprint(session.sync.midi_offset_s),
        "units": value_fingerprint(session.units),
        "registration": value_fingerprint(session.piano_registration),
    }


def register_parameters(_capture: Capture) -> dict[str, Any]:
    from pipeline.reconstruction.registration import RegistrationOptions

    return RegistrationOptions().to_json_dict()


def _keep_manual_pose(context: StageContext) -> StageReport | None:
    if context.capture.session.piano_registration != "manual":
        return None
    return StageReport(Outcome.KEPT, ("the piano's pose was set by hand: kept",))


def _run_register(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.data.session import pose_rows, save_session
    from pipeline.reconstruction.registration import (
        RegistrationError,
        register_capture,
        write_registration,
    )
    from pipeline.reconstruction.sync import UnsyncedError

    if not context.keep_sync and sync_problems(context):
        raise UnsyncedError(context.capture.session.json_path, context.sync_problems)
    keypoints = context.cache.get("keypoints2d") or load_keypoints(context.capture)
    context.cache["keypoints2d"] = keypoints
    try:
        registration = register_capture(context.capture, keypoints, progress=progress)
    except RegistrationError as failed:
        # Reported, not used: the later stages go on in the session's frame as it is (a short
        # take, or detections too poor to find the keys, say nothing against it); a unit told
        # from the hands holds without the pose.
        lines = [f"{failed}; kept the session's piano frame"]
        session = context.capture.session
        if failed.units is not None and failed.units.units != (session.units or "m"):
            session.units = failed.units.units
            save_session(session)
            context.reload()
            lines.insert(0, failed.units.line(session.calibration))
        return StageReport(Outcome.KEPT, tuple(lines))
    write_registration(context.root, registration)
    session = context.capture.session
    lines = [registration.units.line(session.calibration), *registration.summary_lines()]
    if registration.units.units != "m" or session.units is not None:
        session.units = registration.units.units
    if registration.kept_identity:
        session.piano_pose, session.piano_registration = None, None
    else:
        session.piano_pose = pose_rows(registration.world_to_piano)
        session.piano_registration = "auto"
    save_session(session)
    context.reload()
    return StageReport(Outcome.RAN, tuple(lines), changed_inputs=True)


# ----------------------------------------------------------------------------------------------
# triangulate


def triangulate_inputs(capture: Capture) -> dict[str, str]:
    session = capture.session
    inputs = {
        **_detection_inputs(capture),
        "overrides": value_fingerprint(session.extra.get("overrides")),
        "piano_frame": value_fingerprint([session.units, session.piano_pose]),
        "detector_profile": _detector_profile_input(session),
    }
    if inputs["detector_profile"] != "none":  # the pressing fingertips come from the MIDI
        inputs["midi"] = file_fingerprint(session.midi_path)
        inputs["midi_offset"] = value_fingerprint(session.sync.midi_offset_s)
    return inputs


def _detector_profile_input(session) -> str:
    """The detector profile the triangulation applies, by content ("none" without one)."""
    from pipeline.data.detector_sources import profile_path

    path = profile_path(session)
    if path is None:
        return "none"
    try:
        return value_fingerprint(path.read_text(encoding="utf-8"))
    except OSError:
        return "missing"


def load_keypoints(capture: Capture):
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


def _prepare_triangulate(context: StageContext) -> None:
    if "keypoints2d" not in context.cache:  # the register stage and triangulation share them
        context.cache["keypoints2d"] = load_keypoints(context.capture)


def _run_triangulate(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.reconstruction.sync import UnsyncedError
    from pipeline.reconstruction.triangulation import run_triangulation, write_keypoints3d

    if not context.keep_sync and sync_problems(context):
        raise UnsyncedError(context.capture.session.json_path, context.sync_problems)
    keypoints = context.cache.pop("keypoints2d", None) or load_keypoints(context.capture)
    result = run_triangulation(context.capture, keypoints, progress=progress)
    write_keypoints3d(context.root, result)
    return StageReport(Outcome.RAN, tuple(result.summary_lines()))


# ----------------------------------------------------------------------------------------------
# filter, fit, ik


def _result_input(stage: str, key: str) -> Callable[[Capture], dict[str, str]]:
    """Inputs of a stage that reads one earlier stage's result alone."""

    def inputs(capture: Capture) -> dict[str, str]:
        return {key: file_fingerprint(STAGES[stage].result_path(capture.session.root))}

    return inputs


def filter_parameters(capture: Capture) -> dict[str, Any]:
    from pipeline.reconstruction.filtering import filter_parameters as parameters

    return parameters(capture.session.fps)


def _run_filter(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.reconstruction.filtering import run_filter, write_filtered

    result = run_filter(context.root, fps=context.capture.session.fps, progress=progress)
    write_filtered(context.root, result)
    return StageReport(Outcome.RAN, tuple(result.summary_lines()), result.parameters)


def fit_parameters(_capture: Capture) -> dict[str, Any]:
    from pipeline.reconstruction.fitting import FitOptions

    return FitOptions().as_dict()


def _run_fit(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.reconstruction.fitting import run_fit, write_fit

    result = run_fit(context.root, progress=progress)
    write_fit(context.root, result)
    return StageReport(Outcome.RAN, tuple(result.summary_lines()), result.parameters)


#: The IK stage's settings (appendix A.2): the record holds them, so a change makes it stale.
IK_PARAMETERS = {"max_move_m": 0.01, "smooth_lambda": 0.0005, "iterations": 100, "passes": 2}


def ik_parameters(capture: Capture) -> dict[str, Any]:
    """The IK stage's settings: :data:`IK_PARAMETERS`, with the fingertips' move limit raised
    to the detector profile's ``pressing_reach_m`` where the session has one (a detector that
    misplaces pressing fingertips by centimetres leaves the MIDI that much to correct; the
    paper's 1 cm is for keypoints that do not)."""
    from pipeline.data.detector_sources import session_profile

    parameters = dict(IK_PARAMETERS)
    try:
        profile = session_profile(capture.session)
    except InputError:
        profile = None  # the triangulate stage says why
    if profile is not None and profile.pressing_reach_m is not None:
        parameters["max_move_m"] = round(max(parameters["max_move_m"], profile.pressing_reach_m), 4)
    return parameters


def ik_inputs(capture: Capture) -> dict[str, str]:
    session = capture.session
    return {
        "fit": file_fingerprint(STAGES["fit"].result_path(session.root)),
        "midi": file_fingerprint(session.midi_path),
        "midi_offset": value_fingerprint(session.sync.midi_offset_s),
    }


def _run_ik(context: StageContext, progress: Progress) -> StageReport:
    from pipeline.data.fit_results import read_fit
    from pipeline.reconstruction.midi_ik import run_ik, write_ik

    session = context.capture.session
    notes = context.capture.performance.notes
    notes = notes[notes.on_keyboard].shifted(session.sync.midi_offset_s)
    fit = read_fit(STAGES["fit"].result_path(context.root))
    frames = len(fit["joints"])
    inside = (notes.offset_s > 0) & (notes.onset_s < frames / session.fps)
    if not np.any(inside):
        return StageReport(
            Outcome.KEPT,
            (
                f"{session.midi}: no notes in the captured span "
                f"(0 to {frames / session.fps:.1f} s with the MIDI offset "
                f"{session.sync.midi_offset_s:+.3f} s): IK skipped",
            ),
        )
    result = run_ik(fit, notes, session.fps, progress=progress, **ik_parameters(context.capture))
    write_ik(context.root, result)
    return StageReport(Outcome.RAN, tuple(result.summary_lines()))


STAGES.register(
    Stage(
        "sync",
        SYNC_FILE,
        sync_inputs,
        _run_sync_stage,
        sync_parameters,
        skip=_sync_without_videos,
        summary="camera and MIDI offsets from the videos' audio, the MIDI and the keypoints",
    )
)
STAGES.register(
    Stage(
        "register",
        REGISTRATION_FILE,
        register_inputs,
        _run_register,
        register_parameters,
        skip=_keep_manual_pose,
        prepare=_prepare_triangulate,
        menu="Register Piano",
        summary="the calibration's unit and the keyboard's pose in its world, from the onsets",
    )
)
STAGES.register(
    Stage(
        "triangulate",
        KEYPOINTS3D_FILE,
        triangulate_inputs,
        _run_triangulate,
        prepare=_prepare_triangulate,
        menu="Triangulate",
        motion_key="xyz",
        summary="DLT + RANSAC 3D joints from the 2D keypoints",
    )
)
STAGES.register(
    Stage(
        "filter",
        FILTERED_FILE,
        _result_input("triangulate", "keypoints3d"),
        _run_filter,
        filter_parameters,
        needs="triangulate",
        menu="Filter",
        motion_key="xyz",
        summary="Butterworth low-pass, spikes dropped, short gaps bridged",
    )
)
STAGES.register(
    Stage(
        "fit",
        FIT_FILE,
        _result_input("filter", "filtered"),
        _run_fit,
        fit_parameters,
        needs="filter",
        menu="Fit Hands",
        motion_key="joints",
        hand_model=True,
        summary="the hand model fitted to the filtered joints",
    )
)
STAGES.register(
    Stage(
        "ik",
        IK_FILE,
        ik_inputs,
        _run_ik,
        ik_parameters,
        needs="fit",
        menu="Refine with MIDI (IK)",
        motion_key="joints",
        hand_model=True,
        summary="fingertips moved onto the keys the MIDI holds (eq. 1-3)",
    )
)
