"""The FürElise dataset layout: what is written reads back; bad files are refused in one line."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.core.errors import InputError
from pipeline.core.hand_dofs import dofs_to_rotations
from pipeline.core.hand_model import HandModel
from pipeline.core.midi import Notes
from pipeline.core.rotations import matrix_to_axis_angle
from pipeline.data.dataset import (
    ManoParams,
    PieceInfo,
    piece_folder_name,
    read_dataset,
    read_metadata,
    read_piece,
    write_metadata,
    write_piece,
)
from pipeline.synthetic.pianist.pose_solver import relaxed_dofs

FRAMES = 40


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q.astype(np.float32)


def _hand_params(seed: int, frames: int = FRAMES, verts: bool = False) -> ManoParams:
    rng = np.random.default_rng(seed)
    return ManoParams(
        global_translation=rng.normal(0, 0.2, (frames, 3)).astype(np.float32),
        global_rotation=_rotations(rng, frames),
        pose=rng.normal(0, 0.3, (frames, 45)).astype(np.float32),
        shape=rng.normal(0, 1, 10).astype(np.float32),
        verts=rng.normal(0, 0.1, (frames, 7, 3)).astype(np.float32) if verts else None,
    )


def _joints(seed: int = 5, frames: int = FRAMES) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 0.1, (frames, 2, 21, 3)).astype(np.float32)


NOTES = Notes([0.1, 0.3, 0.3], [0.25, 0.6, 0.5], [60, 64, 67], [70, 80, 90])


def _contract_dict(frames: int = FRAMES) -> dict:
    """What the published files hold: only the contract's keys."""
    joints = _joints(frames=frames)
    return {
        side: {
            "joints": joints[:, h],
            "mano_params": _hand_params(h, frames).as_dict(),
        }
        for h, side in enumerate(("left", "right"))
    }


