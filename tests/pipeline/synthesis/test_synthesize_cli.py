"""main.py synthesize --method retrieval and evaluate on its result, end to end on a tiny corpus."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

import main
from pipeline.core.midi import Notes, piano_roll, read_midi, write_midi
from pipeline.data.dataset import FPS
from pipeline.synthesis.result import read_result
from pipeline.synthesis.search import search_brute_force
from pipeline.synthesis.store import build_store, open_store
from pipeline.synthesis.synthesize import synthesize
from tests.pipeline.synthesis.tiny import write_score, write_tiny_dataset


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    dataset = write_tiny_dataset(root / "data", pieces=3, seconds=4.0)
    build_store(dataset, root / "store")
    return root / "store"


@pytest.fixture(scope="module")
def result(store, tmp_path_factory):
    root = tmp_path_factory.mktemp("result")
    score = write_score(root / "score.mid", seconds=3.0)
    out = root / "out"
    code = main.main(
        ["synthesize", str(score), str(out), "--method", "retrieval", "--data", str(store)]
    )
    assert code == 0
    return out


def test_the_result_folder_follows_the_contract(result, store):
    manifest = json.loads((result / "synthesis.json").read_text())
    assert manifest["format"] == "furelise-synthesis" and manifest["version"] == 1
    assert manifest["method"] == "retrieval" and manifest["reference"] == ["retrieval"]
    assert manifest["score"] == "score.mid" and manifest["fps"] == FPS
    assert {"start_s", "seconds", "seed", "steps"} <= set(manifest)
    assert all({"name", "parameters", "seconds"} <= set(step) for step in manifest["steps"])
    read = read_result(result)
    frames = len(read.motion.joints)
    assert frames == int(np.ceil(manifest["seconds"] * FPS - 1e-9))
    np.testing.assert_array_equal(read.references["retrieval"].joints, read.motion.joints)
    with open(result / "reference" / "retrieval" / "motion.pkl", "rb") as handle:
        data = pickle.load(handle)
    assert set(data["left"]) == {"joints", "mano_params"}
    assert data["left"]["joints"].shape == (frames, 21, 3)
    assert data["right"]["mano_params"]["pose"].shape == (frames, 45)


def test_each_frame_names_its_source_and_clips_copy_the_store(result, store):
    opened = open_store(store)
    extra = read_result(result).references["retrieval"].extra["furelise_studio"]
    piece, frame = extra["source_piece"], extra["source_frame"]
    weight = extra["source_weight"]
    assert extra["source_pieces"] == [p.piece_id for p in opened.pieces]
    joints = read_result(result).motion.joints
    whole = weight == 1.0  # away from cuts the motion is the store's own frame
    assert whole.any()
    rows = opened.piece_start[piece[whole]] + frame[whole]
    np.testing.assert_array_equal(joints[whole], opened.joints[rows])
    assert np.all(frame >= 0)
    assert np.all(frame < np.array([p.frames for p in opened.pieces])[piece])


def test_each_clip_plays_exact_matches_and_covers_the_score_once(result, store):
    opened = open_store(store)
    clips = json.loads((result / "synthesis.json").read_text())["retrieval"]["clips"]
    frames = len(read_result(result).motion.joints)
    roll = piano_roll(read_midi(result / "score.mid").notes, FPS, max(frames, 30))
    match, distance = search_brute_force(opened.roll, roll, opened.index.window_ok)
    ids = [p.piece_id for p in opened.pieces]
    extra = read_result(result).references["retrieval"].extra["furelise_studio"]
    assert clips[0]["score_frames"][0] == 0 and clips[-1]["score_frames"][1] == frames
    for clip, after in zip(clips, clips[1:] + [None], strict=True):
        first, end = clip["score_frames"]
        assert after is None or after["score_frames"][0] == end
        assert all(
            distance[w] == d for w, d in zip(clip["windows"], clip["distances"], strict=True)
        )
        start = opened.piece_start[ids.index(clip["piece_id"])] + clip["piece_frame"]
        for w in clip["windows"]:  # the clip plays each window's exact match where it lies
            assert match[w] == start + (w - first)
        piece = ids.index(clip["piece_id"])
        np.testing.assert_array_equal(extra["source_piece"][first:end], piece)
        np.testing.assert_array_equal(
            extra["source_frame"][first:end], clip["piece_frame"] + np.arange(end - first)
        )


def test_a_section_is_cut_and_moved_to_time_zero(store, tmp_path):
    score = write_score(tmp_path / "score.mid", seconds=4.0)
    synthesize(score, tmp_path / "out", store=open_store(store), start_s=1.0, seconds=1.5)
    notes = read_midi(tmp_path / "out" / "score.mid").notes
    original = read_midi(score).notes
    expected = original[(original.onset_s >= 1.0) & (original.onset_s < 2.5)]
    np.testing.assert_allclose(notes.onset_s, expected.onset_s - 1.0, atol=1e-3)
    assert len(read_result(tmp_path / "out").motion.joints) == int(np.ceil(1.5 * FPS))


def test_evaluate_reports_the_contracts_json_and_ik_helps(store, tmp_path, capsys):
    score = write_score(tmp_path / "score.mid", seed=5, seconds=1.2)
    out = tmp_path / "out"
    assert (
        main.main(
            ["synthesize", str(score), str(out), "--method", "retrieval", "--data", str(store)]
        )
        == 0
    )
    capsys.readouterr()
    assert main.main(["evaluate", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["kind"] == "synthesis" and report["source"] == "fingertips"
    assert report["method"] == "retrieval" and report["frames"] == len(
        read_result(out).motion.joints
    )
    for key in ("precision", "recall", "f1"):
        assert 0.0 <= report[key] <= 1.0
    figures = report["references"]["retrieval"]
    assert figures["f1"] == report["f1"]
    assert figures["f1_after_ik"] >= figures["f1"]
    assert figures["quality"] == report["quality"]  # the result's motion is the reference
    assert set(report["quality"]) == {
        "joint_limits",
        "tips_in_unheld_keys",
        "jerk_m_per_s3",
        "hands_intersect",
    }


def _one_line_exit_2(capsys, argv):
    code = main.main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert "\n" not in err and "Traceback" not in err
    return err


def test_bad_input_gives_one_line_and_exit_2(store, tmp_path, capsys):
    out = str(tmp_path / "out")
    base = ["--method", "retrieval", "--data", str(store)]
    missing = str(tmp_path / "none.mid")
    assert missing in _one_line_exit_2(capsys, ["synthesize", missing, out, *base])
    silent = tmp_path / "silent.mid"
    write_midi(silent, Notes.empty())
    assert "no note" in _one_line_exit_2(capsys, ["synthesize", str(silent), out, *base])
    text = tmp_path / "score.txt"
    text.write_text("C D E")
    assert "not a score" in _one_line_exit_2(capsys, ["synthesize", str(text), out, *base])
    broken = tmp_path / "broken.mid"
    broken.write_bytes(b"MThd\x00\x00")
    assert str(broken) in _one_line_exit_2(capsys, ["synthesize", str(broken), out, *base])
    score = str(write_score(tmp_path / "score.mid"))
    not_store = tmp_path / "empty"
    not_store.mkdir()
    bad = ["synthesize", score, out, "--method", "retrieval", "--data", str(not_store)]
    assert "neither a motion store" in _one_line_exit_2(capsys, bad)
    late = ["synthesize", score, out, *base, "--start", "100"]
    assert "no note" in _one_line_exit_2(capsys, late)
    assert "--seconds" in _one_line_exit_2(capsys, [*late[:-2], "--seconds", "-1"])
    (not_store / "synthesis.json").write_text("{")
    assert "not valid JSON" in _one_line_exit_2(capsys, ["evaluate", str(not_store)])


def test_the_shipped_store_serves_without_data(tmp_path, capsys):
    from pipeline.synthesis.synthesize import DEFAULT_STORE

    store = open_store(DEFAULT_STORE)  # every array hashed: the shipped bytes are intact
    assert len(store.pieces) == 12 and 8.5 < store.hours * 60 < 9.5
    assert bool(np.all(store.shape == store.shape[0]))  # one subject: one hand shape
    score = write_score(tmp_path / "score.mid", seconds=2.0)
    out = tmp_path / "out"
    assert main.main(["synthesize", str(score), str(out), "--method", "retrieval"]) == 0
    manifest = json.loads((out / "synthesis.json").read_text())
    assert manifest["retrieval"]["store"]["pieces"] == 12
    assert "wrote" in capsys.readouterr().err


def test_the_distance_to_the_virtual_pianist(store, tmp_path):
    from pipeline.synthesis_eval import _resample, evaluate_synthesis

    score = write_score(tmp_path / "score.mid", seed=8, seconds=1.0)
    synthesize(score, tmp_path / "out", store=open_store(store))
    report = evaluate_synthesis(tmp_path / "out", ik=False, pianist=True)
    distances = report["pianist"]
    assert distances["mpjpe_mm"] == distances["references"]["retrieval"] > 0
    assert 0.9 <= distances["pianist_f1"] <= 1.0
    joints = np.arange(4, dtype=float)[:, None, None, None] * np.ones((4, 2, 21, 3))
    halves = _resample(joints, np.array([0.5, 2.25, 3.5]) / FPS)
    assert halves[0, 0, 0, 0] == 0.5 and halves[1, 1, 20, 2] == 2.25 and np.isnan(halves[2]).all()


def test_a_store_of_another_dataset_version_gives_one_line(tmp_path, capsys):
    dataset = write_tiny_dataset(tmp_path / "data", pieces=1, seconds=2.0)
    build_store(dataset, tmp_path / "store")
    write_tiny_dataset(tmp_path / "data", pieces=1, seconds=2.0, seed=4)  # a new version
    score = str(write_score(tmp_path / "score.mid", seconds=1.0))
    argv = ["synthesize", score, str(tmp_path / "out"), "--method", "retrieval"]
    assert "stale" in _one_line_exit_2(capsys, [*argv, "--data", str(tmp_path / "store")])
    assert not (tmp_path / "out").exists()
