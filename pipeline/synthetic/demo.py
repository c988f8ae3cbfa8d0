"""``main.py demo``: a synthetic capture session with known truth.

The virtual pianist plays a piece; calibrated cameras film it (each starting at its own
fractional frame, each hearing the piano with its own delay); a detector model turns the true
joints into noisy 2D keypoints with misses and outliers; the piano's MIDI recorder starts at its
own moment. Everything is written into a temporary folder beside ``out`` and moved into place at
the end, so an interrupted run leaves nothing half written.

Timeline of the written session (the contract's): common time 0 is the reference camera's first
frame. The motion is computed on that clock. Camera ``c``'s frame ``j`` shows common frame
``j - offset_c``; the MIDI file's time ``tau`` is common time ``tau + midi_offset_s``. The true
offsets go to ``ground_truth/sync.json``; ``session.json`` starts with zero offsets when there is
audio to synchronise from, and with the true ones when there is not (``--no-video``), as if they had
been set by hand.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_path, process_alive, replace_folder
from pipeline.core.errors import InputError
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys
from pipeline.core.midi import Notes, clip_pedals, cut_window, read_midi, write_midi
from pipeline.core.piano import GRAND, KEY_COUNT, key_under_point, press_depth
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rigid import invert_rigid, rigid_from
from pipeline.core.skeleton import FINGERTIPS, SIDES
from pipeline.data import detector_sources
from pipeline.data.calibration import METRES_PER_UNIT, Calibration, Camera, save_calibration
from pipeline.data.detector_profile import builtin_profile
from pipeline.data.keypoints2d import write_keypoints2d
from pipeline.data.layout import (
    CALIBRATION_FILE,
    GROUND_TRUTH_DIR,
    KEYPOINTS2D_FILE,
    MIDI_FILE,
    PLANTED_OUTLIERS_FILE,
    RESULTS_DIR,
    SESSION_FILE,
    TRUE_JOINTS_FILE,
    TRUE_REGISTRATION_FILE,
    TRUE_SYNC_FILE,
    ground_truth_file,
)
from pipeline.data.pieces import load_piece
from pipeline.data.session import FORMAT, VERSION, SyncOffsets, load_session, save_session
from pipeline.data.video import VideoWriter
from pipeline.reconstruction.evaluation import held_keys
from pipeline.synthetic.cameras import synthetic_calibration
from pipeline.synthetic.detections import DetectorNoise, detect, joints_at_video_frames
from pipeline.synthetic.pianist.performer import Performance3D, perform
from pipeline.synthetic.piano_sound import add_room, synthesize
from pipeline.synthetic.realistic_detections import (
    classify_hands,
    detect_realistic,
    planted_from_outcomes,
)

FPS = 59.94
LEAD_IN_S = 1.0
TAIL_S = 1.0
AUDIO_RATE = 48000
SPEED_OF_SOUND = 343.0


class ViewRenderer(Protocol):
    """Draws one camera's view (the application supplies a VTK implementation)."""

    def render(self, hand_verts: NDArray, key_dip_m: NDArray) -> NDArray[np.uint8]:
        """(H, W, 3) RGB image of hands at ``hand_verts`` (2, V, 3) with keys dipped (88,)."""

    def close(self) -> None: ...


RendererFactory = Callable[[Camera, list[NDArray[np.int64]], int], ViewRenderer]


#: The models that ``demo --detections`` takes: ``"realistic"`` draws what the built-in detector
#: does (:mod:`pipeline.synthetic.realistic_detections`, its measured profile), ``"noise"`` the
#: simpler noise model (:mod:`pipeline.synthetic.detections`).
DETECTION_MODELS = ("realistic", "noise")
#: The model ``demo`` uses unless told.
DEFAULT_DETECTIONS = "noise"
#: What ``demo --world`` takes.
WORLDS = ("piano", "board")
#: The unit of a ``--world board`` calibration, as anipose writes a board square's.
BOARD_UNITS = "mm"


