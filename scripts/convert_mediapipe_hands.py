"""Convert MediaPipe Hands' two TFLite models (the ``mediapipe==0.10.21`` wheel) to ONNX, once.

The built-in hand detector (``pipeline/reconstruction/mediapipe_hands.py``) runs the results
from ``resources/mediapipe_hands/``. This script is how they were made; nothing runs it at run
time. It reads the TFLite flatbuffers with the ``tflite`` parser and writes each operator as its
ONNX twin with ``onnx.helper``: the two models use only eleven operator types, so a converter of
our own is short, exact (float16 weights widened to float32, as TFLite's DEQUANTIZE does) and has
no dependency on TensorFlow.

Environment (its own, not the project's ``.venv``)::

    python3.11 -m venv /tmp/convert-env
    /tmp/convert-env/bin/pip install tflite==2.18.0 flatbuffers==26.12.11 onnx==1.23.2 \\
        numpy==2.4.6 onnxruntime==1.32.0 ai-edge-litert==2.3.0   # the last two only for --check
    /tmp/convert-env/bin/pip download --no-deps mediapipe==0.10.21 -d /tmp/mediapipe-wheel
    /tmp/convert-env/bin/python scripts/convert_mediapipe_hands.py \\
        /tmp/mediapipe-wheel/mediapipe-0.10.21-*.whl --check

Layout: TFLite is NHWC, the ONNX models are NCHW with a dynamic batch: input ``image``
``(N, 3, H, W)`` float32 RGB in [0, 1]. Outputs of the palm detector: ``regressors``
``(N, 2016, 18)`` and ``scores`` ``(N, 2016, 1)`` (logits). Outputs of the landmark model:
``keypoints`` ``(N, 21, 3)`` (x, y in input pixels, the hand presence as every joint's score: the
project's crop-regression layout), then the raw ``landmarks`` ``(N, 21, 3)`` (x, y, z input
pixels), ``presence`` ``(N, 1)``, ``handedness`` ``(N, 1)`` (both after the model's sigmoid) and
``world_landmarks`` ``(N, 21, 3)`` metres.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "resources" / "mediapipe_hands"
OPSET = 17
#: The wheel's members, their sha256 and the names written to resources/.
MODELS = {
    "palm_detection_full": (
        "mediapipe/modules/palm_detection/palm_detection_full.tflite",
        "1b14e9422c6ad006cde6581a46c8b90dd573c07ab7f3934b5589e7cea3f89a54",
    ),
    "hand_landmark_full": (
        "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
        "11c272b891e1a99ab034208e23937a8008388cf11ed2a9d776ed3d01d0ba00e3",
    ),
}
LICENSE_MEMBER = "mediapipe-0.10.21.dist-info/LICENSE"
HANDEDNESS_MEMBER = "mediapipe/modules/hand_landmark/handedness.txt"
JOINTS = 21
#: NHWC axis -> NCHW axis.
NHWC_TO_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1}
_OPS = {v: k for k, v in tflite.BuiltinOperator.__dict__.items() if not k.startswith("_")}
_SAME, _VALID = 0, 1  # tflite.Padding
_ACTIVATIONS = {0: None, 1: "Relu", 3: "Relu6"}


class Converter:
    """One TFLite subgraph written as an ONNX graph, NHWC activations turned NCHW."""

    def __init__(self, buffer: bytes) -> None:
        self.model = tflite.Model.GetRootAsModel(buffer, 0)
        self.graph = self.model.Subgraphs(0)
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self.dequantized: dict[int, int] = {}  # float32 tensor -> its float16 source
        self.counter = 0

    # -- tensors ------------------------------------------------------------------------------

    def name(self, index: int) -> str:
        return f"t{index}"

    def shape(self, index: int) -> list[int]:
        return self.graph.Tensors(index).ShapeAsNumpy().tolist()

    def constant(self, index: int) -> np.ndarray | None:
        """A tensor's constant value (float16 as stored), or ``None``."""
        index = self.dequantized.get(index, index)
        tensor = self.graph.Tensors(index)
        data = self.model.Buffers(tensor.Buffer()).DataAsNumpy()
        if isinstance(data, int) or data.size == 0:
            return None
        dtype = {
            tflite.TensorType.FLOAT32: np.float32,
            tflite.TensorType.FLOAT16: np.float16,
            tflite.TensorType.INT32: np.int32,
        }[tensor.Type()]
        return np.frombuffer(data.tobytes(), dtype).reshape(tensor.ShapeAsNumpy())

    def initializer(self, value: np.ndarray, hint: str = "c") -> str:
        """A constant input; float16 weights are stored as such and widened by a Cast.

        The Cast is exact and onnxruntime folds it when the session opens, so the model computes
        with the very float32 values TFLite's DEQUANTIZE gives, from a file half the size.
        """
        self.counter += 1
        name = f"{hint}{self.counter}"
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(value), name))
        if value.dtype == np.float16:
            return self.node("Cast", [name], to=TensorProto.FLOAT)
        return name

    def node(self, op: str, inputs: list[str], output: str | None = None, **attrs) -> str:
        self.counter += 1
        output = output or f"n{self.counter}"
        self.nodes.append(helper.make_node(op, inputs, [output], **attrs))
        return output

    # -- operators ----------------------------------------------------------------------------

    def convert(self) -> None:
        for i in range(self.graph.OperatorsLength()):
            op = self.graph.Operators(i)
            code = self.model.OperatorCodes(op.OpcodeIndex())
            kind = _OPS[max(code.BuiltinCode(), code.DeprecatedBuiltinCode())]
            inputs = [int(j) for j in op.InputsAsNumpy()]
            outputs = [int(j) for j in op.OutputsAsNumpy()]
            handler = getattr(self, "op_" + kind.lower(), None)
            if handler is None:
                raise SystemExit(f"operator {kind} is not supported by this converter")
            handler(op, inputs, outputs[0])

    def _options(self, op, cls):
        table = op.BuiltinOptions()
        options = cls()
        options.Init(table.Bytes, table.Pos)
        return options

    def _activation(self, value: str, code: int, output: int) -> None:
        kind = _ACTIVATIONS[code]
        if kind is None:
            self.node("Identity", [value], self.name(output))
        elif kind == "Relu":
            self.node("Relu", [value], self.name(output))
        else:
            low = self.initializer(np.float32(0.0))
            high = self.initializer(np.float32(6.0))
            self.node("Clip", [value, low, high], self.name(output))

    def _same_pads(self, size, kernel, stride, dilation) -> list[int]:
        """TensorFlow's SAME padding (the extra pixel at the end), per spatial axis."""
        begins, ends = [], []
        for n, k, s, d in zip(size, kernel, stride, dilation, strict=True):
            out = -(-n // s)
            total = max((out - 1) * s + (k - 1) * d + 1 - n, 0)
            begins.append(total // 2)
            ends.append(total - total // 2)
        return begins + ends

    def op_dequantize(self, op, inputs, output) -> None:
        self.dequantized[output] = inputs[0]

    def _conv(self, op, inputs, output, options, weights, group) -> None:
        _, height, width, _ = self.shape(inputs[0])
        kernel = weights.shape[2:]
        stride = [options.StrideH(), options.StrideW()]
        dilation = [options.DilationHFactor(), options.DilationWFactor()]
        pads = (
            self._same_pads((height, width), kernel, stride, dilation)
            if options.Padding() == _SAME
            else [0, 0, 0, 0]
        )
        args = [self.name(inputs[0]), self.initializer(weights, "w")]
        bias = self.constant(inputs[2]) if len(inputs) > 2 and inputs[2] >= 0 else None
        if bias is not None:
            args.append(self.initializer(bias, "b"))
        value = self.node(
            "Conv",
            args,
            kernel_shape=list(kernel),
            strides=stride,
            dilations=dilation,
            pads=pads,
            group=group,
        )
        self._activation(value, options.FusedActivationFunction(), output)

    def op_conv_2d(self, op, inputs, output) -> None:
        options = self._options(op, tflite.Conv2DOptions)
        weights = self.constant(inputs[1]).transpose(0, 3, 1, 2)  # OHWI -> OIHW
        self._conv(op, inputs, output, options, weights, group=1)

    def op_depthwise_conv_2d(self, op, inputs, output) -> None:
        options = self._options(op, tflite.DepthwiseConv2DOptions)
        channels = self.shape(inputs[0])[3]
        weights = self.constant(inputs[1]).transpose(3, 0, 1, 2)  # 1HW(C*m) -> (C*m)1HW
        self._conv(op, inputs, output, options, weights, group=channels)

    def op_prelu(self, op, inputs, output) -> None:
        alpha = self.constant(inputs[1])
        slope = alpha.reshape(-1, 1, 1) if alpha.ndim == 3 else alpha
        self.node("PRelu", [self.name(inputs[0]), self.initializer(slope, "a")], self.name(output))

    def op_add(self, op, inputs, output) -> None:
        options = self._options(op, tflite.AddOptions)
        args = []
        for j in inputs:
            value = self.constant(j)
            if value is not None and value.ndim == 4:
                value = value.transpose(0, 3, 1, 2)
            args.append(self.name(j) if value is None else self.initializer(value))
        value = self.node("Add", args)
        self._activation(value, options.FusedActivationFunction(), output)

    def op_max_pool_2d(self, op, inputs, output) -> None:
        options = self._options(op, tflite.Pool2DOptions)
        _, height, width, _ = self.shape(inputs[0])
        kernel = [options.FilterHeight(), options.FilterWidth()]
        stride = [options.StrideH(), options.StrideW()]
        pads = (
            self._same_pads((height, width), kernel, stride, (1, 1))
            if options.Padding() == _SAME
            else [0, 0, 0, 0]
        )
        value = self.node(
            "MaxPool", [self.name(inputs[0])], kernel_shape=kernel, strides=stride, pads=pads
        )
        self._activation(value, options.FusedActivationFunction(), output)

    def op_pad(self, op, inputs, output) -> None:
        pads = self.constant(inputs[1])  # (4, 2) NHWC (before, after)
        order = [0, 3, 1, 2]
        onnx_pads = [int(pads[a, 0]) for a in order] + [int(pads[a, 1]) for a in order]
        self.node(
            "Pad",
            [self.name(inputs[0]), self.initializer(np.array(onnx_pads, np.int64))],
            self.name(output),
        )

    def op_resize_bilinear(self, op, inputs, output) -> None:
        options = self._options(op, tflite.ResizeBilinearOptions)
        _, height, width, _ = self.shape(inputs[0])
        new_height, new_width = (int(v) for v in self.constant(inputs[1]))
        if options.AlignCorners():
            mode = "align_corners"
        elif options.HalfPixelCenters():
            mode = "half_pixel"
        else:
            mode = "asymmetric"
        scales = np.array([1.0, 1.0, new_height / height, new_width / width], np.float32)
        self.node(
            "Resize",
            [self.name(inputs[0]), "", self.initializer(scales)],
            self.name(output),
            mode="linear",
            coordinate_transformation_mode=mode,
        )

    def op_reshape(self, op, inputs, output) -> None:
        source = self.name(inputs[0])
        if len(self.shape(inputs[0])) == 4:  # back to NHWC so that the flattening order holds
            source = self.node("Transpose", [source], perm=[0, 2, 3, 1])
        shape = [int(v) for v in self.shape(output)]
        shape[0] = -1  # a dynamic batch
        self.node(
            "Reshape",
            [source, self.initializer(np.array(shape, np.int64))],
            self.name(output),
        )

    def op_concatenation(self, op, inputs, output) -> None:
        options = self._options(op, tflite.ConcatenationOptions)
        rank = len(self.shape(inputs[0]))
        axis = options.Axis() % rank
        if rank == 4:
            axis = NHWC_TO_NCHW_AXIS[axis]
        value = self.node("Concat", [self.name(j) for j in inputs], axis=axis)
        self._activation(value, options.FusedActivationFunction(), output)

    def op_mean(self, op, inputs, output) -> None:
        options = self._options(op, tflite.ReducerOptions)
        axes = [NHWC_TO_NCHW_AXIS[int(a)] for a in self.constant(inputs[1])]
        if options.KeepDims():
            raise SystemExit("MEAN with keep_dims is not supported by this converter")
        self.node("ReduceMean", [self.name(inputs[0])], self.name(output), axes=axes, keepdims=0)

    def op_fully_connected(self, op, inputs, output) -> None:
        options = self._options(op, tflite.FullyConnectedOptions)
        args = [self.name(inputs[0]), self.initializer(self.constant(inputs[1]), "w")]
        if len(inputs) > 2 and inputs[2] >= 0:
            args.append(self.initializer(self.constant(inputs[2]), "b"))
        value = self.node("Gemm", args, transB=1)
        self._activation(value, options.FusedActivationFunction(), output)

    def op_logistic(self, op, inputs, output) -> None:
        self.node("Sigmoid", [self.name(inputs[0])], self.name(output))

    # -- the model ----------------------------------------------------------------------------

    def input_tensor(self) -> tuple[int, list[int]]:
        index = int(self.graph.InputsAsNumpy()[0])
        return index, self.shape(index)

    def output_tensors(self) -> list[int]:
        return [int(j) for j in self.graph.OutputsAsNumpy()]


def _float_output(name: str, shape: list) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def _build(converter: Converter, outputs: list[tuple[str, list]], doc: str) -> onnx.ModelProto:
    index, (_, height, width, channels) = converter.input_tensor()
    # the graph's input is NCHW; the tflite input tensor's name is its NCHW value
    converter.nodes.insert(0, helper.make_node("Identity", ["image"], [converter.name(index)]))
    graph = helper.make_graph(
        converter.nodes,
        "mediapipe_hands",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", channels, height, width])],
        [_float_output(name, shape) for name, shape in outputs],
        converter.initializers,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="furelise scripts/convert_mediapipe_hands.py",
        doc_string=doc,
    )
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def convert_palm(buffer: bytes) -> onnx.ModelProto:
    """The palm detector: ``regressors`` ``(N, 2016, 18)``, ``scores`` ``(N, 2016, 1)``."""
    converter = Converter(buffer)
    converter.convert()
    regressors, scores = converter.output_tensors()
    converter.node("Identity", [converter.name(regressors)], "regressors")
    converter.node("Identity", [converter.name(scores)], "scores")
    boxes = converter.shape(regressors)[1]
    return _build(
        converter,
        [("regressors", ["N", boxes, 18]), ("scores", ["N", boxes, 1])],
        "MediaPipe Hands palm_detection_full (mediapipe 0.10.21, Apache-2.0), NCHW input in [0, 1]",
    )


def convert_landmarks(buffer: bytes) -> onnx.ModelProto:
    """The landmark model; ``keypoints`` ``(N, 21, 3)`` first (see the module's notes)."""
    converter = Converter(buffer)
    converter.convert()
    landmarks, presence, handedness, world = converter.output_tensors()
    shape = converter.initializer(np.array([-1, JOINTS, 3], np.int64))
    xyz = converter.node("Reshape", [converter.name(landmarks), shape], "landmarks")
    converter.node("Reshape", [converter.name(world), shape], "world_landmarks")
    converter.node("Identity", [converter.name(presence)], "presence")
    converter.node("Identity", [converter.name(handedness)], "handedness")
    xy = converter.node(
        "Slice",
        [
            xyz,
            converter.initializer(np.array([0], np.int64)),
            converter.initializer(np.array([2], np.int64)),
            converter.initializer(np.array([2], np.int64)),
        ],
    )
    ones = converter.node(
        "Slice",  # (N, 21, 1) of anything, times 0, plus presence: the score per joint
        [
            xyz,
            converter.initializer(np.array([2], np.int64)),
            converter.initializer(np.array([3], np.int64)),
            converter.initializer(np.array([2], np.int64)),
        ],
    )
    zeros = converter.node("Mul", [ones, converter.initializer(np.float32(0.0))])
    per_joint = converter.node(
        "Add",
        [zeros, converter.node("Unsqueeze", ["presence", converter.initializer(np.array([1]))])],
    )
    converter.node("Concat", [xy, per_joint], "keypoints", axis=2)
    return _build(
        converter,
        [
            ("keypoints", ["N", JOINTS, 3]),
            ("landmarks", ["N", JOINTS, 3]),
            ("presence", ["N", 1]),
            ("handedness", ["N", 1]),
            ("world_landmarks", ["N", JOINTS, 3]),
        ],
        "MediaPipe Hands hand_landmark_full (mediapipe 0.10.21, Apache-2.0), NCHW input in [0, 1]",
    )


def _read_member(source: Path, member: str) -> bytes:
    if source.is_dir():
        for base in (source, source.parent):
            if (base / member).is_file():
                return (base / member).read_bytes()
        raise SystemExit(f"{source}: has no {member}")
    with zipfile.ZipFile(source) as wheel:
        return wheel.read(member)


def check(tflite_buffer: bytes, onnx_path: Path) -> float:
    """Largest absolute difference of every output, ONNX (onnxruntime) vs TFLite (LiteRT)."""
    import onnxruntime as ort
    from ai_edge_litert.interpreter import Interpreter

    interpreter = Interpreter(model_content=tflite_buffer)
    interpreter.allocate_tensors()
    (detail,) = interpreter.get_input_details()
    _, height, width, _ = detail["shape"]
    rng = np.random.default_rng(0)
    image = rng.random((1, height, width, 3), dtype=np.float32)
    interpreter.set_tensor(detail["index"], image)
    interpreter.invoke()
    expected = [interpreter.get_tensor(d["index"]) for d in interpreter.get_output_details()]
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": image.transpose(0, 3, 1, 2)})
    if len(got) > len(expected):  # the landmark model's own keypoints come first
        got = got[1:]
    worst = 0.0
    for want, have in zip(expected, got, strict=True):
        worst = max(worst, float(np.abs(want.reshape(have.shape) - have).max()))
    return worst


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the mediapipe 0.10.21 wheel, or its unpacking")
    parser.add_argument("--out", type=Path, default=OUT_DIR)
    parser.add_argument("--check", action="store_true", help="compare with LiteRT's outputs")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    converters = {"palm_detection_full": convert_palm, "hand_landmark_full": convert_landmarks}
    for name, (member, digest) in MODELS.items():
        buffer = _read_member(args.source, member)
        if hashlib.sha256(buffer).hexdigest() != digest:
            raise SystemExit(f"{member}: not the mediapipe 0.10.21 file (sha256 differs)")
        path = args.out / f"{name}.onnx"
        onnx.save(converters[name](buffer), path)
        line = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:"
        line += f" {path.stat().st_size / 2**20:.1f} MiB"
        if args.check:
            line += f", largest difference from LiteRT {check(buffer, path):.2e}"
        print(line)
    (args.out / "LICENSE").write_bytes(_read_member(args.source, LICENSE_MEMBER))
    labels = _read_member(args.source, HANDEDNESS_MEMBER).decode().split()
    sidecar = {"kind": "crop", "output": "regression", "mean": [0, 0, 0], "std": [1, 1, 1]}
    sidecar["coordinates"] = "pixels"
    (args.out / "hand_landmark_full.json").write_text(json.dumps(sidecar) + "\n")
    print(f"handedness labels {labels}; licence and sidecar written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
