"""What the views show of an open session: detections, results and figures, loaded on demand.

:class:`SessionData` sits between the :class:`~app.document.SessionDocument` and the views. It
reads the session's files once, keeps the detections on the common timeline for the current
offsets, and follows the document: new offsets re-sample the detections, new overrides
re-triangulate the frames they touch (in memory: the file on disk is then stale until the
Triangulate stage runs again), and a stage that finished reloads its result.
"""

from __future__ import annotations

import functools
import json
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PySide6.QtCore import QObject, Signal

from app.document import SessionDocument
from app.hand_meshes import FittedHandMeshes
from app.jobs import ProcessJob, loader_worker
from app.session_loader import (
    Motion,
    SessionArrays,
    adopt_arrays,
    discard_arrays,
    load_arrays,
    load_motion,
)
from app.spaced import run_spaced
from pipeline.core.errors import InputError
from pipeline.data.keypoints2d import Keypoints2D, load_keypoints2d
from pipeline.data.layout import EVALUATION_FILE, TRUE_JOINTS_FILE, ground_truth_file, results_file
from pipeline.reconstruction.inspection import DetectionRows, list_detections
from pipeline.reconstruction.triangulation import (
    DetectionOverrides,
    RejectionFigures,
    TimelineDetections,
    TriangulationResult,
    common_timeline_detections,
    held_keys_of,
    read_keypoints3d,
    rejection_figures,
    retriangulate_frames,
)
from pipeline.stages import STAGES, Freshness

#: Meshes are shown only where the fitted joints' fingertips are the mesh's own, within this.
MESH_TIP_TOLERANCE_MM = 2.0