@dataclass(frozen=True)
class DemoOptions:
    """What ``main.py demo`` takes (the contract's flags)."""

    piece: str | None = None
    seconds: float = 20.0
    seed: int = 0
    cameras: int = 5
    size: tuple[int, int] = (640, 360)
    noise_px: float = 2.0
    miss_rate: float = 0.05
    outlier_rate: float = 0.03
    #: The detections' model (:data:`DETECTION_MODELS`); ``noise_px``, ``miss_rate`` and
    #: ``outlier_rate`` are the ``"noise"`` model's.
    detections: str = DEFAULT_DETECTIONS
    #: Run the built-in detector on the rendered videos: its keypoints replace the model's.
    detect: bool = False
    video: bool = True
    #: ``"piano"``: the calibration's world is the piano frame, in metres; ``"board"``: as a lab
    #: calibrates with a board (a random rigid frame, in millimetres, the unit unstated), the
    #: true pose in ``ground_truth/registration.json``.
    world: str = "piano"

    def check(self) -> None:
        """Raise :class:`InputError` for values no session can be made from."""
        width, height = self.size
        problems = [
            (self.seconds > 0, f"--seconds must be positive (got {self.seconds:g})"),
            (2 <= self.cameras <= 16, f"--cameras must be 2..16 (got {self.cameras})"),
            (width >= 64 and height >= 64, f"--size must be at least 64x64 (got {width}x{height})"),
            (
                width % 2 == 0 and height % 2 == 0,
                f"--size must be even in both dimensions for H.264 (got {width}x{height})",
            ),
            (self.noise_px >= 0, "--noise-px must not be negative"),
            (0 <= self.miss_rate < 1, "--miss-rate must lie in [0, 1)"),
            (0 <= self.outlier_rate < 1, "--outlier-rate must lie in [0, 1)"),
            (self.seed >= 0, "--seed must not be negative"),
            (self.world in WORLDS, f"--world must be one of {', '.join(WORLDS)}"),
            (
                self.detections in DETECTION_MODELS,
                f"--detections must be one of {', '.join(DETECTION_MODELS)}",
            ),
            (
                self.video or not self.detect,
                "--detect runs the detector on the videos: it cannot be used with --no-video",
            ),
        ]
        for ok, problem in problems:
            if not ok:
                raise InputError(None, problem)


@dataclass(frozen=True)
class DemoReport:
    """What was written, with the generator's own key-press accuracy."""

    folder: Path
    frames: int
    notes: int
    f1_ground_truth: float | None
    warnings: tuple[str, ...]


def write_demo_session(
    out: str | os.PathLike[str],
    options: DemoOptions,
    *,
    make_renderer: RendererFactory | None = None,
    progress: Progress | None = None,
) -> DemoReport:
    """Write a synthetic capture session to the folder ``out``.

    ``make_renderer`` draws the videos; without it (or with ``options.video`` false) the session
    holds keypoints only. With ``options.detect`` the built-in detector's keypoints replace the
    model's, and ``ground_truth/outliers.npz`` marks its hands that are not the hand their label
    names (swapped, doubled, or no hand), judged against the truth.
    """
    options.check()
    if options.detect and make_renderer is None:
        raise InputError(None, "--detect needs the videos rendered: no renderer was given")
    progress = progress or no_progress()
    out = Path(out)
    _check_destination(out)
    rng = np.random.default_rng(options.seed)
    notes, hands, sustain, warnings = _performance(options, rng)
    frames = math.ceil((notes.end_s + TAIL_S) * FPS)
    times = np.arange(frames) / FPS
    progress(0.02, f"performing {len(notes)} notes")
    betas = _hand_shape(rng)
    motion = perform(
        notes,
        times,
        hands=hands,
        betas=betas,
        hand_scale=_hand_scale(betas),
        progress=progress.part(0.02, 0.3),
    )
    # The notes as played (rolled chords, early releases) are the performance's MIDI.
    notes = motion.notes
    warnings = (*warnings, *motion.articulation.warnings())
    calibration = _calibration_for(motion.poses.joints, options)
    offsets = _camera_offsets(calibration.names, rng)
    midi_offset_s = float(rng.uniform(0.25, 0.75))
    _remove_orphans(out)
    temporary = Path(
        tempfile.mkdtemp(prefix=f".{out.name}.", suffix=f"-{os.getpid()}", dir=out.parent)
    )
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o777 & ~umask)  # mkdtemp makes it private
    try:
        _write_all(
            temporary,
            options,
            notes,
            sustain,
            motion,
            calibration,
            offsets,
            midi_offset_s,
            rng,
            make_renderer,
            progress.part(0.0, 0.6 if options.detect else 1.0),
        )
        if options.detect:
            _detect_in_videos(temporary, motion, calibration, offsets, progress.part(0.6, 0.99))
        f1 = _f1_ground_truth(temporary, midi_offset_s)
        _write_marker(temporary)
        replace_folder(temporary, out)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    progress(1.0, "done")
    return DemoReport(
        folder=out, frames=frames, notes=len(notes), f1_ground_truth=f1, warnings=warnings
    )


