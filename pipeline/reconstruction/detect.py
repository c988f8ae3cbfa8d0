"""The detect stage: 2D hand keypoints from a session's videos with an ONNX model.

Without a model it runs the built-in one, MediaPipe Hands on onnxruntime
(:mod:`pipeline.reconstruction.mediapipe_hands`).

Writes the contract's ``keypoints2d.npz`` (``c/xy`` (F_c, 2, 21, 2) px, ``c/score`` (F_c, 2, 21);
NaN xy and score 0 where nothing was detected). docs/detection.md holds the full model contract;
in short:

Input
    One input, ``image``: float32 ``(N, 3, H, W)``, RGB, ``(rgb / 255 - mean) / std`` with
    ImageNet's mean ``(0.485, 0.456, 0.406)`` and std ``(0.229, 0.224, 0.225)`` unless the
    sidecar says otherwise. ``H, W`` come from the model's static input shape or the sidecar.
Crop model (one hand per image)
    The image is a crop around one hand: a box of the input's aspect ratio around the hand's
    keypoints in the previous frame (their bounding box times ``margin`` = 1.3, at least
    ``min_crop_px`` on its shorter side), sampled bilinearly. Output either heatmaps
    ``(N, 21, h, w)`` (decoded by argmax with a parabola fit on the log of the peak's neighbours;
    the peak value, clipped to [0, 1], is the score) or a regression ``(N, 21, 3)`` =
    ``(x, y, score)`` with ``x, y`` in [0, 1] across the crop (0 = left/top edge, 1 =
    right/bottom edge).
Whole-frame model (both hands per image)
    The image is the whole frame scaled to fit ``(W, H)``, centred, padded with black.
    Output ``(N, 2, 21, 3)``: left hand, right hand, each ``(x, y, score)`` across the input
    as above.

The model's kind and output layout are read from its output shape, which no two layouts share.
A JSON sidecar next to the model (``hand.onnx`` -> ``hand.json``) may give ``kind``,
``input_size`` ``[W, H]``, ``mean``, ``std``, ``channels`` ("RGB"/"BGR"), ``output``
("heatmap"/"regression"), ``coordinates`` ("normalized"/"pixels"), ``heatmap_grid``
("centered"/"scaled") and ``hand`` ("any"/"right"/"left": a model that knows only one hand gets
the other hand's crops mirrored).

Pixel coordinates follow OpenCV: integer coordinates are pixel centres. Crops and the letterbox
are affine maps of the frame, kept per image and inverted to bring the keypoints back.

Tracking is batched: a batch of frames is run as one ``session.run`` with every crop it needs.
Since frame ``f``'s crop comes from frame ``f - 1``'s keypoints, the batch is first cropped from
the keypoints known before it, then the crops that differ from what the previous frame's new
keypoints ask for are run again, one more batched run each time. After pass ``p`` frames ``0..p``
of the batch have their final crops, so at most as many passes as the batch has frames give
exactly what running frame by frame would (to :data:`BOX_TOLERANCE`); in practice hands move
little in a frame, and two or three passes settle a batch.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.calibration import check_image_size
from pipeline.data.capture import Capture
from pipeline.data.video import VideoReader

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: The crop is the keypoints' bounding box times this.
DEFAULT_MARGIN = 1.3
#: Smallest crop side (frame pixels): a hand seen from afar, or a collapsed detection.
DEFAULT_MIN_CROP_PX = 32.0
#: A hand whose 21 scores average below this counts as not detected.
DEFAULT_MIN_HAND_SCORE = 0.3
#: Joints scoring below this do not shape the next crop (unless fewer than two pass).
MIN_JOINT_SCORE_FOR_BOX = 0.1
#: A crop is run again when the one asked for moved or grew by more than this share of its size.
BOX_TOLERANCE = 0.05
#: Two hands whose joints lie closer than this share of the crop size are one hand seen twice.
SAME_HAND_FRACTION = 0.1

SIDECAR_KEYS = (
    "kind",
    "input_size",
    "mean",
    "std",
    "channels",
    "output",
    "coordinates",
    "heatmap_grid",
    "hand",
)
_CHOICES = {
    "kind": ("crop", "frame"),
    "channels": ("RGB", "BGR"),
    "output": ("heatmap", "regression"),
    "coordinates": ("normalized", "pixels"),
    "heatmap_grid": ("centered", "scaled"),
    "hand": ("any", "right", "left"),
}
_EXPECTED_INPUT = "one input, image (N, 3, H, W) float32"
_EXPECTED_OUTPUT = (
    "(N, 21, h, w) heatmaps or (N, 21, 3) (x, y, score) for a crop model, "
    "(N, 2, 21, 3) for a whole-frame model"
)


# --------------------------------------------------------------------------------------------
# The model


@dataclass(frozen=True)
class ModelContract:
    """How a keypoint model is fed and read (see the module's notes).

    Attributes
    ----------
    kind
        ``"crop"`` (one hand per image) or ``"frame"`` (the whole frame, both hands).
    input_size
        ``(W, H)`` of the input image, pixels.
    output
        ``"heatmap"`` ``(N, 21, h, w)`` or ``"regression"`` (``(N, 21, 3)`` or ``(N, 2, 21, 3)``).
    mean, std
        Per channel, applied to ``rgb / 255`` in the order of ``channels``.
    channels
        ``"RGB"`` or ``"BGR"``: the order of the input's three planes.
    coordinates
        Regression ``x, y``: ``"normalized"`` (0..1 from edge to edge) or ``"pixels"`` of the input.
    heatmap_grid
        Where heatmap cell ``j`` sits in input pixels: ``"centered"`` ``(j + 0.5) * W / w - 0.5``
        or ``"scaled"`` ``j * W / w`` (MMPose's codecs).
    hand
        ``"any"``, or the one hand the model was trained on: the other hand's crops are mirrored
        left to right before the model sees them.
    """

    kind: str
    input_size: tuple[int, int]
    output: str
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    channels: str = "RGB"
    coordinates: str = "normalized"
    heatmap_grid: str = "centered"
    hand: str = "any"

    def mirrors(self, hand: int) -> bool:
        """Whether crops of ``hand`` (0 left, 1 right) are mirrored for this model."""
        return (self.hand == "right" and hand == 0) or (self.hand == "left" and hand == 1)


@dataclass
class KeypointModel:
    """An ONNX keypoint model, loaded and checked against the contract.

    Use :func:`load_keypoint_model` to make one.

    Attributes
    ----------
    path
        The ``.onnx`` file.
    contract
        How it is fed and read.
    providers
        The onnxruntime execution providers the session uses, best first.
    batch_size
        The model's fixed batch size, or ``None`` when it takes any.
    """

    path: Path
    contract: ModelContract
    session: ort.InferenceSession = field(repr=False)
    input_name: str
    output_name: str
    providers: list[str]
    batch_size: int | None = None

    def infer(self, images: np.ndarray) -> np.ndarray:
        """Run the model on ``(N, 3, H, W)`` float32 images; returns its first output, float32.

        A model with a fixed batch size is run in chunks of that size (the last one padded).
        """
        if len(images) == 0:
            return np.zeros((0, *self._output_tail()), np.float32)
        step = self.batch_size or len(images)
        outputs = []
        for start in range(0, len(images), step):
            chunk = images[start : start + step]
            padded = _pad_batch(chunk, step) if self.batch_size else chunk
            outputs.append(self._run(padded)[: len(chunk)])
        return np.concatenate(outputs).astype(np.float32, copy=False)

    def keypoints_in_input(self, images: np.ndarray) -> np.ndarray:
        """Keypoints in input pixels: ``(N, 21, 3)`` (crop) or ``(N, 2, 21, 3)`` (frame).

        The last axis is ``(x, y, score)``; ``x, y`` in pixels of the input image (integer
        coordinates are pixel centres), score in [0, 1].
        """
        raw = self.infer(images)
        if self.contract.output == "heatmap":
            return decode_heatmaps(raw, self.contract.input_size, self.contract.heatmap_grid)
        return regression_to_input_pixels(raw, self.contract.input_size, self.contract.coordinates)

    def _run(self, images: np.ndarray) -> np.ndarray:
        try:
            return np.asarray(self.session.run([self.output_name], {self.input_name: images})[0])
        except Exception as error:  # onnxruntime raises its own exception types
            raise InputError(
                self.path, f"inference failed on {images.shape} images ({_first_line(error)})"
            ) from None

    def _output_tail(self) -> tuple[int, ...]:
        if self.contract.kind == "frame":
            return (HANDS, JOINTS, 3)
        return (JOINTS, 3)


def execution_providers(device: str | None = None) -> list[tuple[str, dict[str, Any]] | str]:
    """The onnxruntime providers to ask for, best first, among those this build has.

    Parameters
    ----------
    device
        ``None``: CUDA when onnxruntime has it, else CPU. ``"cpu"``: CPU only. ``"cuda"`` or
        ``"cuda:N"``: CUDA (device ``N``), then CPU for the operators CUDA lacks.

    Raises
    ------
    InputError
        CUDA was asked for and this onnxruntime has no ``CUDAExecutionProvider``.
    """
    available = ort.get_available_providers()
    if device is None:
        wanted: list[tuple[str, dict[str, Any]] | str] = [
            "CUDAExecutionProvider",
            "CPUExecutionProvider",
        ]
        return [p for p in wanted if p in available] or available[:1]
    name, _, index = device.partition(":")
    if name == "cpu":
        return ["CPUExecutionProvider"]
    if name != "cuda" or (index and not index.isdigit()):
        raise InputError(None, f"device must be 'cpu', 'cuda' or 'cuda:N' (got {device!r})")
    if "CUDAExecutionProvider" not in available:
        raise InputError(
            None,
            "device 'cuda' was asked for but this onnxruntime has no CUDAExecutionProvider"
            f" (it has {', '.join(available)}); install onnxruntime-gpu",
        )
    cuda = ("CUDAExecutionProvider", {"device_id": int(index or 0)})
    return [cuda, "CPUExecutionProvider"]


def load_keypoint_model(
    path: str | os.PathLike[str], *, device: str | None = None
) -> KeypointModel:
    """Load an ONNX keypoint model and check it against the contract.

    Reads the sidecar ``<model>.json`` if there is one, and runs the model once on black images
    to learn (and check) its output layout.

    Parameters
    ----------
    path
        The ``.onnx`` file.
    device
        See :func:`execution_providers`.

    Raises
    ------
    InputError
        Naming the model (or its sidecar): missing, not ONNX, an input or output that does not
        match the contract (the message says what is expected), a bad sidecar.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such model file" if not path.exists() else "is not a file")
    sidecar = read_sidecar(path)
    session = open_session(path, device)
    input_name, input_size, batch_size = _input_layout(path, session, sidecar)
    contract = ModelContract(kind="crop", input_size=input_size, output="heatmap")
    contract = _with_sidecar(contract, sidecar)
    model = KeypointModel(
        path=path,
        contract=contract,
        session=session,
        input_name=input_name,
        output_name=session.get_outputs()[0].name,
        providers=list(session.get_providers()),
        batch_size=batch_size,
    )
    kind, output = _output_layout(model, sidecar)
    model.contract = replace(model.contract, kind=kind, output=output)
    if model.contract.kind == "frame" and model.contract.hand != "any":
        raise InputError(path.with_suffix(".json"), "'hand' applies to crop models only")
    return model


def read_sidecar(model_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The model's sidecar ``<model>.json`` as a checked dict (empty when there is none).

    Raises
    ------
    InputError
        Naming the sidecar: not JSON, not an object, an unknown key or a bad value.
    """
    path = Path(model_path).with_suffix(".json")
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"not a readable JSON file ({_first_line(error)})") from None
    if not isinstance(data, dict):
        raise InputError(path, "must hold a JSON object")
    unknown = sorted(set(data) - set(SIDECAR_KEYS))
    if unknown:
        raise InputError(
            path, f"unknown key {unknown[0]!r}; the keys are {', '.join(SIDECAR_KEYS)}"
        )
    for key, choices in _CHOICES.items():
        if key in data and data[key] not in choices:
            raise InputError(
                path, f"{key!r} must be one of {', '.join(choices)} (got {data[key]!r})"
            )
    for key in ("mean", "std"):
        if key in data:
            data[key] = _three_numbers(path, key, data[key], positive=key == "std")
    if "input_size" in data:
        data["input_size"] = _input_size(path, data["input_size"])
    return data


def _three_numbers(path: Path, key: str, value: Any, *, positive: bool) -> tuple[float, ...]:
    ok = (
        isinstance(value, list)
        and len(value) == 3
        and all(_is_number(v) and math.isfinite(v) for v in value)
    )
    if not ok or (positive and min(value) <= 0):
        kind = "positive " if positive else ""
        raise InputError(path, f"{key!r} must be three {kind}numbers (got {value!r})")
    return tuple(float(v) for v in value)


def _input_size(path: Path, value: Any) -> tuple[int, int]:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in value)
    )
    if not ok:
        raise InputError(path, f"'input_size' must be [width, height], at least 8 (got {value!r})")
    return int(value[0]), int(value[1])


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def open_session(path: Path, device: str | None, *, spinning: bool = True) -> ort.InferenceSession:
    """An onnxruntime session on ``device``; ``spinning=False`` keeps its worker threads from
    spinning between runs (for small models run one after another on a busy machine).

    Raises
    ------
    InputError
        Naming ``path`` when onnxruntime cannot load it.
    """
    options = ort.SessionOptions()
    options.log_severity_level = 3  # errors only: onnxruntime's warnings are not the user's
    if not spinning:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), options, providers=execution_providers(device))
    except InputError:
        raise
    except Exception as error:  # onnxruntime raises its own exception types
        raise InputError(path, f"not a usable ONNX model ({_first_line(error)})") from None


def _input_layout(
    path: Path, session: ort.InferenceSession, sidecar: dict[str, Any]
) -> tuple[str, tuple[int, int], int | None]:
    """The input's name, ``(W, H)`` and fixed batch size (``None`` when dynamic)."""
    inputs = session.get_inputs()
    if len(inputs) != 1:
        raise InputError(path, f"has {len(inputs)} inputs; expected {_EXPECTED_INPUT}")
    single = inputs[0]
    shape = list(single.shape)
    channels = shape[1] if len(shape) == 4 else None
    if (
        single.type != "tensor(float)"
        or len(shape) != 4
        or (isinstance(channels, int) and channels != 3)
    ):
        raise InputError(
            path,
            f"input {single.name!r} is {single.type} {_show_shape(shape)}; expected"
            f" {_EXPECTED_INPUT}",
        )
    static = tuple(d if isinstance(d, int) and d > 0 else None for d in (shape[3], shape[2]))
    size = sidecar.get("input_size")
    if size is None:
        if None in static:
            raise InputError(
                path,
                f"input {single.name!r} has no fixed size {_show_shape(shape)}; give "
                f"'input_size': [W, H] in {path.with_suffix('.json').name}",
            )
        size = static
    elif any(s is not None and s != v for s, v in zip(static, size, strict=True)):
        raise InputError(
            path.with_suffix(".json"),
            f"'input_size' {list(size)} differs from the model's input {_show_shape(shape)}",
        )
    batch = shape[0] if isinstance(shape[0], int) and shape[0] > 0 else None
    return single.name, (int(size[0]), int(size[1])), batch


def _with_sidecar(contract: ModelContract, sidecar: dict[str, Any]) -> ModelContract:
    keys = ("mean", "std", "channels", "coordinates", "heatmap_grid", "hand")
    return replace(contract, **{k: sidecar[k] for k in keys if k in sidecar})


def _output_layout(model: KeypointModel, sidecar: dict[str, Any]) -> tuple[str, str]:
    """Run the model on black images; return ``(kind, output)`` from its output's shape."""
    width, height = model.contract.input_size
    batch = model.batch_size or 2
    raw = model._run(np.zeros((batch, 3, height, width), np.float32))
    layout = _layout_of(raw.shape, batch)
    if layout is None:
        raise InputError(
            model.path,
            f"output {model.output_name!r} is {_show_shape(raw.shape)} for {batch} images;"
            f" expected {_EXPECTED_OUTPUT}",
        )
    kind, output = layout
    for key, value in (("kind", kind), ("output", output)):
        if key in sidecar and sidecar[key] != value:
            raise InputError(
                model.path.with_suffix(".json"),
                f"says {key} {sidecar[key]!r} but the model's output {_show_shape(raw.shape)}"
                f" is a {value} layout",
            )
    return kind, output


def _layout_of(shape: tuple[int, ...], batch: int) -> tuple[str, str] | None:
    """``(kind, output)`` that an output of ``shape`` for ``batch`` images has, or ``None``."""
    if len(shape) < 2 or shape[0] != batch:
        return None
    tail = tuple(shape[1:])
    if tail == (HANDS, JOINTS, 3):
        return "frame", "regression"
    if tail == (JOINTS, 3):
        return "crop", "regression"
    if len(tail) == 3 and tail[0] == JOINTS and min(tail[1:]) >= 2:
        return "crop", "heatmap"
    return None


def _pad_batch(images: np.ndarray, size: int) -> np.ndarray:
    if len(images) == size:
        return images
    pad = np.zeros((size - len(images), *images.shape[1:]), images.dtype)
    return np.concatenate([images, pad])


def _show_shape(shape: Sequence[Any]) -> str:
    return "(" + ", ".join("?" if d is None or d == "" else str(d) for d in shape) + ")"


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return " ".join(text[0].split()) if text else type(error).__name__


# --------------------------------------------------------------------------------------------
# Decoding outputs


def decode_heatmaps(
    heatmaps: np.ndarray, input_size: tuple[int, int], grid: str = "centered"
) -> np.ndarray:
    """Keypoints from heatmaps: argmax, refined to sub-pixel by a parabola through the peak.

    Along each axis the peak and its two neighbours are fitted with a parabola: on their
    logarithms when all three are positive (exact for a Gaussian blob), else on the values.
    The offset is clamped to half a cell; at the heatmap's border that axis is not refined.
    The score is the peak's height on the same fit (the product of the two axes' fitted peaks
    over the sampled one), clipped to [0, 1]: it does not drop when the peak falls between cells.

    Parameters
    ----------
    heatmaps
        ``(N, J, h, w)``.
    input_size
        ``(W, H)`` of the model input the heatmaps cover, pixels.
    grid
        ``"centered"``: cell ``j`` is at input pixel ``(j + 0.5) * W / w - 0.5``;
        ``"scaled"``: at ``j * W / w``.

    Returns
    -------
    numpy.ndarray
        ``(N, J, 3)``: ``x, y`` in input pixels and the peak height in [0, 1] as score.
        A heatmap that is not finite everywhere gives NaN and score 0.
    """
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    n, joints, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, joints, h * w)
    finite = np.isfinite(flat).all(axis=-1)
    if not finite.all():
        flat = np.where(np.isfinite(flat), flat, -np.inf)
    peak = np.argmax(flat, axis=-1)
    row, col = np.divmod(peak, w)
    value = np.take_along_axis(flat, peak[..., None], axis=-1)[..., 0].astype(np.float64)
    dx, height_x = _parabola_peak(heatmaps, row, col, axis=1)
    dy, height_y = _parabola_peak(heatmaps, row, col, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(value > 0, height_x * height_y / value, value)
    stride_x, stride_y = input_size[0] / w, input_size[1] / h
    shift = 0.5 if grid == "centered" else 0.0
    x = (col + dx + shift) * stride_x - shift
    y = (row + dy + shift) * stride_y - shift
    score = np.clip(np.where(finite, value, 0.0), 0.0, 1.0)
    out = np.stack([x, y, score], axis=-1)
    out[~finite, :2] = np.nan
    return out.astype(np.float32)


def _parabola_peak(
    heatmaps: np.ndarray, row: np.ndarray, col: np.ndarray, axis: int
) -> tuple[np.ndarray, np.ndarray]:
    """The peak's sub-cell offset along ``axis`` (0: rows, 1: columns) and its fitted height.

    Returns ``(N, J)`` offsets in [-0.5, 0.5] cells and ``(N, J)`` heights (the sampled peak
    where the fit does not apply).
    """
    n, joints, h, w = heatmaps.shape
    length = (h, w)[axis]
    centre = (row, col)[axis]
    inside = (centre > 0) & (centre < length - 1)
    lo = np.clip(centre - 1, 0, length - 1)
    hi = np.clip(centre + 1, 0, length - 1)
    ii, jj = np.meshgrid(np.arange(n), np.arange(joints), indexing="ij")

    def at(index: np.ndarray) -> np.ndarray:
        return heatmaps[ii, jj, index, col] if axis == 0 else heatmaps[ii, jj, row, index]

    values = [at(index).astype(np.float64) for index in (lo, centre, hi)]
    positive = (values[0] > 0) & (values[1] > 0) & (values[2] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        left, mid, right = (
            np.where(positive, np.log(np.where(positive, v, 1.0)), v) for v in values
        )
        curvature = left - 2 * mid + right
        offset = 0.5 * (left - right) / curvature
    good = inside & (curvature < 0) & np.isfinite(offset)
    offset = np.where(good, np.clip(offset, -0.5, 0.5), 0.0)
    fitted = mid + 0.5 * (right - left) * offset + 0.5 * curvature * offset**2
    fitted = np.where(positive, np.exp(np.where(positive, fitted, 0.0)), fitted)
    return offset, np.where(good, fitted, values[1])


def regression_to_input_pixels(
    raw: np.ndarray, input_size: tuple[int, int], coordinates: str = "normalized"
) -> np.ndarray:
    """``(..., 3)`` regression ``(x, y, score)`` -> input pixels and a score in [0, 1].

    ``"normalized"``: ``x`` 0 is the input's left edge and 1 its right edge, so pixel
    ``x * W - 0.5``; ``"pixels"``: taken as they are. Non-finite values give NaN and score 0.
    """
    out = np.array(raw, dtype=np.float64)
    if coordinates == "normalized":
        out[..., 0] = out[..., 0] * input_size[0] - 0.5
        out[..., 1] = out[..., 1] * input_size[1] - 0.5
    bad = ~np.isfinite(out).all(axis=-1)
    out[..., 2] = np.clip(np.nan_to_num(out[..., 2], nan=0.0), 0.0, 1.0)
    out[bad] = [np.nan, np.nan, 0.0]
    return out.astype(np.float32)


# --------------------------------------------------------------------------------------------
# Crops: boxes and affine maps


def box_from_keypoints(
    xy: np.ndarray,
    score: np.ndarray,
    aspect: float,
    *,
    margin: float = DEFAULT_MARGIN,
    min_size: float = DEFAULT_MIN_CROP_PX,
) -> np.ndarray:
    """The crop around one hand's keypoints.

    Parameters
    ----------
    xy
        ``(21, 2)`` pixels (NaN where missing).
    score
        ``(21,)``: joints below :data:`MIN_JOINT_SCORE_FOR_BOX` are left out unless fewer than
        two pass.
    aspect
        Width over height of the model input; the box has the same.
    margin
        The box is the keypoints' bounding box times this (on its longer side for the aspect).
    min_size
        Smallest box side, pixels.

    Returns
    -------
    numpy.ndarray
        ``(4,)`` ``(cx, cy, width, height)`` in pixels, all NaN when no joint is finite.
    """
    finite = np.isfinite(xy).all(axis=-1)
    use = finite & (score >= MIN_JOINT_SCORE_FOR_BOX)
    if use.sum() < 2:
        use = finite
    if not use.any():
        return np.full(4, np.nan)
    lo, hi = xy[use].min(axis=0), xy[use].max(axis=0)
    extent_w, extent_h = hi - lo
    width = max(extent_w * margin, extent_h * margin * aspect, min_size, min_size * aspect)
    centre = (lo + hi) / 2
    return np.array([centre[0], centre[1], width, width / aspect])


def box_from_corners(corners: Sequence[float], aspect: float, min_size: float) -> np.ndarray:
    """A user's box ``(x0, y0, x1, y1)`` grown to ``aspect`` (and ``min_size``): ``(4,)``."""
    x0, y0, x1, y1 = (float(v) for v in corners)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        return np.full(4, np.nan)
    width = max(abs(x1 - x0), abs(y1 - y0) * aspect, min_size, min_size * aspect)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, width, width / aspect])


def crop_affine(box: np.ndarray, input_size: tuple[int, int], mirror: bool = False) -> np.ndarray:
    """``(2, 3)`` map from frame pixels to crop-input pixels for a ``(cx, cy, w, h)`` box.

    The box's edges go to the input's edges (``-0.5`` and ``W - 0.5``); ``mirror`` flips the
    crop left to right (input ``x -> W - 1 - x``).
    """
    cx, cy, bw, bh = box
    width, height = input_size
    sx, sy = width / bw, height / bh
    affine = np.array([[sx, 0.0, -(cx - bw / 2) * sx - 0.5], [0.0, sy, -(cy - bh / 2) * sy - 0.5]])
    if mirror:
        affine[0] = [-affine[0, 0], 0.0, width - 1 - affine[0, 2]]
    return affine


def letterbox_affine(frame_size: tuple[int, int], input_size: tuple[int, int]) -> np.ndarray:
    """``(2, 3)`` map from frame pixels to the input of a whole-frame model.

    The frame is scaled to fit ``input_size`` whole, keeping its aspect, and centred; the rest
    is black.
    """
    (fw, fh), (width, height) = frame_size, input_size
    scale = min(width / fw, height / fh)
    ox, oy = (width - fw * scale) / 2, (height - fh * scale) / 2
    return np.array([[scale, 0.0, 0.5 * scale - 0.5 + ox], [0.0, scale, 0.5 * scale - 0.5 + oy]])


def input_to_frame(points: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Input pixels ``(N, ..., 2)`` back to frame pixels through each image's ``(N, 2, 3)`` map."""
    count = len(affine)
    inverse = np.linalg.inv(affine[:, :, :2])
    offset = affine[:, :, 2].reshape(count, *([1] * (points.ndim - 2)), 2)
    flat = (points - offset).reshape(count, -1, 2)
    return np.einsum("nij,nkj->nki", inverse, flat).reshape(points.shape)


class _FramePyramid:
    """A frame and its halvings (``cv2.pyrDown``), made as crops need them."""

    def __init__(self, rgb: np.ndarray) -> None:
        self.levels = [rgb]

    def warp(self, affine: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
        """Sample the input image for ``affine`` (frame -> input): ``(H, W, 3)`` uint8.

        When the map shrinks by more than half, a halved frame is sampled instead, so that
        bilinear sampling does not alias. ``pyrDown`` maps pixel ``x`` to ``x / 2``.
        """
        shrink = math.sqrt(abs(np.linalg.det(affine[:, :2])))
        level = max(0, min(math.floor(math.log2(1.0 / shrink)), 8)) if shrink < 0.5 else 0
        while len(self.levels) <= level:
            self.levels.append(cv2.pyrDown(self.levels[-1]))
        scaled = affine.copy()
        scaled[:, :2] *= 2.0**level
        return cv2.warpAffine(
            self.levels[level],
            scaled,
            input_size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0),
        )


def normalize_images(rgb: np.ndarray, contract: ModelContract) -> np.ndarray:
    """``(N, H, W, 3)`` uint8 RGB -> the model's ``(N, 3, H, W)`` float32 input.

    ``(value / 255 - mean) / std`` per plane, in the order of ``contract.channels``.
    """
    planes = rgb.transpose(0, 3, 1, 2)
    if contract.channels == "BGR":
        planes = planes[:, ::-1]
    std = np.asarray(contract.std, np.float32)
    scale = (1.0 / (255.0 * std)).reshape(1, 3, 1, 1)
    offset = (-np.asarray(contract.mean, np.float32) / std).reshape(1, 3, 1, 1)
    out = np.empty(planes.shape, np.float32)
    np.multiply(planes, scale, out=out)
    out += offset
    return out


# --------------------------------------------------------------------------------------------
# Running a model on frames


@dataclass(frozen=True)
class TrackingOptions:
    """How crops follow the hands (see :func:`detect_video`).

    Attributes
    ----------
    margin
        The crop is the previous frame's keypoints' bounding box times this.
    min_crop_px
        Smallest crop side, frame pixels.
    min_hand_score
        A hand whose 21 scores average below this is not detected (NaN, score 0).
    max_passes
        Batched runs per batch at most; ``None``: as many as the batch has frames, which makes
        the result that of frame-by-frame tracking. Fewer trade accuracy on fast motion for time.
    """

    margin: float = DEFAULT_MARGIN
    min_crop_px: float = DEFAULT_MIN_CROP_PX
    min_hand_score: float = DEFAULT_MIN_HAND_SCORE
    max_passes: int | None = None


def detect_frames_whole(
    frames: Sequence[_FramePyramid] | Sequence[np.ndarray], model: KeypointModel
) -> np.ndarray:
    """Run a whole-frame model on frames: ``(N, 2, 21, 3)`` ``(x, y, score)`` in frame pixels."""
    pyramids = [f if isinstance(f, _FramePyramid) else _FramePyramid(f) for f in frames]
    if not pyramids:
        return np.zeros((0, HANDS, JOINTS, 3), np.float32)
    height, width = pyramids[0].levels[0].shape[:2]
    affine = letterbox_affine((width, height), model.contract.input_size)
    rgb = np.stack([p.warp(affine, model.contract.input_size) for p in pyramids])
    found = model.keypoints_in_input(normalize_images(rgb, model.contract)).astype(np.float64)
    affines = np.repeat(affine[None], len(pyramids), axis=0)
    found[..., :2] = input_to_frame(found[..., :2], affines)
    return found.astype(np.float32)


def detect_crops(
    frames: Sequence[_FramePyramid],
    requests: Sequence[tuple[int, int, np.ndarray]],
    model: KeypointModel,
) -> np.ndarray:
    """Run a crop model on ``(frame index, hand, box)`` requests in one batch.

    Returns
    -------
    numpy.ndarray
        ``(len(requests), 21, 3)`` ``(x, y, score)``, ``x, y`` in frame pixels.
    """
    if not requests:
        return np.zeros((0, JOINTS, 3), np.float32)
    size = model.contract.input_size
    affines = np.stack(
        [crop_affine(box, size, model.contract.mirrors(hand)) for _, hand, box in requests]
    )
    rgb = np.stack(
        [frames[k].warp(a, size) for (k, _, _), a in zip(requests, affines, strict=True)]
    )
    found = model.keypoints_in_input(normalize_images(rgb, model.contract)).astype(np.float64)
    found[..., :2] = input_to_frame(found[..., :2], affines)
    return found.astype(np.float32)


@dataclass
class _HandState:
    """What tracking knows of one hand entering a batch."""

    last_box: np.ndarray  # (4,) box from the previous frame's keypoints, NaN if not detected
    memory: np.ndarray  # (4,) the last box known at all (an initial box, or an older frame's)


class _Tracker:
    """Crop-model tracking over a video, batch by batch (see the module's notes)."""

    def __init__(
        self,
        model: KeypointModel,
        detector: KeypointModel | None,
        initial_boxes: np.ndarray | None,
        options: TrackingOptions,
    ) -> None:
        self.model, self.detector, self.options = model, detector, options
        width, height = model.contract.input_size
        self.aspect = width / height
        boxes = np.full((HANDS, 4), np.nan) if initial_boxes is None else initial_boxes
        self.hands = [
            _HandState(
                np.full(4, np.nan), box_from_corners(boxes[h], self.aspect, options.min_crop_px)
            )
            for h in range(HANDS)
        ]

    def run_batch(self, frames: list[_FramePyramid]) -> tuple[np.ndarray, np.ndarray]:
        """Track through ``frames``: ``xy`` (B, 2, 21, 2), ``score`` (B, 2, 21)."""
        count = len(frames)
        found = np.full((count, HANDS, JOINTS, 3), np.nan)
        found[..., 2] = 0.0
        used = np.full((count, HANDS, 4), np.nan)
        detected = np.full((count, HANDS, 4), np.nan)
        have_detection = np.zeros(count, bool)
        passes = self.options.max_passes or count
        for attempt in range(passes):
            wanted = self._wanted_boxes(found, detected, have_detection, frames, attempt == 0)
            rerun = _boxes_differ(wanted, used)
            if not rerun.any():
                break
            requests = [(k, h, wanted[k, h]) for k, h in zip(*np.nonzero(rerun), strict=True)]
            runnable = [r for r in requests if np.isfinite(r[2]).all()]
            for k, h, _ in requests:
                found[k, h] = [np.nan, np.nan, 0.0]
            if runnable:
                results = detect_crops(frames, runnable, self.model)
                for (k, h, _), result in zip(runnable, results, strict=True):
                    found[k, h] = result
            used[rerun] = wanted[rerun]
            found = self._clean(found, used)
        self._advance(found)
        return found[..., :2].astype(np.float32), found[..., 2].astype(np.float32)

    def _valid(self, hand_found: np.ndarray) -> bool:
        return bool(np.mean(hand_found[:, 2]) >= self.options.min_hand_score)

    def _box(self, hand_found: np.ndarray) -> np.ndarray:
        return box_from_keypoints(
            hand_found[:, :2],
            hand_found[:, 2],
            self.aspect,
            margin=self.options.margin,
            min_size=self.options.min_crop_px,
        )

    def _wanted_boxes(self, found, detected, have_detection, frames, first_pass) -> np.ndarray:
        """``(B, 2, 4)``: each frame's crop from its previous frame (see the module's notes)."""
        need = self._scan(found, detected, first_pass, need_only=True)
        missing = need & ~have_detection
        if self.detector is not None and missing.any():
            indices = np.nonzero(missing)[0]
            whole = detect_frames_whole([frames[k] for k in indices], self.detector)
            for k, hands in zip(indices, whole, strict=True):
                for h in range(HANDS):
                    if self._valid(hands[h]):
                        detected[k, h] = self._box(hands[h])
            have_detection[indices] = True
        return self._scan(found, detected, first_pass, need_only=False)

    def _scan(self, found, detected, first_pass, *, need_only):
        """Walk the batch in order; ``need_only``: which frames want the detector, (B,) bool."""
        count = len(found)
        wanted = np.full((count, HANDS, 4), np.nan)
        need = np.zeros(count, bool)
        for h, state in enumerate(self.hands):
            last, memory = state.last_box, state.memory
            for k in range(count):
                if np.isfinite(last).all():
                    wanted[k, h] = last
                else:
                    need[k] = True
                    box = detected[k, h]
                    wanted[k, h] = box if np.isfinite(box).all() else memory
                if not first_pass:
                    ok = self._valid(found[k, h])
                    last = self._box(found[k, h]) if ok else np.full(4, np.nan)
                    memory = last if ok else memory
        return need if need_only else wanted

    def _clean(self, found: np.ndarray, used: np.ndarray) -> np.ndarray:
        """Blank hands below the score threshold, and the weaker of two hands that coincide."""
        for k in range(len(found)):
            valid = [self._valid(found[k, h]) for h in range(HANDS)]
            if all(valid):
                gap = np.nanmean(np.linalg.norm(found[k, 0, :, :2] - found[k, 1, :, :2], axis=-1))
                size = np.nanmax(used[k, :, 2])
                if np.isfinite(gap) and gap < SAME_HAND_FRACTION * size:
                    weaker = int(np.mean(found[k, 0, :, 2]) > np.mean(found[k, 1, :, 2]))
                    valid[weaker] = False
            for h in range(HANDS):
                if not valid[h]:
                    found[k, h] = [np.nan, np.nan, 0.0]
        found[found[..., 2] <= 0.0] = [np.nan, np.nan, 0.0]
        return found

    def _advance(self, found: np.ndarray) -> None:
        for h, state in enumerate(self.hands):
            for k in range(len(found)):
                ok = self._valid(found[k, h])
                state.last_box = self._box(found[k, h]) if ok else np.full(4, np.nan)
                if ok:
                    state.memory = state.last_box


def _boxes_differ(wanted: np.ndarray, used: np.ndarray) -> np.ndarray:
    """``(B, 2)`` True where the crop asked for is not (about) the one used."""
    have_wanted = np.isfinite(wanted).all(axis=-1)
    have_used = np.isfinite(used).all(axis=-1)
    with np.errstate(invalid="ignore"):
        size = np.where(have_used, used[..., 2], 1.0)
        moved = np.abs(wanted[..., :2] - used[..., :2]).max(axis=-1) > BOX_TOLERANCE * size
        grew = np.abs(wanted[..., 2] / size - 1.0) > BOX_TOLERANCE
    both = have_wanted & have_used
    return (have_wanted != have_used) | (both & (moved | grew))


def _blank_low_scores(found: np.ndarray, min_hand_score: float) -> np.ndarray:
    """``(N, 2, 21, 3)``: hands scoring below the threshold (and 0-score joints) blanked."""
    found = np.array(found, dtype=np.float64)
    weak = found[..., 2].mean(axis=-1) < min_hand_score
    found[weak] = [np.nan, np.nan, 0.0]
    found[found[..., 2] <= 0.0] = [np.nan, np.nan, 0.0]
    return found


def detect_video(
    video_path: str | os.PathLike[str],
    model: KeypointModel | str | os.PathLike[str],
    *,
    detector: KeypointModel | str | os.PathLike[str] | None = None,
    initial_boxes: np.ndarray | Sequence[Sequence[float]] | None = None,
    batch: int = 16,
    options: TrackingOptions | None = None,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Detect both hands' keypoints in every frame of a video.

    Parameters
    ----------
    video_path
        The video, read frame by frame in order with :class:`pipeline.data.video.VideoReader`.
    model
        A crop or whole-frame model (:func:`load_keypoint_model`, or its path).
    detector
        A whole-frame model that finds a hand for the crop model when the previous frame has
        none (the first frame, or after the hand was lost). Only with a crop model.
    initial_boxes
        ``(2, 4)`` ``(x0, y0, x1, y1)`` pixels per hand (left, right; NaN rows for none): where
        a crop model starts looking (the crop itself, grown to the input's aspect ratio). A
        lost hand is looked for where it was last seen, and by the detector if there is one.
    batch
        Frames per batch: all their crops go through the model together. Memory grows with it
        (the batch's frames are kept: 16 frames of 4K are 400 MB).
    options
        Crop margin, smallest crop, score threshold and re-runs (:class:`TrackingOptions`).
    progress
        Reports once per batch; cancelling stops at the next batch.

    Returns
    -------
    xy
        ``(F, 2, 21, 2)`` float32 pixels in the video's frames, NaN where not detected.
    score
        ``(F, 2, 21)`` float32 in [0, 1], 0 where not detected. A hand whose scores average
        below ``options.min_hand_score`` is not detected.

    Raises
    ------
    InputError
        The video or a model cannot be used, or a crop model has nothing to start from
        (neither ``detector`` nor ``initial_boxes``).
    """
    progress = progress or no_progress()
    options = options or TrackingOptions()
    model = model if isinstance(model, KeypointModel) else load_keypoint_model(model)
    if detector is not None and not isinstance(detector, KeypointModel):
        detector = load_keypoint_model(detector)
    boxes = _check_start(model, detector, initial_boxes)
    if batch < 1:
        raise ValueError(f"batch must be at least 1, got {batch}")
    with VideoReader(video_path) as reader:
        count = reader.frame_count
        xy = np.full((count, HANDS, JOINTS, 2), np.nan, np.float32)
        score = np.zeros((count, HANDS, JOINTS), np.float32)
        tracker = (
            None if model.contract.kind == "frame" else _Tracker(model, detector, boxes, options)
        )
        name = Path(video_path).name
        progress(0.0, f"{name}: detecting hands")
        for start in range(0, count, batch):
            frames = [
                _FramePyramid(reader.frame(i)) for i in range(start, min(start + batch, count))
            ]
            if tracker is None:
                found = _blank_low_scores(
                    detect_frames_whole(frames, model), options.min_hand_score
                )
                batch_xy, batch_score = found[..., :2], found[..., 2]
            else:
                batch_xy, batch_score = tracker.run_batch(frames)
            xy[start : start + len(frames)] = batch_xy
            score[start : start + len(frames)] = batch_score
            done = start + len(frames)
            progress(done / count, f"{name}: frame {done} of {count}")
    return xy, score


def _check_start(
    model: KeypointModel,
    detector: KeypointModel | None,
    initial_boxes: np.ndarray | Sequence[Sequence[float]] | None,
) -> np.ndarray | None:
    if model.contract.kind == "frame":
        if detector is not None:
            raise InputError(detector.path, "a whole-frame model needs no detector")
        return None
    if detector is not None and detector.contract.kind != "frame":
        raise InputError(detector.path, "the detector must be a whole-frame model, (N, 2, 21, 3)")
    boxes = None
    if initial_boxes is not None:
        boxes = np.asarray(initial_boxes, dtype=np.float64)
        if boxes.shape != (HANDS, 4):
            raise InputError(
                None, f"initial boxes must be (2, 4) (x0, y0, x1, y1) per hand, got {boxes.shape}"
            )
    if detector is None and (boxes is None or not np.isfinite(boxes).all(axis=1).any()):
        raise InputError(
            model.path,
            "is a crop model: it needs a whole-frame detector or initial hand boxes to find the"
            " hands in the first frame",
        )
    return boxes


# --------------------------------------------------------------------------------------------
# A session


def run_detection(
    capture: Capture,
    model_path: str | os.PathLike[str] | None = None,
    *,
    detector_path: str | os.PathLike[str] | None = None,
    cameras: Sequence[str] | None = None,
    initial_boxes: Mapping[str, np.ndarray] | None = None,
    device: str | None = None,
    batch: int = 16,
    options: TrackingOptions | None = None,
    progress: Progress | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Detect hand keypoints in the videos of a session's cameras.

    Parameters
    ----------
    capture
        The loaded session (:func:`pipeline.data.capture.load_capture`).
    model_path, detector_path
        The keypoint model and, for a crop model, an optional whole-frame detector.
        ``model_path=None``: the built-in MediaPipe Hands detector
        (:mod:`pipeline.reconstruction.mediapipe_hands`), which brings its own palm detector.
    cameras
        The cameras to detect in (default: all of the session's). Each needs a video whose
        frame size matches its calibration.
    initial_boxes
        Per camera, ``(2, 4)`` start boxes for a crop model (see :func:`detect_video`).
    device
        ``None`` (CUDA if onnxruntime has it), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    batch, options, progress
        As for :func:`detect_video`.

    Returns
    -------
    dict
        camera name -> ``(xy (F_c, 2, 21, 2), score (F_c, 2, 21))``, ready for
        :func:`write_keypoints2d`.

    Raises
    ------
    InputError
        A camera without a video, a video that does not match its calibration, a bad model.
    """
    progress = progress or no_progress()
    session = capture.session
    names = list(session.cameras if cameras is None else cameras)
    videos = _checked_videos(capture, names)
    if model_path is None:
        return _run_builtin(videos, detector_path, device, progress)
    model = load_keypoint_model(model_path, device=device)
    detector = None if detector_path is None else load_keypoint_model(detector_path, device=device)
    boxes = dict(initial_boxes or {})
    results = {}
    for i, name in enumerate(names):
        part = progress.part(i / len(names), (i + 1) / len(names))
        results[name] = detect_video(
            videos[name],
            model,
            detector=detector,
            initial_boxes=boxes.get(name),
            batch=batch,
            options=options,
            progress=part,
        )
    progress(1.0, "hands detected")
    return results


def _run_builtin(
    videos: Mapping[str, Path],
    detector_path: str | os.PathLike[str] | None,
    device: str | None,
    progress: Progress,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:func:`run_detection` with the built-in detector, camera by camera."""
    # imported here: mediapipe_hands builds on this module
    from pipeline.reconstruction.mediapipe_hands import MediaPipeHands, detect_video_mediapipe

    if detector_path is not None:
        raise InputError(
            Path(detector_path), "a detector goes with --model: the built-in model has its own"
        )
    detector = MediaPipeHands(device=device)
    results = {}
    for i, (name, video) in enumerate(videos.items()):
        part = progress.part(i / len(videos), (i + 1) / len(videos))
        results[name] = detect_video_mediapipe(video, detector, progress=part)
    progress(1.0, "hands detected")
    return results


def _checked_videos(capture: Capture, names: Sequence[str]) -> dict[str, Path]:
    session = capture.session
    unknown = [n for n in names if n not in session.cameras]
    if unknown:
        raise InputError(session.json_path, f"has no camera {unknown[0]!r}")
    videos = {}
    for name in names:
        path = session.video_path(name)
        if path is None:
            raise InputError(session.json_path, f"camera {name!r} has no video to detect hands in")
        with VideoReader(path) as reader:
            width, height = reader.size
        check_image_size(capture.calibration[name], width, height, path, session.calibration_path)
        videos[name] = path
    return videos
