"""session.json: reading, validation, unknown keys, atomic writes, versions."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline.core import atomic
from pipeline.core.errors import InputError
from pipeline.data.session import VERSION, Session, load_session, save_session


def contract_example() -> dict:
    return {
        "format": "furelise-session",
        "version": 1,
        "fps": 59.94,
        "cameras": ["cam0", "cam1", "cam2", "cam3", "cam4"],
        "videos": {"cam0": "videos/cam0.mp4"},
        "midi": "performance.mid",
        "calibration": "calibration.toml",
        "keypoints2d": "keypoints2d.npz",
        "sync": {"camera_offsets": {"cam0": 0.0, "cam1": 12.0}, "midi_offset_s": 0.0},
    }


def write(folder: Path, data) -> Path:
    path = folder / "session.json"
    path.write_text(json.dumps(data) if not isinstance(data, str) else data, encoding="utf-8")
    return path


def test_reads_the_contract_example(tmp_path):
    write(tmp_path, contract_example())
    session = load_session(tmp_path)
    assert session.fps == pytest.approx(59.94)
    assert session.cameras == ["cam0", "cam1", "cam2", "cam3", "cam4"]
    assert session.sync.camera_offsets == {
        "cam0": 0.0,
        "cam1": 12.0,
        "cam2": 0.0,
        "cam3": 0.0,
        "cam4": 0.0,
    }
    assert session.video_path("cam0") == tmp_path / "videos/cam0.mp4"
    assert session.video_path("cam1") is None
    assert session.midi_path == tmp_path / "performance.mid"
    assert session.keypoints2d_path == tmp_path / "keypoints2d.npz"
    assert session.name == tmp_path.name


def test_timeline_conversions_follow_the_contract(tmp_path):
    data = contract_example()
    data["sync"] = {"camera_offsets": {"cam1": 12.5}, "midi_offset_s": -0.25}
    write(tmp_path, data)
    sync = load_session(tmp_path).sync
    assert sync.video_frame("cam1", 100) == 112.5
    assert sync.video_frame("cam0", 100) == 100
    assert sync.midi_to_common_s(1.0) == 0.75


def test_accepts_the_json_file_itself(tmp_path):
    path = write(tmp_path, contract_example())
    assert load_session(path).root == tmp_path


def test_unknown_keys_survive_a_round_trip(tmp_path):
    data = contract_example()
    data["overrides"] = {"cam1": [[10, 1, 8, "in"]]}
    data["notes"] = "second take"
    data["sync"]["method"] = {"cam1": "audio"}
    write(tmp_path, data)
    session = load_session(tmp_path)
    assert session.notes == "second take"
    session.sync.camera_offsets["cam2"] = -3.25
    save_session(session)
    saved = json.loads((tmp_path / "session.json").read_text())
    assert saved["overrides"] == {"cam1": [[10, 1, 8, "in"]]}
    assert saved["sync"]["method"] == {"cam1": "audio"}
    assert saved["sync"]["camera_offsets"]["cam2"] == -3.25
    assert load_session(tmp_path).to_json_dict() == session.to_json_dict()


def test_save_as_writes_into_another_folder(tmp_path):
    write(tmp_path, contract_example())
    session = load_session(tmp_path)
    other = tmp_path / "copy"
    other.mkdir()
    assert save_session(session, other) == other / "session.json"
    assert load_session(other).cameras == session.cameras


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda d: d.update(format="something-else"), "'format' must be \"furelise-session\""),
        (lambda d: d.update(version="1"), "'version' must be a positive whole number"),
        (lambda d: d.update(fps=0), "'fps' must lie in [1, 1000] (got 0)"),
        (lambda d: d.update(fps=1e-300), "'fps' must lie in [1, 1000]"),
        (lambda d: d.update(fps=1e308), "'fps' must lie in [1, 1000]"),
        (
            lambda d: d["sync"]["camera_offsets"].update(cam1=1e300),
            "'sync.camera_offsets.cam1' must lie in [-1e+06, 1e+06]",
        ),
        (lambda d: d["sync"].update(midi_offset_s=-1e9), "'sync.midi_offset_s' must lie in"),
        (
            lambda d: d.update(cameras=[f"c{i}" for i in range(40_000)]),
            "'cameras' lists 40,000 cameras",
        ),
        (lambda d: d.update(fps="fast"), "'fps' must be a finite number"),
        (lambda d: d.update(cameras=[]), "'cameras' must be a non-empty list"),
        (
            lambda d: d.update(cameras=["a", "b", "a"]),
            "'cameras' names must be unique (a repeated)",
        ),
        (lambda d: d["videos"].update(cam9="v.mp4"), "'videos.cam9' names a camera that is not"),
        (lambda d: d.update(midi=""), "'midi' must be a file name relative"),
        (
            lambda d: d.update(keypoints2d="../elsewhere/k.npz"),
            "'keypoints2d' must lie inside the session folder",
        ),
        (lambda d: d.update(calibration="/etc/calib.toml"), "'calibration' must be relative"),
        (lambda d: d.pop("midi"), "'midi' must be a file name"),
        (
            lambda d: d["sync"]["camera_offsets"].update(cam0=1.0),
            "reference camera's offset must be 0",
        ),
        (
            lambda d: d["sync"]["camera_offsets"].update(cam2="x"),
            "'sync.camera_offsets.cam2' must be a finite",
        ),
        (lambda d: d["sync"].update(midi_offset_s=None), "'sync.midi_offset_s' must be a finite"),
        (lambda d: d.update(sync=[]), "'sync' must be an object"),
    ],
)
def test_validation_names_the_file_the_key_and_the_problem(tmp_path, edit, expected):
    data = contract_example()
    edit(data)
    path = write(tmp_path, data)
    with pytest.raises(InputError) as caught:
        load_session(tmp_path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ")
    assert expected in message
    assert "\n" not in message


def test_nan_offset_is_refused(tmp_path):
    path = write(tmp_path, json.dumps(contract_example()).replace('"cam1": 12.0', '"cam1": NaN'))
    with pytest.raises(InputError, match=r"holds NaN, which is not a number JSON allows"):
        load_session(path)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('{"fps": ' + "9" * 400 + "}", "holds a number of 400 digits"),
        ('{"fps": ' + "9" * 5000 + "}", "holds a number of 5000 digits"),
        ('{"fps": 1e400}', "beyond a float's range"),
        ("[" * 100_000, "nests 100000 levels deep"),
    ],
)
def test_numbers_and_nesting_beyond_reason_are_one_line(tmp_path, text, problem):
    with pytest.raises(InputError, match=problem) as raised:
        load_session(write(tmp_path, text))
    assert "session.json" in str(raised.value) and "\n" not in str(raised.value)


def test_a_newer_version_is_refused_clearly(tmp_path):
    data = contract_example()
    data["version"] = VERSION + 1
    write(tmp_path, data)
    with pytest.raises(InputError, match=f"version {VERSION + 1}, newer than this program reads"):
        load_session(tmp_path)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("{not json", "not valid JSON: .* at line 1 column 2"),
        ("[1, 2]", "must hold a JSON object"),
        ("", "not valid JSON"),
    ],
)
def test_broken_files_give_one_line(tmp_path, content, expected):
    write(tmp_path, content)
    with pytest.raises(InputError, match=expected):
        load_session(tmp_path)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such session file"):
        load_session(tmp_path / "nothing")


def test_missing_files_are_listed_by_the_key_that_names_them(tmp_path):
    write(tmp_path, contract_example())
    (tmp_path / "performance.mid").write_bytes(b"")
    session = load_session(tmp_path)
    missing = session.missing_files()
    assert len(missing) == 3
    assert any("calibration.toml: does not exist (named by 'calibration'" in m for m in missing)
    assert any("videos/cam0.mp4: does not exist (named by 'videos.cam0'" in m for m in missing)


def test_a_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch):
    write(tmp_path, contract_example())
    before = (tmp_path / "session.json").read_bytes()
    session = load_session(tmp_path)
    session.extra["notes"] = "changed"

    def fail(*_args):
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        save_session(session)
    assert (tmp_path / "session.json").read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["session.json"]


def test_saved_file_has_ordinary_permissions(tmp_path):
    write(tmp_path, contract_example())
    session: Session = load_session(tmp_path)
    save_session(session)
    mode = (tmp_path / "session.json").stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask


def test_non_finite_values_are_never_written(tmp_path):
    write(tmp_path, contract_example())
    session = load_session(tmp_path)
    session.sync.midi_offset_s = float("nan")
    with pytest.raises(ValueError):
        save_session(session)
    assert load_session(tmp_path).sync.midi_offset_s == 0.0