#: Written by ``demo`` into every session it makes: the files it wrote, with their sizes and
#: modification times. A folder is demo's to replace only when it has this marker and holds
#: nothing else, all unchanged.
MARKER = ".furelise-demo.json"
#: Files another program may leave that do not make a folder the user's (the session lock).
_IGNORED = frozenset({".furelise.lock"})


def _check_destination(out: Path) -> None:
    """Refuse ``out`` unless it is new, empty, or a demo session exactly as demo wrote it."""
    if not out.parent.is_dir():
        raise InputError(out, f"cannot write the session: folder {out.parent} does not exist")
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if not os.access(out.parent, os.W_OK):  # said now, not after the performance is computed
        raise InputError(out, f"cannot write the session: folder {out.parent} is read-only")
    if not out.is_dir() or not any(out.iterdir()):
        return
    written = _marked_files(out)
    if written is None:
        raise InputError(
            out,
            "exists and is not empty, and demo did not write it (demo replaces only a "
            "session of its own): choose a new or empty folder",
        )
    foreign = [
        name
        for name, stamp in _files(out).items()
        if name not in _IGNORED and written.get(name) != stamp
    ]
    if foreign:
        shown = ", ".join(sorted(foreign)[:3]) + (", ..." if len(foreign) > 3 else "")
        raise InputError(
            out,
            f"holds {len(foreign)} file(s) demo did not write or that changed since "
            f"({shown}): remove them, or choose a new or empty folder",
        )
    from pipeline.data.session_lock import lock_holder

    holder = lock_holder(out)
    if holder is not None:
        raise InputError(out, f"is being written by {holder}: close it first")


def _files(folder: Path) -> dict[str, list[int]]:
    """Every file under ``folder`` (relative POSIX path) with its size and modification time."""
    stamps = {}
    for path in folder.rglob("*"):
        if path.is_file() and path.name != MARKER:
            status = path.stat()
            stamps[path.relative_to(folder).as_posix()] = [status.st_size, status.st_mtime_ns]
    return stamps


def _marked_files(folder: Path) -> dict[str, list[int]] | None:
    """The files demo recorded as written into ``folder``, or ``None`` without a valid marker."""
    try:
        data = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    files = data.get("files") if isinstance(data, dict) else None
    return files if isinstance(files, dict) else None


def _write_marker(folder: Path) -> None:
    text = json.dumps({"format": "furelise-demo-marker", "files": _files(folder)})
    (folder / MARKER).write_text(text, encoding="utf-8")


def _remove_orphans(out: Path) -> None:
    """The hidden folders of demo runs that were killed before they finished (their process
    is gone): removed before a new run writes beside them."""
    ours = re.compile(rf"^\.{re.escape(out.name)}\.(?:old|[a-z0-9_]{{8}})-(\d+)$")
    for path in out.parent.glob(f".{out.name}.*"):
        match = ours.match(path.name)
        if match and path.is_dir() and not process_alive(int(match.group(1))):
            shutil.rmtree(path, ignore_errors=True)


# ----------------------------------------------------------------------------------------------
# The performance


