"""The detect stage: ONNX keypoint models built here, run on short videos of bright dots.

The models compute their outputs from the image with a few fixed operators, so the true answer
is known: heatmap models are a Conv whose 21 kernels are Gaussians shifted by known offsets (each
joint's peak sits at the dot plus its offset), regression models take the intensity centroid
and add known offsets. The videos show Gaussian dots at known sub-pixel places.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from pipeline.core.errors import InputError
from pipeline.core.progress import Cancelled, Progress
from pipeline.data.calibration import save_calibration
from pipeline.data.capture import load_capture
from pipeline.data.keypoints2d import write_keypoints2d
from pipeline.data.video import VideoWriter
from pipeline.reconstruction import detect
from pipeline.reconstruction.detect import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ModelContract,
    TrackingOptions,
    crop_affine,
    decode_heatmaps,
    detect_video,
    execution_providers,
    input_to_frame,
    letterbox_affine,
    load_keypoint_model,
    normalize_images,
    run_detection,
)
from tests.sessions import make_calibration, write_minimal_session

FRAME_W, FRAME_H = 160, 120
DOT_SIGMA = 2.0
MIN_CROP = 48.0
OPTIONS = TrackingOptions(min_crop_px=MIN_CROP)
#: Measured: under 0.1 px on these videos; half a pixel of convention error shows.
TOLERANCE = 0.25
RNG = np.random.default_rng(7)
HEAT_OFFSETS = RNG.uniform(-3, 3, (21, 2))  # crop-input pixels
REG_OFFSETS = RNG.uniform(-0.04, 0.04, (21, 2))  # crop-normalized


# --------------------------------------------------------------------------------------------
# Models


def _const(name: str, value, dtype=np.float32) -> onnx.TensorProto:
    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def _save(path: Path, nodes, inits, input_shape, output: str, rank: int) -> Path:
    graph = helper.make_graph(
        nodes,
        "test",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, input_shape)],
        [helper.make_tensor_value_info(output, TensorProto.FLOAT, [None] * rank)],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _luminance_nodes(mean=IMAGENET_MEAN, std=IMAGENET_STD):
    """image (normalized) -> 'lum' (N, 1, H, W): the sum of the de-normalized channels."""
    nodes = [
        helper.make_node("Mul", ["image", "std"], ["scaled"]),
        helper.make_node("Add", ["scaled", "mean"], ["rgb"]),
        helper.make_node("ReduceSum", ["rgb", "axis1"], ["lum"], keepdims=1),
    ]
    inits = [
        _const("std", np.reshape(std, (1, 3, 1, 1))),
        _const("mean", np.reshape(mean, (1, 3, 1, 1))),
        _const("axis1", [1], np.int64),
    ]
    return nodes, inits


def heatmap_model(path: Path, *, size=64, stride=1, sigma=1.0, channels=21, batch="N") -> Path:
    """Heatmaps (N, 21, size/stride, size/stride): joint j peaks at the dot + HEAT_OFFSETS[j]."""
    radius = int(np.ceil(np.abs(HEAT_OFFSETS).max() + 3 * sigma))
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    weights = np.empty((channels, 3, 2 * radius + 1, 2 * radius + 1))
    for j in range(channels):
        dx, dy = HEAT_OFFSETS[j % 21]
        # Conv is a correlation: a kernel peaking at -d puts the output's peak at the dot + d.
        g = np.exp(-((xx + dx) ** 2 + (yy + dy) ** 2) / (2 * sigma**2))
        weights[j] = g / g.sum() / 3
    nodes = [
        helper.make_node("Mul", ["image", "std"], ["scaled"]),
        helper.make_node("Add", ["scaled", "mean"], ["rgb"]),
        helper.make_node("Conv", ["rgb", "w"], ["heat"], pads=[radius] * 4),
    ]
    inits = [
        _const("std", np.reshape(IMAGENET_STD, (1, 3, 1, 1))),
        _const("mean", np.reshape(IMAGENET_MEAN, (1, 3, 1, 1))),
        _const("w", weights),
    ]
    if stride > 1:
        pool = helper.make_node(
            "AveragePool", ["heat"], ["heatmaps"], kernel_shape=[stride] * 2, strides=[stride] * 2
        )
        nodes.append(pool)
    else:
        nodes.append(helper.make_node("Identity", ["heat"], ["heatmaps"]))
    return _save(path, nodes, inits, [batch, 3, size, size], "heatmaps", 4)


def _centroid_coords(width: int, height: int) -> np.ndarray:
    rows, cols = np.mgrid[0:height, 0:width]
    return np.stack([(cols.ravel() + 0.5) / width, (rows.ravel() + 0.5) / height], axis=1)


def regression_model(path: Path, *, size=(64, 48), batch="N", total=5.0) -> Path:
    """(N, 21, 3): the intensity² centroid (crop-normalized) + REG_OFFSETS, score from the mass."""
    width, height = size
    nodes, inits = _luminance_nodes()
    nodes += [
        helper.make_node("Mul", ["lum", "lum"], ["w2"]),
        helper.make_node("Reshape", ["w2", "flat_shape"], ["flat"]),
        helper.make_node("MatMul", ["flat", "coords"], ["moments"]),
        helper.make_node("ReduceSum", ["flat", "axis1"], ["mass"], keepdims=1),
        helper.make_node("Div", ["moments", "mass"], ["centre"]),
        helper.make_node("Unsqueeze", ["centre", "axis1"], ["centre3"]),
        helper.make_node("Add", ["centre3", "offsets"], ["xy"]),
        helper.make_node("Div", ["mass", "total"], ["ratio"]),
        helper.make_node("Clip", ["ratio", "zero", "one"], ["s"]),
        helper.make_node("Unsqueeze", ["s", "axis1"], ["s3"]),
        helper.make_node("Add", ["s3", "zeros"], ["score"]),
        helper.make_node("Concat", ["xy", "score"], ["keypoints"], axis=2),
    ]
    inits += [
        _const("flat_shape", [0, -1], np.int64),
        _const("coords", _centroid_coords(width, height)),
        _const("offsets", REG_OFFSETS),
        _const("total", total),
        _const("zero", 0.0),
        _const("one", 1.0),
        _const("zeros", np.zeros((21, 1))),
    ]
    return _save(path, nodes, inits, [batch, 3, height, width], "keypoints", 3)


def frame_model(path: Path, *, size=(64, 64), total=1.0) -> Path:
    """(N, 2, 21, 3): hand 0 the centroid in the input's left half, hand 1 in its right half."""
    width, height = size
    masks = np.zeros((2, height * width))
    cols = np.tile(np.arange(width), height)
    masks[0, cols < width / 2] = 1.0
    masks[1, cols >= width / 2] = 1.0
    nodes, inits = _luminance_nodes()
    nodes += [
        helper.make_node("Mul", ["lum", "lum"], ["w2"]),
        helper.make_node("Reshape", ["w2", "flat_shape"], ["flat"]),
        helper.make_node("Mul", ["flat", "masks"], ["halves"]),
        helper.make_node("MatMul", ["halves", "coords"], ["moments"]),
        helper.make_node("ReduceSum", ["halves", "axis2"], ["mass"], keepdims=1),
        helper.make_node("Div", ["moments", "mass"], ["centre"]),
        helper.make_node("Unsqueeze", ["centre", "axis2"], ["centre4"]),
        helper.make_node("Add", ["centre4", "offsets"], ["xy"]),
        helper.make_node("Div", ["mass", "total"], ["ratio"]),
        helper.make_node("Clip", ["ratio", "zero", "one"], ["s"]),
        helper.make_node("Unsqueeze", ["s", "axis3"], ["s4"]),
        helper.make_node("Add", ["s4", "zeros"], ["score"]),
        helper.make_node("Concat", ["xy", "score"], ["keypoints"], axis=3),
    ]
    inits += [
        _const("flat_shape", [0, 1, -1], np.int64),
        _const("masks", masks),
        _const("coords", _centroid_coords(width, height)),
        _const("axis2", [2], np.int64),
        _const("axis3", [3], np.int64),
        _const("offsets", REG_OFFSETS),
        _const("total", total),
        _const("zero", 0.0),
        _const("one", 1.0),
        _const("zeros", np.zeros((21, 1))),
    ]
    return _save(path, nodes, inits, ["N", 3, height, width], "keypoints", 4)


