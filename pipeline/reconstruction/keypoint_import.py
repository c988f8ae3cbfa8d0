"""Import 2D hand keypoints computed elsewhere (MediaPipe, OpenPose, ViTPose / MMPose, arrays).

Every importer returns the arrays of the contract's ``keypoints2d.npz`` for one camera:
``xy`` (F, 2, 21, 2) pixels in the video's frames and ``score`` (F, 2, 21) in [0, 1], NaN xy and
score 0 where nothing was detected; hand 0 is the subject's left hand. Frame ``i`` of the file is
frame ``i`` of the camera's video. docs/detection.md describes each layout in full.

Formats (``format=``):

``"mediapipe"``
    JSON: a list with one entry per frame; an entry is a list of hands (or ``{"hands": [...]}``,
    or null/empty for none). A hand has ``handedness`` ("Left"/"Right", or ``{"label", "score"}``
    or MediaPipe's list of categories), ``landmarks`` 21 x ``[x, y(, z)]`` (or ``{"x", "y"}``)
    normalized to the image (0 = left/top edge, 1 = right/bottom edge) and an optional ``score``.
    MediaPipe's classic Hands solution labels hands as if the image were mirrored (a selfie);
    on an ordinary camera's footage its "Left" is the subject's right hand. So by default the
    labels are swapped (``swap_handedness=True``); pass ``False`` for labels that name the
    subject's hands (MediaPipe Tasks' HandLandmarker documents this for its recent versions).
``"openpose"``
    OpenPose's ``--write_json`` output: a folder of ``*_keypoints.json`` files, one per frame
    (the frame is the last number in the name), or one JSON file holding a list of such frames.
    Each has ``people[].hand_left_keypoints_2d`` / ``hand_right_keypoints_2d``: 63 numbers,
    ``x, y, confidence`` per joint in pixels; confidence 0 means not detected.
``"wholebody"`` (also ``"vitpose"``, ``"mmpose"``)
    COCO-WholeBody's 133 keypoints per person, as ViTPose / MMPose write them: a list of frames,
    or MMPose's ``{"instance_info": [{"frame_id", "instances"}, ...]}``. A frame is a list of
    people or ``{"instances" | "people": [...]}``; a person has ``keypoints`` as 399 numbers
    ``x, y, score``, as 133 x ``[x, y, score]``, or as 133 x ``[x, y]`` with
    ``keypoint_scores``. The left hand is keypoints 91-111, the right 112-132 (the subject's).
``"array"`` (also ``"hamer"``)
    ``.npy`` or ``.npz``: ``(F, 2, 21, 3)`` or ``(F, 42, 3)`` (left hand's 21 joints, then the
    right's) of ``x, y, score`` in pixels, NaN where missing. An ``.npz`` holds one array, or
    ``keypoints``, or an array named for the camera, or the contract's ``<camera>/xy`` and
    ``<camera>/score``.

With several people in a frame, each hand is taken from the person whose hand scores best; with
two hands of one side (MediaPipe), the better one is kept. Scores above 1 (heatmap peaks can
overshoot) are clipped to 1; a NaN score counts as 0. Negative or infinite scores, a score without
finite coordinates, coordinates far outside the image (by more than its size: pixels given as
normalized or the other way) and malformed entries are refused with an :class:`InputError`
naming the file, the frame and the problem.
"""

from __future__ import annotations

import math
import os
import re
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core import json_limits
from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.core.skeleton import SIDES as HAND_NAMES
from pipeline.data.calibration import Camera
from pipeline.data.capture import Capture
from pipeline.data.video import probe_video

#: COCO-WholeBody: the first keypoint of each hand among the 133.
WHOLEBODY_HAND_START = (91, 112)
WHOLEBODY_KEYPOINTS = 133
FORMATS = ("mediapipe", "openpose", "wholebody", "array")
ALIASES = {"vitpose": "wholebody", "mmpose": "wholebody", "coco-wholebody": "wholebody",
           "hamer": "array", "npy": "array", "npz": "array"}  # fmt: skip
_FRAME_ID_KEYS = ("frame_id", "frame", "frame_index", "frame_idx")