def _performance(options: DemoOptions, rng: np.random.Generator):
    """Notes (motion clock, first note at the lead-in), hands or None, pedal, warnings."""
    if options.piece is None:
        piece = load_piece()
        notes, hands, sustain = _humanize(piece.notes, piece.hands, piece.sustain, rng)
        warnings: tuple[str, ...] = ()
    else:
        performance = read_midi(options.piece)
        notes, hands, sustain = performance.notes, None, performance.sustain
        warnings = performance.warnings
        keep = notes.on_keyboard
        notes = notes[keep]
    if len(notes) == 0:
        raise InputError(options.piece, "has no notes on the 88 keys to perform")
    # The piece starts at its first note: a pedal pressed before it is down from that moment.
    start = float(notes.onset_s.min())
    keep, notes, sustain = cut_window(
        notes, sustain, start, start + options.seconds, shift_s=LEAD_IN_S - start
    )
    hands = None if hands is None else hands[keep]
    return notes, hands, sustain, warnings


def _humanize(notes: Notes, hands, sustain, rng: np.random.Generator):
    """A quantized score played by a person: onsets jitter, notes end a little early."""
    onset = notes.onset_s + rng.normal(0.0, 0.006, len(notes))
    onset = np.maximum(onset, 0.0)
    length = notes.offset_s - notes.onset_s
    articulated = np.maximum(0.82 * length, length - 0.035)
    velocity = np.clip(notes.velocity + rng.normal(0.0, 4.0, len(notes)), 20, 120)
    result = Notes(onset, onset + articulated, notes.pitch, velocity.round())
    order = np.lexsort((result.pitch, result.onset_s))
    return result[order], hands[order], sustain


def _hand_shape(rng: np.random.Generator) -> NDArray[np.float64]:
    """(2, 10): one person's hands (the same shape, mirrored by the model)."""
    beta = np.clip(rng.normal(0.0, 0.7, 10), -2.0, 2.0)
    return np.stack([beta, beta])


def _hand_scale(betas: NDArray[np.float64]) -> float:
    """Hand size relative to average, from the size and palm-width coefficients."""
    return float(1.0 + 0.05 * betas[1, 0] + 0.02 * betas[1, 1])


def _f1_ground_truth(folder: Path, midi_offset_s: float) -> float | None:
    """The true motion's key-press F1 from the session's files as written: the MIDI and the
    joints in ``ground_truth/``, as ``main.py evaluate`` reads them."""
    notes = read_midi(folder / MIDI_FILE).notes
    with np.load(folder / "ground_truth" / "joints3d.npz") as truth:
        joints = truth["xyz"]
    held = held_keys(notes, midi_offset_s, FPS, len(joints))
    return key_press_scores_during_notes(motion_pressed_keys(joints), held).f1


def _calibration_for(joints, options: DemoOptions) -> Calibration:
    """The rig framed on the region the hands cover."""
    x = joints[..., 0]
    low, high = float(np.percentile(x, 1)), float(np.percentile(x, 99))
    return synthetic_calibration(
        options.cameras,
        options.size,
        options.seed,
        focus_x=(low + high) / 2,
        span_m=high - low + 0.25,
    )


def _camera_offsets(names: list[str], rng: np.random.Generator) -> dict[str, float]:
    """Fractional start offsets (frames) of every camera against the reference."""
    offsets = {names[0]: 0.0}
    for name in names[1:]:
        offsets[name] = float(rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 14.0))
    return offsets


# ----------------------------------------------------------------------------------------------
# Writing