# --------------------------------------------------------------------------------------------
# Videos


def dot_image(centres, width=FRAME_W, height=FRAME_H) -> np.ndarray:
    """White Gaussian dots (sigma DOT_SIGMA px) at ``centres`` (rows of x, y; NaN: no dot)."""
    yy, xx = np.mgrid[0:height, 0:width]
    image = np.zeros((height, width))
    for x, y in centres:
        if np.isfinite(x):
            image += np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * DOT_SIGMA**2))
    grey = np.clip(np.round(255 * image), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def write_dots(path: Path, tracks: np.ndarray, size=(FRAME_W, FRAME_H)) -> Path:
    """A video of ``tracks`` (F, 2, 2): each frame shows the two dots."""
    with VideoWriter(path, 30, size, audio_rate=None, crf=12) as writer:
        for centres in tracks:
            writer.write_frame(dot_image(centres, *size))
    return path


def moving_dots(frames: int = 12) -> np.ndarray:
    """(F, 2, 2): left dot from (30.3, 50.6) by (+3, +1.2) px a frame, right from (131.2, 64.1)."""
    t = np.arange(frames)[:, None]
    left = np.array([30.3, 50.6]) + t * [3.0, 1.2]
    right = np.array([131.2, 64.1]) + t * [-2.0, 0.7]
    return np.stack([left, right], axis=1)


def start_boxes(tracks: np.ndarray, half: float = 10.0) -> np.ndarray:
    """(2, 4) boxes around the dots of the first frame."""
    return np.concatenate([tracks[0] - half, tracks[0] + half], axis=1)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("detect")


@pytest.fixture(scope="module")
def tracks() -> np.ndarray:
    return moving_dots()


@pytest.fixture(scope="module")
def video(folder, tracks) -> Path:
    return write_dots(folder / "dots.mp4", tracks)


def expected_crop_keypoints(tracks, offsets_px, *, mirror_left=False) -> np.ndarray:
    """(F, 2, 21, 2): dot + offset, offsets given in frame pixels."""
    offsets = np.stack([offsets_px, offsets_px])
    if mirror_left:
        offsets[0, :, 0] *= -1
    return tracks[:, :, None, :] + offsets[None]


# --------------------------------------------------------------------------------------------
# Decoding and geometry


@pytest.mark.parametrize("grid", ["centered", "scaled"])
def test_heatmaps_decode_to_sub_pixel_peaks(grid):
    stride, cells = 4, 16
    truth = RNG.uniform(2, cells - 3, (2, 21, 2))  # heatmap cells, fractional
    rows, cols = np.mgrid[0:cells, 0:cells]
    heat = np.exp(
        -((cols - truth[..., 0, None, None]) ** 2 + (rows - truth[..., 1, None, None]) ** 2) / 2.0
    )
    heat *= 0.8
    found = decode_heatmaps(heat, (64, 64), grid)
    shift = 0.5 if grid == "centered" else 0.0
    expected = (truth + shift) * stride - shift
    np.testing.assert_allclose(found[..., :2], expected, atol=0.02)
    np.testing.assert_allclose(found[..., 2], 0.8, atol=0.05)


def test_heatmap_decoding_survives_flat_and_broken_maps():
    heat = np.zeros((1, 21, 8, 8))
    heat[0, 1] = np.nan
    heat[0, 2, 0, 0] = 2.0  # a peak on the border, above 1
    found = decode_heatmaps(heat, (32, 32))
    assert np.isnan(found[0, 1, :2]).all() and found[0, 1, 2] == 0
    assert found[0, 2, 2] == 1.0
    np.testing.assert_allclose(found[0, 2, :2], [1.5, 1.5])
    assert found[0, 0, 2] == 0.0


@pytest.mark.parametrize("mirror", [False, True])
def test_crop_affine_maps_the_box_edges_to_the_input_edges(mirror):
    box = np.array([100.0, 50.0, 40.0, 30.0])  # cx, cy, w, h: x 80..120, y 35..65
    affine = crop_affine(box, (64, 48), mirror)
    edges = np.array([[80.0, 35.0], [120.0, 65.0]])
    mapped = edges @ affine[:, :2].T + affine[:, 2]
    np.testing.assert_allclose(mapped[:, 0], [63.5, -0.5] if mirror else [-0.5, 63.5])
    np.testing.assert_allclose(mapped[:, 1], [-0.5, 47.5])
    inside = RNG.uniform([80, 35], [120, 65], (5, 2))
    there = inside @ affine[:, :2].T + affine[:, 2]
    np.testing.assert_allclose(input_to_frame(there[None], affine[None])[0], inside)


def test_letterbox_centres_the_frame_and_keeps_its_aspect():
    affine = letterbox_affine((160, 120), (64, 64))
    edges = np.array([[-0.5, -0.5], [159.5, 119.5]]) @ affine[:, :2].T + affine[:, 2]
    np.testing.assert_allclose(edges, [[-0.5, 7.5], [63.5, 55.5]])


def test_normalization_follows_the_contract_and_the_sidecar():
    rgb = RNG.integers(0, 256, (2, 4, 5, 3), dtype=np.uint8)
    plain = ModelContract(kind="crop", input_size=(5, 4), output="heatmap")
    out = normalize_images(rgb, plain)
    assert out.shape == (2, 3, 4, 5) and out.dtype == np.float32
    expected = (rgb[0, 1, 2] / 255 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(out[0, :, 1, 2], expected, rtol=1e-5)
    bgr = ModelContract(
        kind="crop", input_size=(5, 4), output="heatmap", channels="BGR",
        mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0),
    )  # fmt: skip
    np.testing.assert_allclose(normalize_images(rgb, bgr)[1, :, 3, 4], rgb[1, 3, 4, ::-1] / 255)


# --------------------------------------------------------------------------------------------
# Loading models


def test_models_load_with_the_layout_their_output_shows(folder):
    heat = load_keypoint_model(heatmap_model(folder / "heat4.onnx", stride=4))
    assert (heat.contract.kind, heat.contract.output) == ("crop", "heatmap")
    assert heat.contract.input_size == (64, 64) and heat.batch_size is None
    reg = load_keypoint_model(regression_model(folder / "reg.onnx", batch=1))
    assert (reg.contract.kind, reg.contract.output, reg.batch_size) == ("crop", "regression", 1)
    assert reg.contract.input_size == (64, 48)
    whole = load_keypoint_model(frame_model(folder / "whole.onnx"))
    assert whole.contract.kind == "frame"
    assert whole.providers == ["CPUExecutionProvider"]


def test_a_fixed_batch_model_runs_in_chunks(folder):
    model = load_keypoint_model(regression_model(folder / "reg1.onnx", batch=1))
    images = RNG.normal(size=(3, 3, 48, 64)).astype(np.float32)
    out = model.infer(images)
    assert out.shape == (3, 21, 3)
    np.testing.assert_allclose(out[2], model.infer(images[2:])[0], rtol=1e-6)


def _bad_output_model(path: Path, shape) -> Path:
    node = helper.make_node("ConstantOfShape", ["shape"], ["out"])
    shape_init = _const("shape", shape, np.int64)
    graph = helper.make_graph(
        [node, helper.make_node("Identity", ["image"], ["unused"])],
        "bad",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [2, 3, 64, 64])],
        [
            helper.make_tensor_value_info("out", TensorProto.FLOAT, None),
            helper.make_tensor_value_info("unused", TensorProto.FLOAT, None),
        ],
        initializer=[shape_init],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_bad_models_are_refused_naming_the_file_and_the_contract(folder):
    with pytest.raises(InputError, match="no such model file"):
        load_keypoint_model(folder / "absent.onnx")
    garbage = folder / "garbage.onnx"
    garbage.write_bytes(b"not a model at all")
    with pytest.raises(InputError, match=r"garbage\.onnx: not a usable ONNX model"):
        load_keypoint_model(garbage)
    wrong = _bad_output_model(folder / "wrong.onnx", [2, 20, 16, 16])
    with pytest.raises(InputError, match=r"wrong\.onnx: output 'out' is \(2, 20, 16, 16\)") as e:
        load_keypoint_model(wrong)
    assert "(N, 21, h, w) heatmaps" in str(e.value)
    grey = heatmap_model(folder / "grey.onnx")
    grey_model = onnx.load(str(grey))
    grey_model.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 1
    onnx.save(grey_model, str(grey))
    with pytest.raises(InputError, match=r"grey\.onnx: input 'image' .*expected one input"):
        load_keypoint_model(grey)