class SessionData(QObject):
    """Lazily loaded data of one document.

    Signals
    -------
    detectionsChanged()
        The detections on the common timeline were re-sampled (offsets changed).
    triangulationChanged(object frames)
        The triangulation changed at these common frames (``None``: everywhere).
    motionChanged()
        The best motion changed (a stage finished).
    statusChanged()
        A stage's status (missing, stale, fresh) may have changed.
    loadedChanged(bool loaded)
        A background read of the session's files started (``False``) or its arrays arrived.
    warning(str line)

    Reading: :meth:`start_loading` reads the detections and results in the loader process
    (:mod:`app.session_loader`) and the views get them on arrival (the signals above); until
    then the properties answer ``None``. Without a background read (as in the tests, or after
    an offset edit) a property reads what it needs when first asked.
    """

    detectionsChanged = Signal()
    triangulationChanged = Signal(object)
    motionChanged = Signal()
    statusChanged = Signal()
    loadedChanged = Signal(bool)
    warning = Signal(str)

    def __init__(self, document: SessionDocument, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.document = document
        self._keypoints: Keypoints2D | None = None
        self._keypoints_error: str | None = None
        self._detections: TimelineDetections | None = None
        self._earlier_detections: TimelineDetections | None = None  # before an offset moved
        self._common_frames: int | None = None  # the reference camera's, once told
        self._resampling: _Resampling | None = None  # detections sampled on a thread
        self._triangulation: TriangulationResult | None = None
        self._triangulation_loaded = False
        self.triangulation_edited = False
        self._motion: Motion | None = None
        self._motion_loaded = False
        self._fingering = None  # (midi offset, (NoteFingering, statistics)) from the loader
        self._loading: ProcessJob | None = None
        self._overrides_edited_while_loading = False
        self._announcing = False
        self._rejections = None  # (the triangulation they are of, RejectionFigures)
        self._detection_rows = None  # (the triangulation they are of, DetectionRows)
        self._mesh_parameters = None  # of the motion's result, read by the loader
        document.offsetsChanged.connect(self._offsets_changed)
        document.overridesChanged.connect(self._overrides_changed)

    # ------------------------------------------------------------------------------------------
    # Detections

    # ------------------------------------------------------------------------------------------
    # Reading in the background

    @property
    def loaded(self) -> bool:
        """Whether no background read is under way (its arrays read and shown)."""
        return self._loading is None and not self._announcing

    def start_loading(self, *, keypoints: bool = True) -> None:
        """Read the detections (unless not ``keypoints``) and every result in the loader
        process; they replace what is held when they arrive."""
        self.stop_loading()
        self._overrides_edited_while_loading = False
        job = ProcessJob(
            "Loading",
            load_arrays,
            (self.document.snapshot(), keypoints, self.document.overrides),
            parent=self,
            worker=loader_worker,
        )
        job.succeeded.connect(lambda arrays, job=job: self._arrived(job, arrays))
        job.failed.connect(lambda line, job=job: self._load_failed(job, line))
        self._loading = job
        job.start()
        self.loadedChanged.emit(False)

    def stop_loading(self) -> None:
        """Cancel the background read; what it sends back is thrown away (its files too)."""
        job, self._loading = self._loading, None
        if job is not None:
            job.cancel()
            job.ended.connect(job.deleteLater)

    def _arrived(self, job: ProcessJob, arrays: SessionArrays) -> None:
        if job is not self._loading:
            discard_arrays(arrays)
            return
        self._loading = None
        arrays = adopt_arrays(arrays)
        for line in arrays.warnings:
            self.warning.emit(line)
        if arrays.keypoints is not None or arrays.keypoints_error is not None:
            self._keypoints, self._keypoints_error = arrays.keypoints, arrays.keypoints_error
            self._earlier_detections = None  # of the keypoints held before
            self._common_frames = None
            self._drop_resampling()
            same = arrays.offsets == self.document.offsets.camera_offsets
            self._detections = arrays.detections if same else None
        self._triangulation, self._triangulation_loaded = arrays.triangulation, True
        same = self._detections is arrays.detections and arrays.rejections is not None
        self._rejections = (arrays.triangulation, arrays.rejections) if same else None
        rows = arrays.detection_rows
        self._detection_rows = (arrays.triangulation, rows) if same and rows is not None else None
        self.triangulation_edited = False
        self._motion, self._motion_loaded = arrays.motion, True
        self._mesh_parameters = arrays.mesh_parameters
        self._fingering = (arrays.midi_offset_s, arrays.fingering) if arrays.fingering else None
        # One view's update at a time, a few milliseconds apart: the window answers in between.
        steps = [
            self.detectionsChanged.emit,
            self._reapply_overrides,
            lambda: self.triangulationChanged.emit(None),
            self.motionChanged.emit,
            self.statusChanged.emit,
        ]
        self._announcing = True
        # A newer read that started meanwhile announces its own arrays.
        run_spaced(
            self,
            steps,
            wanted=lambda: self._loading is None and self.document is not None,
            finished=self._announced,
        )

    def _announced(self, completed: bool) -> None:
        self._announcing = False
        if completed:
            self.loadedChanged.emit(True)

    def _reapply_overrides(self) -> None:
        if self._overrides_edited_while_loading:
            self._overrides_edited_while_loading = False
            self._overrides_changed(None)

    def _load_failed(self, job: ProcessJob, line: str) -> None:
        if job is self._loading:
            self._loading = None
            self.warning.emit(f"Loading the session's arrays failed: {line}")
            self.loadedChanged.emit(True)

    def fingering_at(self, midi_offset_s: float):
        """``(NoteFingering, FingeringStatistics)`` the loader read for the motion at this MIDI
        offset, or ``None`` (then the caller computes it)."""
        if self._fingering is not None and self._fingering[0] == midi_offset_s:
            return self._fingering[1]
        return None

    # ------------------------------------------------------------------------------------------
    # Detections

    @property
    def keypoints(self) -> Keypoints2D | None:
        """The session's 2D detections, or ``None`` (no file, or unreadable: see warnings)."""
        if self._loading is not None:
            return self._keypoints
        if self._keypoints is None and self._keypoints_error is None:
            path = self.document.session.keypoints2d_path
            if path is None:
                self._keypoints_error = "the session has no 2D keypoints yet (run Detect)"
            else:
                try:
                    self._keypoints = load_keypoints2d(path, self.document.cameras)
                except InputError as error:
                    self._keypoints_error = str(error)
                    self.warning.emit(str(error))
        return self._keypoints

    def reload_keypoints(self) -> None:
        self._keypoints, self._keypoints_error, self._detections = None, None, None
        self._common_frames = None
        self._earlier_detections = None  # of the keypoints before
        self._drop_resampling()
        self.detectionsChanged.emit()

    @property
    def detections(self) -> TimelineDetections | None:
        """The detections on the common timeline for the current offsets."""
        if self._loading is not None:
            return self._detections
        if self._detections is None and self.keypoints is not None:
            self._detections = self._resampled() or self._sample_now()
            self._earlier_detections = None
        return self._detections

    def _sample_now(self) -> TimelineDetections:
        capture, earlier = self.document.capture, self._earlier_detections
        return common_timeline_detections(capture, self.keypoints, earlier)

    def _resampled(self) -> TimelineDetections | None:
        """The background sampling for the current offsets (waited for when still running), or
        ``None`` when there is none for them."""
        pending, self._resampling = self._resampling, None
        if pending is None:
            return None
        if pending.offsets != dict(self.document.offsets.camera_offsets):
            pending.outdated = True
            return None
        return pending.future.result()

    def _resample_in_background(self) -> None:
        """Sample the detections for the new offsets on a thread, ahead of their first use.

        numpy lets go of Python's lock for its array work, so the GUI thread keeps answering
        (its longest gap 10 ms while one camera of a ten-minute session is sampled, 0.9 s). A
        nudge that comes before the sampling starts makes it skip its work.
        """
        if self._keypoints is None or self._loading is not None:
            return
        capture, keypoints = self.document.snapshot(), self._keypoints
        earlier = self._earlier_detections
        entry = _Resampling(dict(capture.session.sync.camera_offsets))
        self._drop_resampling()
        self._resampling = entry

        def sample() -> TimelineDetections | None:
            if entry.outdated:  # a later nudge came before it began
                return None
            return common_timeline_detections(capture, keypoints, earlier)

        entry.future = _sampler().submit(sample)

    def _drop_resampling(self) -> None:
        if self._resampling is not None:
            self._resampling.outdated = True
            self._resampling = None

    @property
    def frame_count(self) -> int:
        """Frames of the common timeline (0 when nothing tells): the reference camera's, so
        told without sampling the detections again after an offset moved (from its video or
        its keypoints' array header while they are not sampled)."""
        if self._detections is not None:
            return self._detections.frame_count
        if self._keypoints is not None or self._loading is not None:
            if self._common_frames is None:
                self._common_frames = self._quick_frame_count()
            return self._common_frames
        if self.detections is not None:
            return self.detections.frame_count
        motion = self.motion
        return 0 if motion is None else len(motion.joints)

    def camera_frames(self, camera: str) -> int:
        """Frames of a camera's own detections (0 without)."""
        keypoints = self.keypoints
        return 0 if keypoints is None else keypoints[camera].frame_count

    # ------------------------------------------------------------------------------------------
    # Triangulation

    @property
    def triangulation(self) -> TriangulationResult | None:
        """``results/keypoints3d.npz`` with the frames re-triangulated since, or ``None``."""
        if self._loading is not None:
            return self._triangulation
        if not self._triangulation_loaded:
            self._triangulation_loaded = True
            path = STAGES["triangulate"].result_path(self.document.root)
            if path.is_file():
                try:
                    self._triangulation = read_keypoints3d(
                        self.document.root, self.document.capture.calibration
                    )
                except InputError as error:
                    self.warning.emit(str(error))
        return self._triangulation

    def rejection_figures(self) -> RejectionFigures | None:
        """What RANSAC made of the detections (the loader's, or computed for edits since)."""
        result, detections = self.triangulation, self.detections
        if result is None or detections is None:
            return None
        if self._rejections is None or self._rejections[0] is not result:
            figures = rejection_figures(result, detections, self.document.cameras)
            self._rejections = (result, figures)
        return self._rejections[1]

    def detection_rows(self) -> DetectionRows | None:
        """The detections the RANSAC inspector lists, with the document's overrides (the
        loader's; after an edit, the edited frames listed again)."""
        result, detections = self.triangulation, self.detections
        if result is None or detections is None or len(result.xyz) != detections.frame_count:
            return None
        if self._detection_rows is None or self._detection_rows[0] is not result:
            masks = self.document.override_masks(detections.frame_count)
            rows = _listed(result, detections, masks, slice(None))
            self._detection_rows = (result, rows)
        return self._detection_rows[1]

    def reload_results(self, *, background: bool = False) -> None:
        """Read every stage's result again (after a stage ran); with ``background``, in the
        loader process (the views keep what they show until the new results arrive)."""
        if background:
            self.start_loading(keypoints=False)
            return
        self._fingering = self._mesh_parameters = None
        self._triangulation, self._triangulation_loaded = None, False
        self.triangulation_edited = False
        self._motion, self._motion_loaded = None, False
        self.triangulationChanged.emit(None)
        self.motionChanged.emit()
        self.statusChanged.emit()

    def _offsets_changed(self) -> None:
        # Kept to sample again only the cameras whose offset moved.
        self._earlier_detections = self._detections or self._earlier_detections
        self._detections = None
        self._resample_in_background()
        self.detectionsChanged.emit()
        self.statusChanged.emit()

    def _overrides_changed(self, frames: list[int] | None) -> None:
        if self._loading is not None:
            self._overrides_edited_while_loading = True  # applied again on arrival
            self.statusChanged.emit()
            return
        result, detections = self.triangulation, self.detections
        if (
            result is not None
            and detections is not None
            and len(result.xyz) == len(detections.score[0])
        ):
            frame_count = detections.frame_count
            everything = range(frame_count)
            chosen = everything if frames is None else [f for f in frames if f < frame_count]
            force_in, force_out = self.document.override_masks(frame_count)
            self._triangulation = retriangulate_frames(
                result,
                detections,
                self.document.capture.calibration,
                list(chosen),
                DetectionOverrides(force_in, force_out),
                profile=self._detector_profile(),
                held=held_keys_of(self.document.capture, frame_count),
            )
            self._relist_detections(result, frames, (force_in, force_out))
            self.triangulation_edited = True
            self.triangulationChanged.emit(frames)
        self.statusChanged.emit()

    def _detector_profile(self):
        """The session's detector profile (as the triangulate stage used it), or ``None``;
        one that cannot be read is ``None`` too: the stage itself says why."""
        from pipeline.data.detector_sources import session_profile

        try:
            return session_profile(self.document.capture.session)
        except InputError:
            return None

    def _relist_detections(self, before, frames: list[int] | None, masks) -> None:
        """After an edit of ``frames``, list only them again (a long session's whole list takes
        a few hundred milliseconds; one frame's, nothing)."""
        held = self._detection_rows
        if frames is None or held is None or held[0] is not before:
            self._detection_rows = None  # listed again when asked for
            return
        chosen = np.unique(np.asarray(frames, dtype=np.intp))
        chosen = chosen[(chosen >= 0) & (chosen < held[1].frame_count)]
        again = _listed(self._triangulation, self.detections, masks, chosen)
        self._detection_rows = (self._triangulation, held[1].replace_frames(chosen, again))

    # ------------------------------------------------------------------------------------------
    # Motion, figures

    @property
    def motion(self) -> Motion | None:
        """The most refined motion there is (IK, then fit, filter, triangulation)."""
        if self._loading is not None:
            return self._motion
        if not self._motion_loaded:
            self._motion_loaded = True
            self._motion = self._load_motion()
        return self._motion

    def _load_motion(self) -> Motion | None:
        warnings: list[str] = []
        motion = load_motion(self.document.capture, warnings)
        for line in warnings:
            self.warning.emit(line)
        return motion

    def _quick_frame_count(self) -> int:
        """The reference camera's frames, from its video or its keypoints (held, or their
        array header)."""
        from pipeline.data.keypoints2d import common_frame_count, common_frame_count_quick

        session = self.document.session
        try:
            if self._keypoints is not None:
                return common_frame_count(session, self._keypoints)
            return common_frame_count_quick(session)
        except InputError:
            return 0

    def hand_meshes(self) -> FittedHandMeshes | None:
        """The skinned meshes of the motion, when it is a fit (IK or Fit Hands), else ``None``."""
        motion = self.motion
        if motion is None or not STAGES[motion.stage].hand_model:
            return None
        path = STAGES[motion.stage].result_path(self.document.root)
        try:
            if self._mesh_parameters is not None:
                meshes = FittedHandMeshes.from_arrays(self._mesh_parameters)
            else:
                meshes = FittedHandMeshes.from_result(path)
        except (OSError, ValueError, KeyError, EOFError) as error:
            self.warning.emit(f"{path}: no hand meshes ({error})")
            return None
        if len(meshes) != len(motion.joints):
            self.warning.emit(f"{path}: no hand meshes (parameters and joints differ in length)")
            return None
        error_mm = meshes.tip_error_m(motion.joints) * 1000
        if error_mm > MESH_TIP_TOLERANCE_MM:
            # A fit made with another hand model (the official MANO files, say): the built-in
            # model's mesh would not wear these joints.
            self.warning.emit(
                f"{path}: showing skeletons, not meshes: the built-in hand model's fingertips "
                f"lie up to {error_mm:.0f} mm from these joints (fitted with another model)"
            )
            return None
        return meshes

    def ik_corrections(self) -> NDArray[np.int64] | None:
        """``(F,)``: how many joints IK moved in each frame (``results/ik.npz``'s ``corrected``),
        or ``None`` without them."""
        path = STAGES["ik"].result_path(self.document.root)
        try:
            with np.load(path, allow_pickle=False) as data:
                corrected = np.asarray(data["corrected"]) if "corrected" in data.files else None
        except (OSError, ValueError, EOFError):
            return None
        if corrected is None or corrected.ndim < 1:
            return None
        return corrected.reshape(len(corrected), -1).sum(axis=1).astype(np.int64)

    def statuses(self) -> dict[str, Freshness]:
        """Every registered stage's :class:`~pipeline.stages.Freshness` for the document as
        edited (re-triangulated frames make the triangulation on disk stale)."""
        statuses = STAGES.freshness(self.document.capture)
        if self.triangulation_edited and statuses["triangulate"] == Freshness.FRESH:
            statuses["triangulate"] = Freshness.STALE
        return statuses

    def sync_result(self):
        """``results/sync.json`` as a :class:`~pipeline.reconstruction.sync.SyncResult`, or
        ``None``."""
        from pipeline.reconstruction.sync import read_sync_result

        if not STAGES["sync"].result_path(self.document.root).is_file():
            return None
        try:
            return read_sync_result(self.document.root)
        except InputError as error:
            self.warning.emit(str(error))
            return None

    def ground_truth_joints(self) -> NDArray[np.float32] | None:
        path = ground_truth_file(self.document.root, TRUE_JOINTS_FILE)
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as data:
            return np.asarray(data["xyz"], dtype=np.float32)

    def evaluation(self) -> dict[str, Any] | None:
        """The last evaluation written by the Evaluate action (``results/evaluation.json``)."""
        path = results_file(self.document.root, EVALUATION_FILE)
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return None


@dataclass
class _Resampling:
    """Detections being sampled on a thread for these camera offsets (``outdated``: not wanted
    any more; read by the thread before it starts)."""

    offsets: dict[str, float]
    future: Future | None = None
    outdated: bool = False


@functools.cache
def _sampler() -> ThreadPoolExecutor:
    """One thread for sampling detections: a nudge's sampling waits for the one before."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="detections")


def _listed(result, detections, masks, frames) -> DetectionRows:
    """The inspector's rows of ``frames`` (an index array, or a slice) of a triangulation."""
    force_in, force_out = masks
    score = detections.score[:, frames]
    return list_detections(
        score > 0,
        result.inliers[:, frames],
        result.reproj_error[:, frames],
        score,
        force_in[:, frames],
        force_out[:, frames],
    )