class _Fail:
    """Raises :class:`InputError` naming the file and, when known, the frame."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, problem: str, frame: int | None = None) -> InputError:
        where = "" if frame is None else f"frame {frame}: "
        return InputError(self.path, where + problem)


def import_keypoints(
    path: str | os.PathLike[str],
    format: str,
    image_size: tuple[int, int] | None,
    *,
    camera: str | None = None,
    swap_handedness: bool | None = None,
    frame_count: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Read one camera's hand keypoints from a file written by another tool.

    Parameters
    ----------
    path
        The file (or, for OpenPose, the folder of per-frame files).
    format
        ``"mediapipe"``, ``"openpose"``, ``"wholebody"`` (``"vitpose"``, ``"mmpose"``) or
        ``"array"`` (``"hamer"``); see the module's notes.
    image_size
        ``(width, height)`` of the video's frames, pixels. Needed for MediaPipe's normalized
        coordinates; for the others it checks that the coordinates are pixels of that image
        (``None`` skips the check).
    camera
        Picks the camera's entry in a file that holds several: a JSON object keyed by camera
        names, or an ``.npz`` with one array (or ``<camera>/xy``, ``<camera>/score``) per camera.
    swap_handedness
        Exchange the two hands' labels. ``None``: ``True`` for MediaPipe (see the module's
        notes), ``False`` for the others.
    frame_count
        The video's frame count: a file with fewer frames is padded with "not detected", one
        with more is refused.

    Returns
    -------
    xy
        ``(F, 2, 21, 2)`` float32 pixels, NaN where not detected.
    score
        ``(F, 2, 21)`` float32 in [0, 1], 0 where not detected.

    Raises
    ------
    InputError
        Naming the file (and frame): missing, unreadable, of another layout, or with values
        that cannot be keypoints of this image.
    """
    path = Path(path)
    name = ALIASES.get(format.lower(), format.lower())
    if name not in FORMATS:
        known = ", ".join(FORMATS + tuple(ALIASES))
        raise InputError(None, f"unknown keypoint format {format!r}; known: {known}")
    if not path.exists():
        raise InputError(path, "no such file or folder")
    if name == "mediapipe" and image_size is None:
        raise InputError(path, "MediaPipe landmarks are normalized: the image size is needed")
    raw = _READERS[name](path, image_size, camera)
    swap = (name == "mediapipe") if swap_handedness is None else swap_handedness
    if swap:
        raw = raw[:, ::-1]
    checked = _checked(raw, path, image_size)
    checked = _fit_frame_count(checked, path, frame_count)
    return checked[..., :2].astype(np.float32), checked[..., 2].astype(np.float32)