def test_a_model_of_any_size_needs_its_size_in_the_sidecar(folder):
    path = heatmap_model(folder / "anysize.onnx")
    model = onnx.load(str(path))
    for d in (2, 3):
        model.graph.input[0].type.tensor_type.shape.dim[d].dim_param = "side"
    onnx.save(model, str(path))
    with pytest.raises(InputError, match=r"anysize\.onnx: .*no fixed size.*anysize\.json"):
        load_keypoint_model(path)
    (folder / "anysize.json").write_text(json.dumps({"input_size": [32, 32]}))
    loaded = load_keypoint_model(path)
    assert loaded.contract.input_size == (32, 32)


@pytest.mark.parametrize(
    ("sidecar", "problem"),
    [
        ("{", "not a readable JSON file"),
        ('{"mena": [0, 0, 0]}', "unknown key 'mena'"),
        ('{"std": [1, 0, 1]}', "'std' must be three positive numbers"),
        ('{"hand": "both"}', "'hand' must be one of any, right, left"),
        ('{"kind": "frame"}', "says kind 'frame' but the model's output"),
        ('{"input_size": [32, 32]}', "'input_size' \\[32, 32\\] differs"),
    ],
)
def test_bad_sidecars_are_refused(folder, sidecar, problem):
    path = heatmap_model(folder / "sided.onnx")
    (folder / "sided.json").write_text(sidecar)
    with pytest.raises(InputError, match=r"sided\.json: " + problem):
        load_keypoint_model(path)