def _write_raw(folder: Path, data, notes: Notes = NOTES) -> Path:
    """A piece folder written by hand (as someone else's tool would)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "motion.pkl", "wb") as handle:
        pickle.dump(data, handle, protocol=2)
    from pipeline.core.midi import write_midi

    write_midi(folder / "midi.mid", notes)
    return folder


def test_a_written_piece_reads_back_identically(tmp_path):
    joints = _joints()
    hands = (_hand_params(0), _hand_params(1))
    dofs = np.random.default_rng(3).normal(size=(FRAMES, 2, 27)).astype(np.float32)
    extra = {"furelise_studio": {"world_frame": "piano", "dofs": dofs, "f1": 0.99, "tags": ["a"]}}
    folder = write_piece(tmp_path, 7, joints, hands, NOTES, extra=extra)
    assert folder == tmp_path / "007"
    assert sorted(p.name for p in folder.iterdir()) == ["midi.mid", "motion.pkl"]
    piece = read_piece(folder)
    assert piece.piece_id == "007" and piece.frames == FRAMES
    np.testing.assert_array_equal(piece.joints, joints)
    for h in (0, 1):
        for key in ("global_translation", "global_rotation", "pose", "shape"):
            np.testing.assert_array_equal(getattr(piece.mano[h], key), getattr(hands[h], key))
        assert piece.mano[h].verts is None
    np.testing.assert_array_equal(piece.extra["furelise_studio"]["dofs"], dofs)
    assert piece.extra["furelise_studio"]["tags"] == ["a"]
    assert "piano frame" in piece.frame_note
    np.testing.assert_array_equal(piece.notes.pitch, NOTES.pitch)
    np.testing.assert_allclose(piece.notes.onset_s, NOTES.onset_s, atol=1e-3)
    np.testing.assert_allclose(piece.notes.offset_s, NOTES.offset_s, atol=1e-3)


def test_verts_are_written_only_when_asked(tmp_path):
    hands = (_hand_params(0, verts=True), _hand_params(1, verts=True))
    write_piece(tmp_path, 1, _joints(), hands, NOTES)
    from pipeline.core.safe_pickle import safe_load

    raw = safe_load(tmp_path / "001" / "motion.pkl")
    assert "verts" not in raw["left"]["mano_params"]
    write_piece(tmp_path, 1, _joints(), hands, NOTES, with_verts=True)
    piece = read_piece(tmp_path / "001")
    np.testing.assert_array_equal(piece.mano[1].verts, hands[1].verts)


def test_a_file_with_only_the_contracts_keys_reads(tmp_path):
    data = _contract_dict()
    folder = _write_raw(tmp_path / "012", data)
    piece = read_piece(folder)
    np.testing.assert_array_equal(piece.joints[:, 0], data["left"]["joints"])
    np.testing.assert_array_equal(piece.mano[1].pose, data["right"]["mano_params"]["pose"])
    assert piece.extra == {}
    assert "undocumented" in piece.frame_note and "identity" in piece.frame_note


def test_float64_arrays_and_lists_read_as_float32(tmp_path):
    data = _contract_dict()
    data["left"]["joints"] = data["left"]["joints"].astype(np.float64)
    data["right"]["mano_params"]["shape"] = data["right"]["mano_params"]["shape"].tolist()
    piece = read_piece(_write_raw(tmp_path / "001", data))
    assert piece.joints.dtype == np.float32 and piece.mano[1].shape.dtype == np.float32


class _Hostile:
    def __reduce__(self):
        return (os.system, ("touch hacked",))


def test_a_hostile_pickle_is_refused_before_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    data = _contract_dict()
    data["left"]["mano_params"]["pose"] = _Hostile()
    folder = _write_raw(tmp_path / "001", data)
    with pytest.raises(InputError) as caught:
        read_piece(folder)
    message = str(caught.value)
    assert "\n" not in message
    assert str(folder / "motion.pkl") in message and "system" in message
    assert not (tmp_path / "hacked").exists()


def _broken(mutate):
    data = _contract_dict()
    mutate(data)
    return data


def _nan_joint(d):
    d["right"]["joints"][3, 4, 1] = np.nan


def _short_right(d):
    d["right"] = {
        "joints": d["right"]["joints"][:-1],
        "mano_params": {
            k: (v if k == "shape" else v[:-1]) for k, v in d["right"]["mano_params"].items()
        },
    }


def _not_a_rotation(d):
    d["left"]["mano_params"]["global_rotation"][5] *= 2.0


BAD_FILES = {
    "no left hand": (lambda d: d.pop("left"), ["'left'", "missing"]),
    "no mano params": (lambda d: d["right"].pop("mano_params"), ["right.mano_params", "missing"]),
    "no pose": (lambda d: d["left"]["mano_params"].pop("pose"), ["left.mano_params.pose"]),
    "pose of 48": (
        lambda d: d["right"]["mano_params"].update(pose=np.zeros((FRAMES, 48), np.float32)),
        ["right.mano_params.pose", "expected (40, 45)"],
    ),
    "joints of 20": (
        lambda d: d["left"].update(joints=np.zeros((FRAMES, 20, 3), np.float32)),
        ["left.joints", "expected (N, 21, 3)"],
    ),
    "shape of 11": (
        lambda d: d["left"]["mano_params"].update(shape=np.zeros(11, np.float32)),
        ["left.mano_params.shape", "(10,)"],
    ),
    "NaN joint": (_nan_joint, ["right.joints", "NaN"]),
    "hands disagree": (_short_right, ["left has 40 frames", "right 39"]),
    "params and joints disagree": (
        lambda d: d["left"]["mano_params"].update(
            global_translation=np.zeros((FRAMES + 2, 3), np.float32)
        ),
        ["left.mano_params.global_translation", "42 frames", "joints have 40"],
    ),
    "strings for an array": (
        lambda d: d["left"]["mano_params"].update(pose="zeros"),
        ["left.mano_params.pose", "not a numeric array"],
    ),
    "not a rotation": (_not_a_rotation, ["left.mano_params.global_rotation", "frame 5"]),
    "not a dict": (lambda d: d.update(right=[1, 2, 3]), ["right", "must be a dict"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_are_refused_in_one_line_naming_file_and_key(tmp_path, case):
    mutate, expected = BAD_FILES[case]
    folder = _write_raw(tmp_path / "001", _broken(mutate))
    with pytest.raises(InputError) as caught:
        read_piece(folder)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(str(folder / "motion.pkl") + ": ")
    for part in expected:
        assert part in message


def test_a_pickle_of_a_list_is_refused(tmp_path):
    folder = _write_raw(tmp_path / "001", [1, 2])
    with pytest.raises(InputError, match="must hold a dict"):
        read_piece(folder)


def test_a_missing_midi_file_is_named(tmp_path):
    folder = _write_raw(tmp_path / "001", _contract_dict())
    (folder / "midi.mid").unlink()
    with pytest.raises(InputError, match=r"midi\.mid"):
        read_piece(folder)


def _template_motion(frames: int = 6):
    """Joints and MANO parameters of the built-in template from random relaxed-ish DoFs."""
    models = [HandModel(side, dtype=torch.float64) for side in ("left", "right")]
    rng = np.random.default_rng(11)
    joints, params = [], []
    for model in models:
        dofs = relaxed_dofs().repeat(frames, 1) + torch.as_tensor(rng.normal(0, 0.1, (frames, 27)))
        betas = torch.as_tensor(rng.normal(0, 1, 10))
        joints.append(model.forward_dofs(dofs, betas).joints21.numpy())
        rotation, local, transl = dofs_to_rotations(dofs, model.dof_frames)
        params.append(
            ManoParams(
                transl.numpy().astype(np.float32),
                rotation.numpy().astype(np.float32),
                matrix_to_axis_angle(local).flatten(-2).numpy().astype(np.float32),
                betas.numpy().astype(np.float32),
            )
        )
    return models, np.stack(joints, axis=1), params


def test_to_piano_moves_joints_and_mano_params_alike(tmp_path):
    models, joints, params = _template_motion()
    write_piece(tmp_path, 3, joints, params, NOTES)
    angle = 0.4
    transform = np.eye(4)
    transform[:3, :3] = [
        [np.cos(angle), -np.sin(angle), 0],
        [np.sin(angle), np.cos(angle), 0],
        [0, 0, 1],
    ]
    transform[:3, 3] = [0.3, -0.2, 0.05]
    piece = read_piece(tmp_path / "003", to_piano=transform)
    expected = joints @ transform[:3, :3].T + transform[:3, 3]
    np.testing.assert_allclose(piece.joints, expected, atol=1e-5)
    assert "to_piano" in piece.frame_note
    for h, model in enumerate(models):
        mano = piece.mano[h]
        posed = model(mano.global_rotation, mano.pose, mano.shape, mano.global_translation)
        np.testing.assert_allclose(posed.joints21.numpy(), expected[:, h], atol=1e-4)


def test_to_piano_must_be_rigid(tmp_path):
    write_piece(tmp_path, 1, _joints(), (_hand_params(0), _hand_params(1)), NOTES)
    with pytest.raises(InputError, match="rigid"):
        read_piece(tmp_path / "001", to_piano=np.diag([2.0, 1.0, 1.0, 1.0]))


def test_metadata_and_dataset_read_in_order_with_extras(tmp_path):
    for piece_id in (2, 1):
        write_piece(
            tmp_path, piece_id, _joints(seed=piece_id), (_hand_params(0), _hand_params(1)), NOTES
        )
    entries = [
        PieceInfo("Second", "Bach", "002", 4, {"furelise_studio": {"f1": 0.98}}),
        PieceInfo("First", "Chopin", "001", "s1"),
    ]
    write_metadata(tmp_path, entries)
    assert read_metadata(tmp_path) == entries
    pieces = list(read_dataset(tmp_path))
    assert [p.piece_id for p in pieces] == ["002", "001"]
    assert pieces[0].metadata.extra == {"furelise_studio": {"f1": 0.98}}
    np.testing.assert_array_equal(pieces[1].joints, _joints(seed=1))


def test_published_metadata_with_numeric_ids_reads(tmp_path):
    (tmp_path / "metadata.json").write_text(
        json.dumps([{"name": "Für Elise", "composer": "Beethoven", "piece_id": 3, "subject_id": 1}])
    )
    assert read_metadata(tmp_path)[0].piece_id == "003"


@pytest.mark.parametrize(
    ("entries", "expected"),
    [
        ({"name": "x"}, "a list"),
        ([{"name": "x", "composer": "y", "piece_id": 1}], "lacks 'subject_id'"),
        ([{"name": "x", "composer": "y", "piece_id": "12a", "subject_id": 1}], "piece id"),
        (
            [{"name": "x", "composer": "y", "piece_id": p, "subject_id": 1} for p in (1, "001")],
            "share piece_id 001",
        ),
    ],
)
def test_bad_metadata_is_refused(tmp_path, entries, expected):
    (tmp_path / "metadata.json").write_text(json.dumps(entries))
    with pytest.raises(InputError, match=expected):
        read_metadata(tmp_path)


def test_a_listed_piece_without_a_folder_is_refused(tmp_path):
    write_metadata(tmp_path, [PieceInfo("x", "y", "005", 1)])
    with pytest.raises(InputError, match=r"005.*no such folder"):
        read_dataset(tmp_path)


def test_the_writer_refuses_what_the_reader_would(tmp_path):
    hands = (_hand_params(0), _hand_params(1))
    with pytest.raises(ValueError, match="reader refuses"):
        write_piece(tmp_path, 1, _joints(), hands, NOTES, extra={"where": Path("/x")})
    with pytest.raises(ValueError, match="hand key"):
        write_piece(tmp_path, 1, _joints(), hands, NOTES, extra={"left": 1})
    with pytest.raises(ValueError, match="frames"):
        write_piece(tmp_path, 1, _joints(frames=FRAMES + 1), hands, NOTES)
    assert list(tmp_path.iterdir()) == []


def test_the_writer_replaces_a_piece_but_not_another_folder(tmp_path):
    hands = (_hand_params(0), _hand_params(1))
    write_piece(tmp_path, 1, _joints(seed=1), hands, NOTES)
    write_piece(tmp_path, 1, _joints(seed=2), hands, NOTES)
    np.testing.assert_array_equal(read_piece(tmp_path / "001").joints, _joints(seed=2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["001"]
    (tmp_path / "002").mkdir()
    (tmp_path / "002" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="other files"):
        write_piece(tmp_path, 2, _joints(), hands, NOTES)


def test_piece_folder_names():
    assert piece_folder_name(7) == piece_folder_name("07") == "007"
    for bad in (1000, -1, "x", True):
        with pytest.raises(ValueError):
            piece_folder_name(bad)