def import_capture_keypoints(
    capture: Capture,
    sources: Mapping[str, str | os.PathLike[str]],
    format: str,
    *,
    swap_handedness: bool | None = None,
    progress: Progress | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Import keypoints for some of a session's cameras, checked against the session.

    Each camera's image size comes from its calibration, and its frame count from its video
    when it has one (shorter files are padded, longer ones refused).

    Parameters
    ----------
    capture
        The loaded session.
    sources
        camera name -> file (or OpenPose folder).
    format, swap_handedness
        As for :func:`import_keypoints`.
    progress
        Reports once per camera.

    Returns
    -------
    dict
        camera -> ``(xy, score)`` for the cameras in ``sources``, in the session's order; for
        :func:`pipeline.data.keypoints2d.write_keypoints2d` once every camera has its arrays.
    """
    progress = progress or no_progress()
    session = capture.session
    unknown = [c for c in sources if c not in session.cameras]
    if unknown:
        raise InputError(session.json_path, f"has no camera {unknown[0]!r}")
    names = [c for c in session.cameras if c in sources]
    result = {}
    for i, name in enumerate(names):
        progress(i / len(names), f"importing keypoints of {name}")
        video = session.video_path(name)
        count = probe_video(video).frame_count if video is not None else None
        result[name] = import_keypoints(
            sources[name],
            format,
            capture.calibration[name].size,
            camera=name,
            swap_handedness=swap_handedness,
            frame_count=count,
        )
    progress(1.0, "keypoints imported")
    return result


def handedness_agreement(xy: np.ndarray, score: np.ndarray, camera: Camera) -> float | None:
    """Share of frames where the "right" hand lies further up the keyboard than the "left".

    A check on labels from tools that may mirror them: pianists seldom cross hands, so a value
    near 1 says the labels are right and one near 0 that they are swapped. It compares the two
    wrists along the image direction of the keyboard (world +x at middle C, projected).

    Parameters
    ----------
    xy, score
        One camera's ``(F, 2, 21, 2)`` and ``(F, 2, 21)``.
    camera
        Its calibration.

    Returns
    -------
    float or None
        In [0, 1]; ``None`` when no frame shows both wrists.
    """
    ends = camera.project(np.array([[0.0, 0.07, 0.0], [0.1, 0.07, 0.0]]))
    along = ends[1] - ends[0]
    wrists = np.asarray(xy, np.float64)[:, :, 0]
    both = (np.asarray(score)[:, :, 0] > 0).all(axis=1) & np.isfinite(wrists).all(axis=(1, 2))
    if not both.any():
        return None
    ahead = (wrists[both, 1] - wrists[both, 0]) @ along
    return float(np.mean(ahead > 0))


# --------------------------------------------------------------------------------------------
# Checks shared by every format


def _checked(raw: np.ndarray, path: Path, image_size: tuple[int, int] | None) -> np.ndarray:
    """``(F, 2, 21, 3)`` x, y, score: refuse bad values, blank the missing joints."""
    fail = _Fail(path)
    out = np.array(raw, dtype=np.float64)
    xy, score = out[..., :2], out[..., 2]
    bad_score = np.isinf(score) | (score < 0)
    if bad_score.any():
        f, h, j = np.argwhere(bad_score)[0]
        raise fail(f"{HAND_NAMES[h]} hand joint {j} has score {score[f, h, j]:g}", f)
    score = np.nan_to_num(score, nan=0.0)
    present = score > 0
    broken = present & ~np.isfinite(xy).all(axis=-1)
    if broken.any():
        f, h, j = np.argwhere(broken)[0]
        raise fail(f"{HAND_NAMES[h]} hand joint {j} has a score but no finite coordinates", f)
    if image_size is not None:
        _check_inside(xy, present, image_size, fail)
    out[..., 2] = np.minimum(score, 1.0)
    out[~present] = [np.nan, np.nan, 0.0]
    return out


def _check_inside(xy, present, image_size: tuple[int, int], fail: _Fail) -> None:
    width, height = image_size
    with np.errstate(invalid="ignore"):
        outside = (
            (xy[..., 0] < -width)
            | (xy[..., 0] > 2 * width)
            | (xy[..., 1] < -height)
            | (xy[..., 1] > 2 * height)
        )
    outside &= present
    if outside.any():
        f, h, j = np.argwhere(outside)[0]
        x, y = xy[f, h, j]
        raise fail(
            f"{HAND_NAMES[h]} hand joint {j} at ({x:g}, {y:g}) px lies far outside the"
            f" {width}x{height} image (normalized coordinates given as pixels, or the other"
            " way round?)",
            f,
        )


def _fit_frame_count(keypoints: np.ndarray, path: Path, frame_count: int | None) -> np.ndarray:
    if frame_count is None or len(keypoints) == frame_count:
        return keypoints
    if len(keypoints) > frame_count:
        raise InputError(path, f"holds {len(keypoints)} frames but the video has {frame_count}")
    pad = np.full((frame_count - len(keypoints), HANDS, JOINTS, 3), np.nan)
    pad[..., 2] = 0.0
    return np.concatenate([keypoints, pad])


def _empty_frames(count: int) -> np.ndarray:
    out = np.full((count, HANDS, JOINTS, 3), np.nan)
    out[..., 2] = 0.0
    return out


# --------------------------------------------------------------------------------------------
# JSON helpers


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot be read ({error})") from None
    return json_limits.loads(text, path, allow_nan=True)


def _for_camera(data: Any, camera: str | None, fail: _Fail, frame_keys: Sequence[str]) -> Any:
    """A JSON object keyed by camera names gives that camera's entry."""
    if not isinstance(data, dict) or any(k in data for k in frame_keys):
        return data
    if camera is not None and camera in data:
        return data[camera]
    raise fail(
        f"holds an object with keys {_keys(data)}, not frames"
        + ("" if camera is None else f" (and no entry for camera {camera!r})")
    )


def _keys(data: Mapping[str, Any]) -> str:
    names = [repr(k) for k in list(data)[:5]]
    return ", ".join(names) + (", ..." if len(data) > 5 else "")


def _numbers(value: Any, shape: tuple[int, ...], what: str, fail: _Fail, frame: int) -> np.ndarray:
    """A nested list of numbers (null for NaN) as an array of ``shape``."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(f"{what} must be numbers", frame) from None
    if array.shape != shape:
        raise fail(f"{what} must have shape {shape}, got {array.shape}", frame)
    return array


def _checked_frame_ids(entries: Sequence[Any], fail: _Fail) -> None:
    """Frame ids, where the entries carry them, must count up by one (from 0 or 1)."""
    ids = []
    for entry in entries:
        if isinstance(entry, dict):
            key = next((k for k in _FRAME_ID_KEYS if k in entry), None)
            if key is not None:
                ids.append(entry[key])
    if not ids:
        return
    if len(ids) != len(entries) or not all(isinstance(i, int) for i in ids):
        raise fail("frame ids must be whole numbers on every entry, or on none")
    steps = np.diff(ids)
    if len(steps) and (steps != 1).any():
        k = int(np.nonzero(steps != 1)[0][0]) + 1
        raise fail(
            f"frame ids must count up by one, one entry per video frame (entry {k} has"
            f" {ids[k]} after {ids[k - 1]})"
        )


def _best_hand(candidates: list[np.ndarray]) -> np.ndarray | None:
    """Of several ``(21, 3)`` candidates for one hand, the one whose scores average best."""
    if not candidates:
        return None
    means = [np.nanmean(np.where(c[:, 2] > 0, c[:, 2], 0.0)) for c in candidates]
    return candidates[int(np.argmax(means))]


# --------------------------------------------------------------------------------------------
# MediaPipe


def _read_mediapipe(path: Path, image_size, camera) -> np.ndarray:
    fail = _Fail(path)
    data = _for_camera(_read_json(path), camera, fail, ("frames",))
    frames = data.get("frames") if isinstance(data, dict) else data
    if not isinstance(frames, list):
        raise fail('must hold a list of frames (or {"frames": [...]})')
    _checked_frame_ids(frames, fail)
    out = _empty_frames(len(frames))
    for f, entry in enumerate(frames):
        hands = entry.get("hands", []) if isinstance(entry, dict) else entry
        if hands is None:
            continue
        if not isinstance(hands, list):
            raise fail('a frame must be a list of hands or {"hands": [...]}', f)
        found: list[list[np.ndarray]] = [[], []]
        for hand in hands:
            side, keypoints = _mediapipe_hand(hand, image_size, fail, f)
            found[side].append(keypoints)
        for side in range(HANDS):
            best = _best_hand(found[side])
            if best is not None:
                out[f, side] = best
    return out


def _mediapipe_hand(hand: Any, image_size, fail: _Fail, frame: int) -> tuple[int, np.ndarray]:
    if not isinstance(hand, dict):
        raise fail("a hand must be an object with handedness and landmarks", frame)
    label, label_score = _handedness(hand.get("handedness", hand.get("label")), fail, frame)
    landmarks = hand.get("landmarks", hand.get("hand_landmarks"))
    if isinstance(landmarks, list) and landmarks and isinstance(landmarks[0], dict):
        landmarks = [[p.get("x"), p.get("y")] for p in landmarks]
    elif isinstance(landmarks, list):
        landmarks = [p[:2] if isinstance(p, list) else p for p in landmarks]
    xy = _numbers(landmarks, (JOINTS, 2), "landmarks (x, y)", fail, frame)
    score = hand.get("score", label_score)
    if not _is_number(score):
        raise fail(f"a hand's score must be a number (got {score!r})", frame)
    width, height = image_size
    pixels = xy * [width, height] - 0.5
    side = 0 if label == "left" else 1
    return side, np.column_stack([pixels, np.full(JOINTS, float(score))])


def _handedness(value: Any, fail: _Fail, frame: int) -> tuple[str, float]:
    """MediaPipe's handedness in its several spellings -> ``("left" | "right", score)``."""
    score = 1.0
    if isinstance(value, list) and value:
        value = value[0]
    if isinstance(value, dict):
        score = value.get("score", 1.0)
        value = value.get("label", value.get("category_name", value.get("categoryName")))
    if not isinstance(value, str) or value.lower() not in HAND_NAMES:
        raise fail(f"handedness must be 'Left' or 'Right' (got {value!r})", frame)
    return value.lower(), score


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


# --------------------------------------------------------------------------------------------
# OpenPose


def _read_openpose(path: Path, image_size, camera) -> np.ndarray:
    if path.is_dir():
        return _read_openpose_folder(path)
    fail = _Fail(path)
    data = _for_camera(_read_json(path), camera, fail, ("people", "frames"))
    if isinstance(data, dict) and "people" in data:
        data = [data]  # one frame
    frames = data.get("frames") if isinstance(data, dict) else data
    if not isinstance(frames, list):
        raise fail('must hold OpenPose frames ({"people": [...]}) or a list of them')
    _checked_frame_ids(frames, fail)
    out = _empty_frames(len(frames))
    for f, frame in enumerate(frames):
        out[f] = _openpose_frame(frame, fail, f)
    return out


def _read_openpose_folder(folder: Path) -> np.ndarray:
    files = sorted(folder.glob("*.json"))
    if not files:
        raise InputError(folder, "holds no OpenPose .json files")
    numbers = [_last_number(f.name) for f in files]
    if None in numbers:
        missing = files[numbers.index(None)]
        raise InputError(
            missing, "has no frame number in its name (OpenPose: name_000000000012_keypoints.json)"
        )
    if len(set(numbers)) != len(numbers):
        raise InputError(folder, "two files have the same frame number")
    out = _empty_frames(max(numbers) + 1)
    for file, number in zip(files, numbers, strict=True):
        out[number] = _openpose_frame(_read_json(file), _Fail(file), number)
    return out


def _last_number(name: str) -> int | None:
    found = re.findall(r"\d+", name)
    return int(found[-1]) if found else None


def _openpose_frame(frame: Any, fail: _Fail, f: int) -> np.ndarray:
    if not isinstance(frame, dict) or not isinstance(frame.get("people", []), list):
        raise fail("an OpenPose frame must be an object with a list 'people'", f)
    out = _empty_frames(1)[0]
    keys = ("hand_left_keypoints_2d", "hand_right_keypoints_2d")
    for side, key in enumerate(keys):
        candidates = []
        for person in frame.get("people", []):
            values = person.get(key) if isinstance(person, dict) else None
            if not values:
                continue  # OpenPose writes [] when hands were not asked for
            flat = _numbers(values, (JOINTS * 3,), key, fail, f)
            candidates.append(flat.reshape(JOINTS, 3))
        best = _best_hand(candidates)
        if best is not None:
            out[side] = best
    return out


# --------------------------------------------------------------------------------------------
# COCO-WholeBody (ViTPose, MMPose)


def _read_wholebody(path: Path, image_size, camera) -> np.ndarray:
    fail = _Fail(path)
    data = _for_camera(_read_json(path), camera, fail, ("instance_info", "frames"))
    if isinstance(data, dict):
        data = data.get("instance_info", data.get("frames"))
    if not isinstance(data, list):
        raise fail('must hold a list of frames (or MMPose\'s {"instance_info": [...]})')
    _checked_frame_ids(data, fail)
    out = _empty_frames(len(data))
    for f, frame in enumerate(data):
        people = frame
        if isinstance(frame, dict):
            people = frame.get("instances", frame.get("people", []))
        if not isinstance(people, list):
            raise fail('a frame must be a list of people or {"instances": [...]}', f)
        persons = [_wholebody_person(p, fail, f) for p in people]
        for side, start in enumerate(WHOLEBODY_HAND_START):
            best = _best_hand([p[start : start + JOINTS] for p in persons])
            if best is not None:
                out[f, side] = best
    return out


def _wholebody_person(person: Any, fail: _Fail, frame: int) -> np.ndarray:
    """``(133, 3)`` x, y, score of one person."""
    if not isinstance(person, dict) or "keypoints" not in person:
        raise fail("a person must be an object with 'keypoints'", frame)
    try:
        keypoints = np.array(person["keypoints"], dtype=object)
    except ValueError:  # ragged nesting
        keypoints = np.empty(0)
    count = WHOLEBODY_KEYPOINTS
    if keypoints.shape == (count * 3,):
        return _numbers(person["keypoints"], (count * 3,), "keypoints", fail, frame).reshape(
            count, 3
        )
    if keypoints.shape == (count, 3):
        return _numbers(person["keypoints"], (count, 3), "keypoints", fail, frame)
    if keypoints.shape == (count, 2) and "keypoint_scores" in person:
        xy = _numbers(person["keypoints"], (count, 2), "keypoints", fail, frame)
        scores = _numbers(person["keypoint_scores"], (count,), "keypoint_scores", fail, frame)
        return np.column_stack([xy, scores])
    raise fail(
        f"keypoints must be COCO-WholeBody's 133 as 399 numbers, 133 x [x, y, score] or"
        f" 133 x [x, y] with keypoint_scores (got shape {keypoints.shape})",
        frame,
    )


# --------------------------------------------------------------------------------------------
# Arrays


def _read_array(path: Path, image_size, camera) -> np.ndarray:
    fail = _Fail(path)
    if zipfile.is_zipfile(path):
        return _from_npz(read_npz(path), camera, fail)
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as error:
        raise fail(f"not a readable .npy/.npz file ({error})") from None
    return _array_layout(loaded, fail)


def _from_npz(npz: dict[str, np.ndarray], camera: str | None, fail: _Fail) -> np.ndarray:
    names = list(npz)
    if camera is not None and f"{camera}/xy" in names and f"{camera}/score" in names:
        return _from_contract_pair(npz[f"{camera}/xy"], npz[f"{camera}/score"], fail)
    for key in (camera, "keypoints"):
        if key is not None and key in names:
            return _array_layout(npz[key], fail)
    if len(names) == 1:
        return _array_layout(npz[names[0]], fail)
    pairs = sorted({n[: -len("/xy")] for n in names if n.endswith("/xy")})
    if len(pairs) == 1 and f"{pairs[0]}/score" in names:
        return _from_contract_pair(npz[f"{pairs[0]}/xy"], npz[f"{pairs[0]}/score"], fail)
    hint = "" if camera is None else f" nor one for camera {camera!r}"
    raise fail(f"holds {len(names)} arrays ({', '.join(names[:5])}) and no 'keypoints'{hint}")


def _from_contract_pair(xy: np.ndarray, score: np.ndarray, fail: _Fail) -> np.ndarray:
    if xy.ndim != 4 or xy.shape[1:] != (HANDS, JOINTS, 2) or score.shape != xy.shape[:3]:
        raise fail(
            f"xy and score must be (F, 2, 21, 2) and (F, 2, 21), got {xy.shape}, {score.shape}"
        )
    return np.concatenate([xy, score[..., None]], axis=-1).astype(np.float64)


def _array_layout(array: np.ndarray, fail: _Fail) -> np.ndarray:
    if array.dtype.kind not in "fiu":
        raise fail(f"the keypoints must be numbers, got {array.dtype}")
    if array.ndim == 4 and array.shape[1:] == (HANDS, JOINTS, 3):
        return array.astype(np.float64)
    if array.ndim == 3 and array.shape[1:] == (HANDS * JOINTS, 3):
        return array.astype(np.float64).reshape(len(array), HANDS, JOINTS, 3)
    raise fail(f"keypoints must be (F, 2, 21, 3) or (F, 42, 3) of x, y, score, got {array.shape}")


_READERS = {
    "mediapipe": _read_mediapipe,
    "openpose": _read_openpose,
    "wholebody": _read_wholebody,
    "array": _read_array,
}