def test_providers_prefer_cuda_when_onnxruntime_has_it(monkeypatch):
    assert execution_providers() == ["CPUExecutionProvider"]
    assert execution_providers("cpu") == ["CPUExecutionProvider"]
    with pytest.raises(InputError, match="no CUDAExecutionProvider"):
        execution_providers("cuda")
    with pytest.raises(InputError, match="device must be"):
        execution_providers("tpu")
    fake = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    monkeypatch.setattr(detect.ort, "get_available_providers", lambda: fake)
    assert execution_providers() == fake
    assert execution_providers("cuda:1") == [
        ("CUDAExecutionProvider", {"device_id": 1}),
        "CPUExecutionProvider",
    ]


# --------------------------------------------------------------------------------------------
# Running on videos


def test_heatmap_crops_track_moving_hands_across_batches(folder, video, tracks):
    model = heatmap_model(folder / "heat1.onnx")
    xy, score = detect_video(
        video, model, initial_boxes=start_boxes(tracks), batch=5, options=OPTIONS
    )
    assert xy.shape == (12, 2, 21, 2) and score.shape == (12, 2, 21)
    assert xy.dtype == np.float32 and score.dtype == np.float32
    # Crops are MIN_CROP px, the 64 px input: offsets shrink by MIN_CROP / 64 in the frame.
    expected = expected_crop_keypoints(tracks, HEAT_OFFSETS * MIN_CROP / 64)
    error = np.linalg.norm(xy - expected, axis=-1)
    assert error.max() < TOLERANCE, error.max()
    assert (score > 0.5).all() and (score <= 1).all()


