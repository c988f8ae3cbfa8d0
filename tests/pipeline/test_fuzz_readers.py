"""Fuzzing the readers: random and mutated files raise the project's input error, nothing else.

Each reader gets a valid file of its kind, then that file mutated by hypothesis (bytes flipped,
cut, inserted, or the structure's values replaced), and plain random bytes. Whatever comes out,
the reader either reads it or raises :class:`~pipeline.core.errors.InputError`: never another
exception, never a hang (hypothesis' deadline), never an allocation the file cannot justify.
"""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.core.errors import InputError
from tests.sessions import make_calibration, write_minimal_session

FUZZ = settings(
    max_examples=60,
    deadline=2000,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@st.composite
def mutated(draw, original: bytes) -> bytes:
    """``original`` with a few bytes flipped, cut, or inserted."""
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        if kind == "flip":
            data[at] = draw(st.integers(0, 255))
        elif kind == "cut":
            del data[at : at + draw(st.integers(1, 16))]
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        else:
            del data[at:]
    return bytes(data)


def reads_or_refuses(read, path) -> None:
    try:
        read(path)
    except InputError as error:
        assert "\n" not in str(error)


# ----------------------------------------------------------------------------------------------
# JSON: session.json, MediaPipe keypoints


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


@pytest.fixture(scope="module")
def session_text(tmp_path_factory) -> str:
    folder = write_minimal_session(tmp_path_factory.mktemp("fuzz") / "s")
    return (folder / "session.json").read_text(encoding="utf-8")


@FUZZ
@given(data=st.data())
def test_session_json(tmp_path, session_text, data):
    from pipeline.data.session import load_session

    original = json.loads(session_text)
    choice = data.draw(st.sampled_from(["bytes", "values", "random"]))
    if choice == "bytes":
        text = data.draw(mutated(session_text.encode()))
    elif choice == "values":
        key = data.draw(st.sampled_from(sorted(original)))
        original[key] = data.draw(JSON_VALUES)
        text = json.dumps(original).encode()
    else:
        text = data.draw(st.binary(max_size=200))
    (tmp_path / "session.json").write_bytes(text)
    reads_or_refuses(load_session, tmp_path)


@FUZZ
@given(data=st.data())
def test_mediapipe_json(tmp_path, data):
    from pipeline.reconstruction.keypoint_import import import_keypoints

    frame = [{"label": "Right", "score": 0.9, "landmarks": [[0.5, 0.5, 0.0]] * 21}]
    original = json.dumps([frame, frame]).encode()
    text = data.draw(mutated(original) | st.binary(max_size=200))
    path = tmp_path / "mp.json"
    path.write_bytes(text)
    reads_or_refuses(lambda p: import_keypoints(p, "mediapipe", (640, 360)), path)


# ----------------------------------------------------------------------------------------------
# calibration.toml, keypoints and results (.npz), MIDI, motion.pkl


@pytest.fixture(scope="module")
def calibration_bytes(tmp_path_factory) -> bytes:
    from pipeline.data.calibration import save_calibration

    path = tmp_path_factory.mktemp("fuzz") / "calibration.toml"
    save_calibration(path, make_calibration(("cam0", "cam1")))
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_calibration_toml(tmp_path, calibration_bytes, data):
    from pipeline.data.calibration import load_calibration

    path = tmp_path / "calibration.toml"
    path.write_bytes(data.draw(mutated(calibration_bytes) | st.binary(max_size=200)))
    reads_or_refuses(load_calibration, path)


@pytest.fixture(scope="module")
def keypoints_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "keypoints2d.npz"
    rng = np.random.default_rng(0)
    arrays = {}
    for camera in ("cam0", "cam1"):
        arrays[f"{camera}/xy"] = rng.uniform(0, 600, (5, 2, 21, 2)).astype(np.float32)
        arrays[f"{camera}/score"] = rng.uniform(0, 1, (5, 2, 21)).astype(np.float32)
    np.savez(path, **arrays)
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_keypoints_npz(tmp_path, keypoints_bytes, data):
    from pipeline.data.keypoints2d import load_keypoints2d

    path = tmp_path / "keypoints2d.npz"
    path.write_bytes(data.draw(mutated(keypoints_bytes) | st.binary(max_size=300)))
    reads_or_refuses(lambda p: load_keypoints2d(p, ["cam0", "cam1"]), path)


@FUZZ
@given(data=st.data())
def test_result_npz(tmp_path, data):
    from pipeline.reconstruction.filtering import read_joints_npz

    path = tmp_path / "keypoints3d.npz"
    np.savez(path, xyz=np.zeros((4, 2, 21, 3), np.float32))
    original = path.read_bytes()
    path.write_bytes(data.draw(mutated(original) | st.binary(max_size=300)))
    reads_or_refuses(lambda p: read_joints_npz(p, "xyz"), path)


@FUZZ
@given(data=st.data())
def test_midi(tmp_path, data):
    from pipeline.core.midi import Notes, read_midi, write_midi

    path = tmp_path / "performance.mid"
    write_midi(
        path,
        Notes([0.0, 0.5, 1.0], [0.4, 0.9, 1.5], [60, 64, 67], [80, 70, 90]),
        sustain=[(0.2, 1.2)],
    )
    original = path.read_bytes()
    path.write_bytes(data.draw(mutated(original) | st.binary(max_size=200)))
    reads_or_refuses(read_midi, path)


@pytest.fixture(scope="module")
def motion_bytes() -> bytes:
    frames = 3
    hand = {
        "joints": np.zeros((frames, 21, 3), np.float32),
        "mano_params": {
            "global_translation": np.zeros((frames, 3), np.float32),
            "global_rotation": np.tile(np.eye(3, dtype=np.float32), (frames, 1, 1)),
            "pose": np.zeros((frames, 45), np.float32),
            "shape": np.zeros(10, np.float32),
        },
    }
    return pickle.dumps({"left": hand, "right": hand}, protocol=4)


@settings(FUZZ, max_examples=30, deadline=None)  # the first read builds the hand models
@given(data=st.data())
def test_motion_pkl(tmp_path, motion_bytes, data):
    from pipeline.core.midi import Notes, write_midi
    from pipeline.data.dataset import read_piece

    folder = tmp_path / "001"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    write_midi(folder / "midi.mid", Notes([0.0], [0.5], [60]))
    (folder / "motion.pkl").write_bytes(data.draw(mutated(motion_bytes) | st.binary(max_size=200)))
    reads_or_refuses(read_piece, folder)


def _hand(offset: float) -> list[float]:
    return [v for j in range(21) for v in (100.0 + offset + j, 200.0 + j, 0.9)]


OPENPOSE = [
    {
        "version": 1.3,
        "people": [{"hand_left_keypoints_2d": _hand(0.0), "hand_right_keypoints_2d": _hand(300.0)}],
    }
] * 2
MMPOSE = {
    "meta_info": {"dataset_name": "coco_wholebody"},
    "instance_info": [
        {
            "frame_id": f + 1,
            "instances": [
                {
                    "keypoints": [[100.0 + k, 200.0] for k in range(133)],
                    "keypoint_scores": [0.9] * 133,
                }
            ],
        }
        for f in range(2)
    ],
}


@FUZZ
@given(data=st.data(), form=st.sampled_from([("openpose", OPENPOSE), ("mmpose", MMPOSE)]))
def test_openpose_and_mmpose_json(tmp_path, data, form):
    from pipeline.reconstruction.keypoint_import import import_keypoints

    name, document = form
    original = json.dumps(document).encode()
    path = tmp_path / f"{name}.json"
    path.write_bytes(data.draw(mutated(original) | st.binary(max_size=200)))
    reads_or_refuses(lambda p: import_keypoints(p, name, (640, 360)), path)


def test_the_fuzzed_documents_are_valid_to_begin_with(tmp_path):
    from pipeline.reconstruction.keypoint_import import import_keypoints

    for name, document in (("openpose", OPENPOSE), ("mmpose", MMPOSE)):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(document))
        assert import_keypoints(path, name, (640, 360))[0].shape[0] == 2
