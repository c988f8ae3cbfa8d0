"""``main.py process``: the stages in order, skipped when up to date, and scored by evaluate."""

from __future__ import annotations

import json
import shutil

import pytest

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, write_midi
from pipeline.process import parse_stages, process_session
from pipeline.reconstruction.evaluation import evaluate_session
from pipeline.reconstruction.sync import UnsyncedError
from pipeline.stages import STAGES
from tests.test_cli import run_main

AFTER_SYNC = ["register", "triangulate", "filter", "fit", "ik"]


@pytest.fixture(scope="module")
def processed(small_synthetic_session, tmp_path_factory):
    session = tmp_path_factory.mktemp("process") / "session"
    shutil.copytree(small_synthetic_session, session)
    outcomes = process_session(session)
    return session, outcomes


def test_every_stage_runs_and_writes_its_result(processed):
    session, outcomes = processed
    assert [o.stage for o in outcomes] == ["sync", *AFTER_SYNC]
    assert outcomes[0].status == "kept"  # keypoints only: no audio to sync from
    assert all(o.status == "ran" for o in outcomes[1:])
    for stage in AFTER_SYNC:
        assert STAGES[stage].result_path(session).is_file()


def assert_meets_the_targets(report, max_triangulated_mm, max_ik_mm, min_f1):
    assert report["outliers"]["recall"] >= 0.95
    assert report["outliers"]["inliers_kept"] >= 0.98
    assert report["mpjpe_mm"]["triangulated"] <= max_triangulated_mm
    assert report["mpjpe_mm"]["ik"] <= max_ik_mm
    assert report["f1_after_ik"] >= min_f1
    assert report["f1_after_ik"] > report["f1_before_ik"]


def test_the_result_is_scored_by_evaluate(processed):
    session, _ = processed
    assert_meets_the_targets(evaluate_session(session), 5.0, 6.0, 0.95)


def test_a_noisy_session_meets_its_targets(tmp_path):
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    session = tmp_path / "noisy"
    options = DemoOptions(seconds=3.0, video=False, seed=7, noise_px=4.0, outlier_rate=0.08)
    write_demo_session(session, options)
    process_session(session)
    assert_meets_the_targets(evaluate_session(session), 8.0, 8.0, 0.92)


def test_a_second_run_skips_what_is_up_to_date(processed):
    session, _ = processed
    outcomes = process_session(session, AFTER_SYNC)
    assert [o.status for o in outcomes] == ["up to date"] * 5


def test_changing_an_offset_makes_triangulation_and_what_follows_stale(processed, tmp_path):
    session, _ = processed
    copy = tmp_path / "copy"
    shutil.copytree(session, copy)
    data = json.loads((copy / "session.json").read_text())
    data["sync"]["camera_offsets"]["cam1"] += 0.5
    (copy / "session.json").write_text(json.dumps(data))
    # Set by hand on purpose (the keypoints may call half a frame a disagreement).
    outcomes = process_session(copy, ["triangulate", "filter"], keep_sync=True)
    assert [o.status for o in outcomes] == ["ran", "ran"]


def test_ik_reports_a_midi_without_notes_in_the_captured_span(processed, tmp_path):
    session, _ = processed
    copy = tmp_path / "copy"
    shutil.copytree(session, copy)
    write_midi(copy / "performance.mid", Notes([500.0], [501.0], [60]))
    (outcome,) = process_session(copy, ["ik"])
    assert outcome.status == "kept" and "no notes in the captured span" in outcome.lines[0]


def test_a_stage_needs_the_one_before(small_synthetic_session, tmp_path):
    copy = tmp_path / "fresh"
    shutil.copytree(small_synthetic_session, copy)
    with pytest.raises(InputError, match="run the triangulate stage first"):
        process_session(copy, ["filter"])


def test_stage_names_are_checked():
    assert parse_stages("ik,triangulate") == ["triangulate", "ik"]
    with pytest.raises(InputError, match="unknown stage warp"):
        parse_stages("sync,warp")


def test_the_command_runs_and_reports_on_stderr(processed):
    session, _ = processed
    result = run_main("process", str(session), "--stages", "filter")
    assert result.returncode == 0, result.stderr
    assert "filter: up to date" in result.stderr
    bad = run_main("process", str(session), "--stages", "nothing")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_a_batch_goes_on_past_a_session_it_cannot_process(small_synthetic_session, tmp_path):
    good, bad = tmp_path / "good", tmp_path / "bad"
    shutil.copytree(small_synthetic_session, good)
    shutil.copytree(small_synthetic_session, bad)
    (bad / "performance.mid").write_bytes(b"not a MIDI file")
    result = run_main("process", str(bad), str(good), "--stages", "triangulate")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert sum("performance.mid: not a MIDI file" in line for line in lines) == 1
    assert f"process {good}: triangulate: ran" in result.stderr
    assert lines[-1] == f"main.py process: 1 of 2 sessions processed; not processed: {bad}"
    assert STAGES["triangulate"].result_path(good).is_file()
    assert not STAGES["triangulate"].result_path(bad).exists()