def test_re_runs_make_batched_tracking_as_good_as_frame_by_frame(folder):
    t = np.arange(12)[:, None]
    fast = np.stack([[20.0, 30.0] + t * [8.0, 1.0], [30.0, 95.0] + t * [7.0, -1.0]], axis=1)
    path = write_dots(folder / "fast.mp4", fast)
    model = heatmap_model(folder / "heat_fast.onnx")
    expected = expected_crop_keypoints(fast, HEAT_OFFSETS * MIN_CROP / 64)
    xy, _ = detect_video(path, model, initial_boxes=start_boxes(fast), batch=6, options=OPTIONS)
    assert np.linalg.norm(xy - expected, axis=-1).max() < TOLERANCE
    # One pass crops the whole batch where the hands were before it: they run out of the crops.
    stale = TrackingOptions(min_crop_px=MIN_CROP, max_passes=1)
    _, score = detect_video(path, model, initial_boxes=start_boxes(fast), batch=6, options=stale)
    assert (score[4:6] == 0).all()


def test_strided_heatmaps_and_a_right_hand_model_mirror_left_crops(folder, video, tracks):
    model = heatmap_model(folder / "heat4r.onnx", stride=4)
    (folder / "heat4r.json").write_text(json.dumps({"hand": "right"}))
    xy, _ = detect_video(video, model, initial_boxes=start_boxes(tracks), batch=4, options=OPTIONS)
    expected = expected_crop_keypoints(tracks, HEAT_OFFSETS * MIN_CROP / 64, mirror_left=True)
    error = np.linalg.norm(xy - expected, axis=-1)
    assert error.max() < TOLERANCE, error.max()


