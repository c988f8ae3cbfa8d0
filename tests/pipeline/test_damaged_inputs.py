"""Damaged and hostile files: one line naming the file, never a traceback or a huge allocation."""

from __future__ import annotations

import io
import json
import re
import shutil
import zipfile

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.process import process_session
from pipeline.stages import STAGES
from tests.test_cli import assert_one_line_error, run_main


def npz_with_member(path, name: str, header: dict, data: bytes) -> None:
    """An archive whose member ``name`` has any header and any bytes after it."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, header)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(f"{name}.npy", buffer.getvalue() + data)


def test_read_npz_refuses_damage_before_it_allocates(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, xyz=np.zeros((3, 2, 21, 3), np.float32), flags=np.ones(3, bool))
    arrays = read_npz(good)
    assert arrays["xyz"].shape == (3, 2, 21, 3) and arrays["flags"].dtype == bool
    cases = {
        "truncated.npz": "truncated one",
        "huge.npz": "declares 800,000,000,000 bytes",
        "short.npz": "'xyz' is truncated: its header declares 8,000 bytes",
        "objects.npz": "'xyz' holds Python objects",
        "text.npz": "is not an .npz file",
    }
    (tmp_path / "truncated.npz").write_bytes(good.read_bytes()[:200])
    npz_with_member(
        tmp_path / "huge.npz",
        "xyz",
        {"descr": "<f8", "fortran_order": False, "shape": (10**11,)},
        b"\0" * 64,
    )
    npz_with_member(
        tmp_path / "short.npz",
        "xyz",
        {"descr": "<f8", "fortran_order": False, "shape": (1000,)},
        b"\0" * 64,
    )
    np.savez(tmp_path / "objects.npz", xyz=np.array([{"a": 1}], dtype=object))
    (tmp_path / "text.npz").write_text("hello")
    for name, problem in cases.items():
        with pytest.raises(InputError, match=problem) as raised:
            read_npz(tmp_path / name)
        assert str(raised.value).startswith(str(tmp_path / name))
        assert "\n" not in str(raised.value)
    with pytest.raises(InputError, match="has no array 'inliers'"):
        read_npz(good, ["xyz", "inliers"])
    with pytest.raises(InputError, match=r"no such file \(run the filter stage first\)"):
        read_npz(tmp_path / "missing.npz", missing_hint="run the filter stage first")


@pytest.fixture()
def processed(processed_synthetic_session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(processed_synthetic_session, folder)
    return folder


def test_a_truncated_result_is_stale_and_made_again(processed):
    path = STAGES["triangulate"].result_path(processed)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    outcomes = process_session(processed)
    status = {o.stage: o.status for o in outcomes}
    assert status["triangulate"] == "ran" and status["filter"] == "ran"
    assert read_npz(path)["xyz"].shape[1:] == (2, 21, 3)


def test_a_damaged_result_read_by_a_later_stage_alone_is_one_line(processed):
    path = STAGES["filter"].result_path(processed)
    path.write_bytes(b"PK\x03\x04 not really")
    result = run_main("process", str(processed), "--stages", "fit", "--force")
    assert_one_line_error(result, "filtered.npz", "is not an .npz file")


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda g: (g / "sync.json").write_text("[1, 2]"), "needs 'camera_offsets'"),
        (lambda g: (g / "sync.json").write_text('{"camera_offsets": {}}'), "needs 'midi_offset_s'"),
        (lambda g: (g / "sync.json").write_bytes(b"\xff\xfe"), "cannot be read as JSON"),
        (lambda g: (g / "sync.json").write_text("[" * 100_000), "cannot be read as JSON"),
        (lambda g: np.savez(g / "joints3d.npz", xyz=np.zeros((4, 21, 3))), "'xyz' must be a"),
        (lambda g: np.savez(g / "joints3d.npz", xyz=np.array([None])), "holds Python objects"),
        (
            lambda g: np.savez(g / "outliers.npz", cam0=np.zeros((1, 2, 21), bool)),
            "has no array for camera",
        ),
    ],
)
def test_evaluate_checks_its_inputs(processed, damage, fragment):
    damage(processed / "ground_truth")
    assert_one_line_error(run_main("evaluate", str(processed), "--json"), fragment)


def test_evaluate_refuses_a_result_without_inliers(processed):
    path = STAGES["triangulate"].result_path(processed)
    arrays = read_npz(path)
    del arrays["inliers"]
    np.savez(path, **arrays)
    assert_one_line_error(run_main("evaluate", str(processed), "--json"), "has no array 'inliers'")


def test_keypoints_without_frames_are_refused(processed):
    path = processed / "keypoints2d.npz"
    cameras = json.loads((processed / "session.json").read_text())["cameras"]
    np.savez(
        path,
        **{f"{c}/xy": np.zeros((0, 2, 21, 2), np.float32) for c in cameras},
        **{f"{c}/score": np.zeros((0, 2, 21), np.float32) for c in cameras},
    )
    assert_one_line_error(run_main("process", str(processed), "--force"), "has no frames")
    assert_one_line_error(run_main("evaluate", str(processed)), "holds no frames")


# ----------------------------------------------------------------------------------------------
# Numbers that parse but do not fit, values no camera has


def calibration_text(**changes) -> str:
    """A one-camera calibration.toml, with any of its values replaced by raw TOML text."""
    values = {
        "size": "[640, 360]",
        "matrix": "[[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]]",
        "distortions": "[0.0, 0.0, 0.0, 0.0, 0.0]",
        "rotation": "[0.1, 0.2, 0.3]",
        "translation": "[0.1, 0.2, 1.5]",
    }
    values.update(changes)
    body = "\n".join(f"{key} = {value}" for key, value in values.items())
    return f'[cam_0]\nname = "cam0"\n{body}\n'


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"translation": "[1" + "0" * 400 + ", 0.0, 0.0]"}, "translation must be finite"),
        ({"translation": "[1" + "0" * 5000 + ", 0.0, 0.0]"}, "not valid TOML"),
        ({"rotation": "[" * 20_000 + "]" * 20_000}, "not valid TOML"),
        ({"translation": "[1e300, 0.0, 0.0]"}, "translation is 1e+300 from the origin"),
        ({"size": "[640000, 360]"}, "beyond 65536 px a side"),
        (
            {"matrix": "[[1e12, 0.0, 320.0], [0.0, 1e12, 180.0], [0.0, 0.0, 1.0]]"},
            "focal length of 1e+12 px",
        ),
        ({"rotation": "[1e6, 0.0, 0.0]"}, "not a Rodrigues vector"),
    ],
)
def test_a_calibration_beyond_reason_is_one_line(tmp_path, changes, problem):
    from pipeline.data.calibration import load_calibration

    path = tmp_path / "calibration.toml"
    path.write_text(calibration_text(**changes), encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(problem)) as raised:
        load_calibration(path)
    assert str(raised.value).startswith(str(path)) and "\n" not in str(raised.value)


def test_the_unchanged_calibration_loads(tmp_path):
    from pipeline.data.calibration import load_calibration

    path = tmp_path / "calibration.toml"
    path.write_text(calibration_text(), encoding="utf-8")
    assert load_calibration(path)["cam0"].size == (640, 360)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("[" + "9" * 5000 + "]", "holds a number of 5000 digits"),
        ("[" * 100_000, "nests 100000 levels deep"),
    ],
)
def test_detector_json_beyond_reason_is_one_line(tmp_path, text, problem):
    from pipeline.reconstruction.keypoint_import import import_keypoints

    path = tmp_path / "mp.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=problem):
        import_keypoints(path, "mediapipe", (640, 360))


# ----------------------------------------------------------------------------------------------
# Writes that fail, writes that were killed


def test_a_folder_that_cannot_be_written_is_one_line(tmp_path, monkeypatch):
    import tempfile

    from pipeline.core.atomic import atomic_write_text

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(InputError, match="cannot write: Permission denied") as raised:
        atomic_write_text(tmp_path / "session.json", "{}")
    assert str(raised.value).startswith(str(tmp_path / "session.json"))


def test_a_killed_writes_temporary_file_is_removed_by_the_next_write(tmp_path):
    import os
    import subprocess
    import sys

    from pipeline.core.atomic import TEMPORARY_MARK, atomic_write_text

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # its process id is free now (and not reused within this test, in practice)
    orphan = tmp_path / f".session.json.{TEMPORARY_MARK}{gone.pid}.x1.json"
    running = tmp_path / f".session.json.{TEMPORARY_MARK}{os.getpid()}.x2.json"
    other = tmp_path / f".calibration.toml.{TEMPORARY_MARK}{gone.pid}.x3.toml"
    for path in (orphan, running, other):
        path.write_text("half")
    atomic_write_text(tmp_path / "session.json", "{}")
    assert not orphan.exists()
    assert running.exists()  # a write in progress (here: this process's own) is left alone
    assert other.exists()  # another file's temporaries wait for that file's next write
    assert (tmp_path / "session.json").read_text() == "{}"


def test_a_calibration_of_more_cameras_than_a_session_holds_is_refused(tmp_path):
    from pipeline.data.calibration import MAX_CAMERAS, load_calibration

    table = calibration_text().split("\n", 2)[2]  # the values, without the table's header
    text = "".join(f'[cam_{i}]\nname = "c{i}"\n{table}' for i in range(MAX_CAMERAS + 1))
    path = tmp_path / "calibration.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=f"holds {MAX_CAMERAS + 1} camera tables"):
        load_calibration(path)