def _write_all(
    folder: Path,
    options: DemoOptions,
    notes: Notes,
    sustain,
    motion: Performance3D,
    calibration: Calibration,
    offsets: dict[str, float],
    midi_offset_s: float,
    rng,
    make_renderer: RendererFactory | None,
    progress: Progress,
) -> None:
    joints = motion.poses.joints
    frames = len(joints)
    frame_counts = {c: frames + math.ceil(offsets[c]) for c in calibration.names}
    with_video = options.video and make_renderer is not None
    (folder / "ground_truth").mkdir()
    _save_calibration_in_world(folder, calibration, options)
    midi_notes = notes.shifted(-midi_offset_s)
    # MIDI time starts at 0 (the recorder's start): presses before it are clipped there.
    midi_sustain = clip_pedals(sustain, midi_offset_s, frames / FPS, shift_s=-midi_offset_s)
    write_midi(folder / MIDI_FILE, midi_notes, sustain=midi_sustain, ticks_per_beat=3840)
    _write_detections(folder, options, joints, calibration, offsets, frame_counts, rng)
    _write_ground_truth(folder, motion, offsets, midi_offset_s)
    progress(0.35, "wrote keypoints and ground truth")
    if with_video:
        (folder / "videos").mkdir()
        audio = synthesize(
            notes.onset_s,
            notes.offset_s,
            notes.pitch,
            notes.velocity,
            rate=AUDIO_RATE,
            duration_s=frames / FPS + 1.0,
            sustain=[(p.onset_s, p.offset_s) for p in sustain],
            seed=options.seed,
        )
        _write_videos(
            folder,
            motion,
            calibration,
            offsets,
            frame_counts,
            audio,
            options,
            make_renderer,
            progress.part(0.35, 0.99),
        )
    _write_session_json(folder, calibration.names, offsets, midi_offset_s, with_video, options)


def _save_calibration_in_world(folder: Path, calibration: Calibration, options) -> None:
    """The calibration as the session holds it: in the piano frame, or in a board's frame in
    millimetres with the true pose beside the ground truth."""
    if options.world == "piano":
        save_calibration(folder / CALIBRATION_FILE, calibration)
        return
    piano_to_board = _board_frame(options.seed)
    scale = 1.0 / METRES_PER_UNIT[BOARD_UNITS]
    board = calibration.in_frame(piano_to_board).in_frame(np.eye(4), scale)
    save_calibration(folder / CALIBRATION_FILE, board)
    truth = {"world_to_piano": invert_rigid(piano_to_board).tolist(), "units": BOARD_UNITS}
    _write_json(ground_truth_file(folder, TRUE_REGISTRATION_FILE), truth)


def _board_frame(seed: int) -> NDArray[np.float64]:
    """``(4, 4)`` piano to board: any rotation, the board's origin within a metre of the keys.

    Its own random stream, so that the rest of the session is the same in either world."""
    rng = np.random.default_rng([seed, 0xB0A2D])
    axis = rng.normal(size=3)
    angle = rng.uniform(0.0, np.pi)
    rotation, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)
    return rigid_from(rotation.T, rng.uniform(-1.0, 1.0, 3))


def _write_detections(
    folder, options: DemoOptions, joints, calibration: Calibration, offsets, frame_counts, rng
) -> None:
    noise = DetectorNoise(
        noise_px=options.noise_px, miss_rate=options.miss_rate, outlier_rate=options.outlier_rate
    )
    profile = builtin_profile() if options.detections == "realistic" else None
    arrays, outliers = {}, {}
    for camera in calibration.cameras:
        seen = joints_at_video_frames(joints, offsets[camera.name], frame_counts[camera.name])
        if profile is None:
            detections = detect(seen, camera, noise, rng)
        else:
            detections = detect_realistic(seen, camera, profile, rng)
        arrays[f"{camera.name}/xy"] = detections.xy
        arrays[f"{camera.name}/score"] = detections.score
        outliers[camera.name] = detections.outlier
    _savez(folder / KEYPOINTS2D_FILE, arrays)
    _savez(ground_truth_file(folder, PLANTED_OUTLIERS_FILE), outliers)