def test_regression_crops_of_another_aspect_map_back_to_the_frame(folder, video, tracks):
    model = regression_model(folder / "reg_track.onnx", batch=1)
    xy, score = detect_video(
        video, model, initial_boxes=start_boxes(tracks), batch=6, options=OPTIONS
    )
    # A 64x48 input: the crop is MIN_CROP high and MIN_CROP * 4 / 3 wide.
    box = np.array([MIN_CROP * 4 / 3, MIN_CROP])
    expected = expected_crop_keypoints(tracks, REG_OFFSETS * box)
    error = np.linalg.norm(xy - expected, axis=-1)
    assert error.max() < TOLERANCE, error.max()
    assert (score == 1).all()


def test_a_whole_frame_model_is_letterboxed_and_mapped_back(folder, video, tracks):
    xy, score = detect_video(video, frame_model(folder / "whole_run.onnx"), batch=5)
    # The 160x120 frame is scaled by 0.4 into the 64x64 input.
    expected = expected_crop_keypoints(tracks, REG_OFFSETS * 64 / 0.4)
    error = np.linalg.norm(xy - expected, axis=-1)
    assert error.max() < TOLERANCE, error.max()
    assert (score > 0.5).all()


def test_a_lost_hand_is_blank_and_the_detector_finds_it_again(folder, tracks):
    hidden = moving_dots(10)
    hidden[3:6, 0] = np.nan  # the left hand leaves for three frames ...
    hidden[6:, 0] += [5.0, 45.0]  # ... and comes back elsewhere
    path = write_dots(folder / "lost.mp4", hidden)
    model = heatmap_model(folder / "heat_lost.onnx")
    expected = expected_crop_keypoints(hidden, HEAT_OFFSETS * MIN_CROP / 64)

    alone, alone_score = detect_video(
        path, model, initial_boxes=start_boxes(hidden), batch=4, options=OPTIONS
    )
    assert np.isnan(alone[3:6, 0]).all() and (alone_score[3:6, 0] == 0).all()
    assert np.isnan(alone[6:, 0]).all()  # too far from where it was last seen
    assert np.linalg.norm(alone[:3] - expected[:3], axis=-1).max() < TOLERANCE
    assert np.linalg.norm(alone[:, 1] - expected[:, 1], axis=-1).max() < TOLERANCE

    found, found_score = detect_video(
        path, model, detector=frame_model(folder / "finder.onnx"), batch=4, options=OPTIONS
    )
    assert np.isnan(found[3:6, 0]).all() and (found_score[3:6, 0] == 0).all()
    seen = np.isfinite(hidden[:, 0, 0])
    assert np.linalg.norm(found[seen] - expected[seen], axis=-1).max() < TOLERANCE


def test_a_crop_model_needs_somewhere_to_start(folder, video):
    model = heatmap_model(folder / "nowhere.onnx")
    with pytest.raises(InputError, match=r"nowhere\.onnx: is a crop model: it needs"):
        detect_video(video, model)
    with pytest.raises(InputError, match=r"whole-frame model"):
        detect_video(video, model, detector=model, options=OPTIONS)


def test_cancelling_stops_at_the_next_batch(folder, video, tracks):
    reports = []
    progress = Progress(lambda fraction, message: reports.append(fraction))
    progress.cancel()
    with pytest.raises(Cancelled):
        detect_video(video, frame_model(folder / "cancel.onnx"), progress=progress)
    seen = []
    detect_video(
        video, frame_model(folder / "cancel.onnx"), batch=5,
        progress=Progress(lambda fraction, message: seen.append((fraction, message))),
    )  # fmt: skip
    assert [round(f, 3) for f, _ in seen] == [0.0, round(5 / 12, 3), round(10 / 12, 3), 1.0]
    assert "dots.mp4: frame 12 of 12" in seen[-1][1]


# --------------------------------------------------------------------------------------------
# A session and keypoints2d.npz