def test_stage_status_follows_the_edited_capture(processed, tmp_path):
    import copy as copying
    import dataclasses

    from pipeline.data.capture import load_capture
    from pipeline.process import stage_status

    session, _ = processed
    folder = tmp_path / "copy"
    shutil.copytree(session, folder)
    capture = load_capture(folder)
    assert {stage: stage_status(capture, stage) for stage in AFTER_SYNC} == dict.fromkeys(
        AFTER_SYNC, "fresh"
    )
    edited = dataclasses.replace(capture, session=copying.deepcopy(capture.session))
    edited.session.sync.midi_offset_s += 0.05
    assert stage_status(edited, "ik") == "stale"
    assert stage_status(edited, "triangulate") == "fresh"
    edited.session.sync.camera_offsets["cam1"] += 1.0
    assert stage_status(edited, "triangulate") == "stale"
    # Off by a frame from what the keypoints say: refused, unless kept on purpose.
    with pytest.raises(UnsyncedError, match="cam1: the session's offset is"):
        process_session(folder, ["triangulate", "ik"], capture=edited)
    outcomes = process_session(folder, ["triangulate", "ik"], capture=edited, keep_sync=True)
    assert [o.status for o in outcomes] == ["ran", "ran"]
    assert stage_status(edited, "triangulate") == "fresh"
    # the saved session still has the old offsets, so for it the new results are stale
    assert stage_status(load_capture(folder), "triangulate") == "stale"
    assert stage_status(edited, "filter") == "stale"  # its input was written again


def test_a_missing_result_has_status_missing(small_synthetic_session):
    from pipeline.data.capture import load_capture
    from pipeline.process import stage_status

    capture = load_capture(small_synthetic_session)
    assert not STAGES["fit"].result_path(small_synthetic_session).exists()
    assert stage_status(capture, "fit") == "missing"


# ----------------------------------------------------------------------------------------------
# Never triangulated out of step without saying so


@pytest.fixture()
def deaf_camera_session(small_video_session, tmp_path):
    """cam2 hears only room noise and its keypoints are scrambled in time: nothing can sync it."""
    import numpy as np

    from tests.sessions import rewrite_video, room_noise

    folder = tmp_path / "deaf"
    shutil.copytree(small_video_session, folder)
    video = folder / "videos" / "cam2.mp4"
    rewrite_video(video, room_noise(1.6, seed=99))  # not any camera's noise
    path = folder / "keypoints2d.npz"
    with np.load(path) as data:
        arrays = dict(data)
    order = np.random.default_rng(0).permutation(len(arrays["cam2/xy"]))
    arrays["cam2/xy"], arrays["cam2/score"] = arrays["cam2/xy"][order], arrays["cam2/score"][order]
    np.savez(path, **arrays)
    return folder


def test_process_refuses_an_unsynced_camera_with_one_line_and_keeps_it_on_request(
    deaf_camera_session,
):
    result = run_main("process", str(deaf_camera_session))
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("main.py process:")]
    (camera,) = [line for line in errors if "cam" in line.split("session.json: ")[1][:5]]
    assert "cam2 is not synced" in camera and "--keep-sync" in camera
    assert "sync.camera_offsets.cam2" in camera and "session.json" in camera
    for source in ("audio:", "midi:", "keypoints:"):
        assert source in camera
    # 1.5 s hold too few notes for the MIDI offset: it is the only other line.
    assert all(line is camera or "the MIDI offset is not synced" in line for line in errors)
    assert not STAGES["triangulate"].result_path(deaf_camera_session).exists()
    # The other cameras were synced and saved; the sync result says what failed.
    saved = json.loads((deaf_camera_session / "session.json").read_text(encoding="utf-8"))
    truth = json.loads((deaf_camera_session / "ground_truth" / "sync.json").read_text())
    for name in ("cam1", "cam3", "cam4"):
        assert saved["sync"]["camera_offsets"][name] == pytest.approx(
            truth["camera_offsets"][name], abs=0.05
        )
    again = run_main("process", str(deaf_camera_session))
    assert again.returncode == 2 and "sync: up to date" in again.stderr
    kept = run_main("process", str(deaf_camera_session), "--keep-sync")
    assert kept.returncode == 0, kept.stderr
    assert STAGES["ik"].result_path(deaf_camera_session).is_file()


def test_a_session_without_video_whose_offset_contradicts_its_keypoints_is_refused(
    small_synthetic_session, tmp_path
):
    folder = tmp_path / "wrong"
    shutil.copytree(small_synthetic_session, folder)
    data = json.loads((folder / "session.json").read_text(encoding="utf-8"))
    true_offset = data["sync"]["camera_offsets"]["cam3"]
    data["sync"]["camera_offsets"]["cam3"] = true_offset + 6.0
    (folder / "session.json").write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(UnsyncedError) as refused:
        process_session(folder, ["sync", "triangulate"])
    (line,) = refused.value.lines
    assert line.startswith("cam3: the session's offset is")
    said = float(line.split("keypoints say ")[1].split()[0])
    assert said == pytest.approx(true_offset, abs=0.3)
    outcomes = process_session(folder, ["sync", "triangulate"], keep_sync=True)
    assert [o.status for o in outcomes] == ["kept", "ran"]
    assert any("the keypoints agree" in line for line in outcomes[0].lines)