def _detect_in_videos(
    folder: Path, motion: Performance3D, calibration: Calibration, offsets, progress: Progress
) -> None:
    """Replace the session's keypoints by the built-in detector's on its videos; mark as planted
    outliers the detected hands that are not the hand their label names."""
    from pipeline.data.capture import load_capture
    from pipeline.reconstruction.detect import run_detection

    arrays = run_detection(load_capture(folder), progress=progress)
    write_keypoints2d(folder / KEYPOINTS2D_FILE, arrays, calibration.names)
    outliers = {}
    for camera in calibration.cameras:
        xy = arrays[camera.name][0]
        seen = joints_at_video_frames(motion.poses.joints, offsets[camera.name], len(xy))
        outcomes = classify_hands(xy, camera.project(seen), camera.size)
        outliers[camera.name] = planted_from_outcomes(xy, outcomes)
    _savez(ground_truth_file(folder, PLANTED_OUTLIERS_FILE), outliers)


def _write_ground_truth(folder: Path, motion: Performance3D, offsets, midi_offset_s) -> None:
    truth = folder / GROUND_TRUTH_DIR
    _savez(truth / TRUE_JOINTS_FILE, {"xyz": motion.poses.joints.astype(np.float32)})
    _savez(
        truth / "motion.npz",
        {
            "dofs": motion.poses.dofs.astype(np.float32),
            "betas": motion.betas.astype(np.float32),
            "note_hand": motion.hands,
            "note_finger": motion.fingers,
        },
    )
    sync = {"camera_offsets": offsets, "midi_offset_s": midi_offset_s}
    _write_json(truth / TRUE_SYNC_FILE, sync)


def _write_session_json(folder: Path, cameras, offsets, midi_offset_s, with_video, options):
    known = not with_video  # without audio nothing can be synchronised: start from the truth
    data = {
        "format": FORMAT,
        "version": VERSION,
        "fps": FPS,
        "cameras": list(cameras),
        "videos": {c: f"videos/{c}.mp4" for c in cameras} if with_video else {},
        "midi": MIDI_FILE,
        "calibration": CALIBRATION_FILE,
        "keypoints2d": KEYPOINTS2D_FILE,
        "sync": {
            "camera_offsets": {c: (offsets[c] if known else 0.0) for c in cameras},
            "midi_offset_s": midi_offset_s if known else 0.0,
        },
        "name": "Synthetic capture" + ("" if options.piece else ": Für Elise"),
        "notes": _notes_text(options, with_video),
        "synthetic": {
            "seed": options.seed,
            "noise_px": options.noise_px,
            "miss_rate": options.miss_rate,
            "outlier_rate": options.outlier_rate,
            "detections": "detected" if options.detect else options.detections,
            "world": options.world,
        },
        "detectors": dict.fromkeys(cameras, _detector_source(options)),
    }
    _write_json(folder / SESSION_FILE, data)


def _detector_source(options: DemoOptions) -> str:
    """``session.json``'s ``detectors`` entry of every camera (:mod:`detector_sources`)."""
    if options.detect:
        return detector_sources.BUILTIN
    if options.detections == "realistic":
        return detector_sources.SYNTHETIC_REALISTIC
    return detector_sources.SYNTHETIC_NOISE


def _notes_text(options: DemoOptions, with_video: bool) -> str:
    piece = Path(options.piece).name if options.piece else "the built-in piece (Für Elise)"
    sync = (
        "Sync offsets start at zero: python main.py process finds them from the audio."
        if with_video
        else "Keypoints only (no video or audio): sync offsets are the true ones."
    )
    return (
        f"Synthetic capture of {piece}, {options.seconds:g} s, seed {options.seed}, "
        f"{options.cameras} cameras at {options.size[0]}x{options.size[1]}. {sync}"
    )