def test_run_detection_covers_every_camera_and_writes_the_contract(folder, tracks):
    session = write_minimal_session(
        folder / "session", cameras=("cam0", "cam1"),
        videos={"cam0": "videos/cam0.mp4", "cam1": "videos/cam1.mp4"},
    )  # fmt: skip
    (session / "videos").mkdir()
    write_dots(session / "videos" / "cam0.mp4", tracks)
    write_dots(session / "videos" / "cam1.mp4", tracks[:7] + [5.0, -3.0])
    save_calibration(session / "calibration.toml", make_calibration(["cam0", "cam1"], (160, 120)))
    capture = load_capture(session)
    model = frame_model(folder / "session_model.onnx")
    arrays = run_detection(capture, model, device="cpu")
    assert list(arrays) == ["cam0", "cam1"]
    assert arrays["cam0"][0].shape == (12, 2, 21, 2) and arrays["cam1"][1].shape == (7, 2, 21)
    target = write_keypoints2d(session / "keypoints2d.npz", arrays, capture.session.cameras)
    with np.load(target) as saved:
        assert sorted(saved.files) == ["cam0/score", "cam0/xy", "cam1/score", "cam1/xy"]
        np.testing.assert_array_equal(saved["cam1/xy"], arrays["cam1"][0])
        assert saved["cam0/xy"].dtype == np.float32

    save_calibration(session / "calibration.toml", make_calibration(["cam0", "cam1"]))
    with pytest.raises(InputError, match=r"cam0\.mp4: frames are 160x120 but camera 'cam0'"):
        run_detection(load_capture(session), model)


def test_a_camera_without_video_cannot_be_detected(folder):
    session = write_minimal_session(folder / "novideo", cameras=("cam0", "cam1"))
    with pytest.raises(InputError, match=r"session\.json: camera 'cam0' has no video"):
        run_detection(load_capture(session), folder / "whatever.onnx")


def test_keypoints2d_blanks_missing_joints_and_refuses_wrong_arrays(folder):
    xy = RNG.uniform(0, 100, (4, 2, 21, 2))
    score = RNG.uniform(0, 1, (4, 2, 21))
    score[1, 0, 3] = 0.0
    xy[2, 1, 5, 0] = np.nan
    path = write_keypoints2d(folder / "k.npz", {"a": (xy, score)}, ["a"])
    with np.load(path) as saved:
        assert np.isnan(saved["a/xy"][1, 0, 3]).all() and np.isnan(saved["a/xy"][2, 1, 5]).all()
        assert saved["a/score"][2, 1, 5] == 0.0
        np.testing.assert_allclose(saved["a/xy"][0], xy[0], rtol=1e-6)
    with pytest.raises(ValueError, match="missing"):
        write_keypoints2d(folder / "k2.npz", {"a": (xy, score)}, ["a", "b"])
    with pytest.raises(ValueError, match=r"\(F, 2, 21, 2\)"):
        write_keypoints2d(folder / "k2.npz", {"a": (xy[:, 0], score)}, ["a"])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        write_keypoints2d(folder / "k2.npz", {"a": (xy, score * 2)}, ["a"])
    assert not (folder / "k2.npz").exists()


def test_the_detect_command_writes_and_names_the_keypoints(folder, tracks):
    import json

    from tests.test_cli import assert_one_line_error, run_main

    session = write_minimal_session(
        folder / "cli_session", cameras=("cam0", "cam1"),
        videos={"cam0": "videos/cam0.mp4", "cam1": "videos/cam1.mp4"},
    )  # fmt: skip
    (session / "videos").mkdir()
    write_dots(session / "videos" / "cam0.mp4", tracks)
    write_dots(session / "videos" / "cam1.mp4", tracks)
    save_calibration(session / "calibration.toml", make_calibration(["cam0", "cam1"], (160, 120)))
    model = frame_model(folder / "cli_model.onnx")
    result = run_main("detect", str(session), "--model", str(model), "--device", "cpu")
    assert result.returncode == 0, result.stderr
    assert json.loads((session / "session.json").read_text())["keypoints2d"] == "keypoints2d.npz"
    with np.load(session / "keypoints2d.npz") as saved:
        assert saved["cam1/xy"].shape == (12, 2, 21, 2)
    bad = run_main("detect", str(session), "--model", str(folder / "missing.onnx"))
    assert_one_line_error(bad, "missing.onnx")