def _write_videos(
    folder: Path,
    motion: Performance3D,
    calibration: Calibration,
    offsets,
    frame_counts,
    audio,
    options: DemoOptions,
    make_renderer,
    progress,
) -> None:
    models = [HandModel(side, dtype=torch.float32) for side in SIDES]
    faces = [model.faces for model in models]
    vertex_count = models[0].num_verts
    scene = _SceneSampler(motion, models)
    total = sum(frame_counts.values())
    done = 0
    for camera in calibration.cameras:
        renderer = make_renderer(camera, faces, vertex_count)
        try:
            delay = offsets[camera.name] / FPS + _distance_to_keys(camera) / SPEED_OF_SOUND
            track = add_room(
                audio,
                AUDIO_RATE,
                delay_s=delay,
                noise_db=-58.0,
                seed=options.seed + 1 + calibration.index(camera.name),
            )
            count = frame_counts[camera.name]
            track = track[: round(count / FPS * AUDIO_RATE)]
            path = folder / "videos" / f"{camera.name}.mp4"
            with VideoWriter(path, FPS, camera.size, audio_rate=AUDIO_RATE) as writer:
                writer.write_audio(track)
                for j in range(count):
                    verts, dips = scene.at(j - offsets[camera.name])
                    writer.write_frame(renderer.render(verts, dips))
                    done += 1
                    if j % 30 == 0:
                        progress(done / total, f"rendering {camera.name} ({j}/{count} frames)")
        finally:
            renderer.close()


def _distance_to_keys(camera: Camera) -> float:
    return float(np.linalg.norm(camera.center - np.array([0.0, 0.07, 0.0])))


class _SceneSampler:
    """Hand vertices and key dips at fractional common frames, computed in blocks and cached."""

    BLOCK = 128

    def __init__(self, motion: Performance3D, models: list[HandModel]) -> None:
        self.dofs = torch.as_tensor(motion.poses.dofs, dtype=torch.float32)
        self.betas = torch.as_tensor(motion.betas, dtype=torch.float32)
        self.dips = _key_dips(motion.poses.joints)
        self.models = models
        self.frames = len(self.dofs)
        self._cache: dict[int, NDArray[np.float32]] = {}

    def at(self, common_frame: float) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        f = min(max(common_frame, 0.0), self.frames - 1)
        lo = math.floor(f)
        hi = min(lo + 1, self.frames - 1)
        w = f - lo
        verts = self._verts(lo) * (1 - w) + self._verts(hi) * w
        return verts, self.dips[lo] * (1 - w) + self.dips[hi] * w

    def _verts(self, frame: int) -> NDArray[np.float32]:
        block = frame // self.BLOCK
        if block not in self._cache:
            self._cache = {block: self._compute(block)}  # streaming: keep one block
        return self._cache[block][frame - block * self.BLOCK]

    def _compute(self, block: int) -> NDArray[np.float32]:
        window = slice(block * self.BLOCK, min((block + 1) * self.BLOCK, self.frames))
        with torch.no_grad():
            hands = [
                model.forward_dofs(self.dofs[window, h], self.betas[h], return_verts=True).verts
                for h, model in enumerate(self.models)
            ]
        return torch.stack(hands, dim=1).numpy()


def _key_dips(joints: NDArray) -> NDArray[np.float64]:
    """(F, 88) how far each key is pushed down (m) by the fingertips resting on it."""
    tips = joints[:, :, list(FINGERTIPS)].reshape(len(joints), -1, 3)
    keys = key_under_point(tips)
    depth = np.clip(press_depth(tips, np.maximum(keys, 0)), 0.0, GRAND.key_travel)
    dips = np.zeros((len(joints), KEY_COUNT + 1))
    frame_index = np.repeat(np.arange(len(joints)), tips.shape[1]).reshape(keys.shape)
    slot = np.where(keys >= 0, keys, KEY_COUNT)
    np.maximum.at(dips, (frame_index, slot), np.where(keys >= 0, depth, 0.0))
    return dips[:, :KEY_COUNT]


def _savez(path: Path, arrays: dict[str, NDArray]) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


def _write_json(path: Path, data) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")


def copy_unprocessed(session: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Copy a demo session to ``out`` as ``main.py demo`` wrote it: no results, and offsets at
    zero when it has videos to sync from (the true ones stay in a session without them).

    Tours and benchmarks run the whole loop on such a copy, never on the session itself.
    """
    out = Path(out)
    shutil.copytree(session, out, ignore=shutil.ignore_patterns(RESULTS_DIR, ".*autosave"))
    copied = load_session(out)
    if copied.videos:
        copied.sync = SyncOffsets(dict.fromkeys(copied.cameras, 0.0), 0.0)
        save_session(copied)
    return out
