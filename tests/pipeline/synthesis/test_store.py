"""The motion store: built once from a dataset folder, reused, refused when stale or corrupt."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.midi import piano_roll
from pipeline.data.dataset import FPS, read_dataset
from pipeline.synthesis.store import build_store, dataset_fingerprint, open_store
from pipeline.synthesis.synthesize import resolve_store
from tests.pipeline.synthesis.tiny import write_tiny_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "data", pieces=2, seconds=3.0)


@pytest.fixture(scope="module")
def store_folder(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("store") / "store"
    build_store(dataset, out)
    return out


def test_the_store_holds_every_piece_frame_by_frame(dataset, store_folder):
    store = open_store(store_folder, source=dataset)
    pieces = list(read_dataset(dataset))
    assert [p.piece_id for p in store.pieces] == [p.piece_id for p in pieces]
    assert store.frames == sum(p.frames for p in pieces)
    for k, piece in enumerate(pieces):
        rows = slice(store.piece_start[k], store.piece_start[k + 1])
        np.testing.assert_array_equal(store.joints[rows], piece.joints)
        np.testing.assert_array_equal(store.roll[rows], piano_roll(piece.notes, FPS, piece.frames))
        np.testing.assert_array_equal(store.rotation[rows, 1], piece.mano[1].global_rotation)
        np.testing.assert_array_equal(store.shape[k, 0], piece.mano[0].shape)
    assert isinstance(store.joints, np.memmap)
    assert store.weighted.max() == 1.0 and store.weighted.dtype == np.float32


def test_a_changed_dataset_makes_the_store_stale(dataset, store_folder, tmp_path):
    copy = shutil.copytree(dataset, tmp_path / "data")
    store = tmp_path / "store"
    build_store(copy, store)
    open_store(store, source=copy)
    metadata = json.loads((copy / "metadata.json").read_text())
    metadata[0]["name"] = "another name"
    (copy / "metadata.json").write_text(json.dumps(metadata))
    with pytest.raises(InputError, match="stale"):
        open_store(store, source=copy)
    with pytest.raises(InputError, match="stale"):
        resolve_store(store)


def test_a_dataset_folder_is_built_once_into_the_cache_and_rebuilt_when_changed(dataset, tmp_path):
    copy = shutil.copytree(dataset, tmp_path / "data")
    lines = []
    first = resolve_store(copy, cache=tmp_path / "cache", note=lines.append)
    again = resolve_store(copy, cache=tmp_path / "cache", note=lines.append)
    assert again.folder == first.folder and len(lines) == 1
    (copy / "001" / "midi.mid").write_bytes((dataset / "002" / "midi.mid").read_bytes())
    rebuilt = resolve_store(copy, cache=tmp_path / "cache", note=lines.append)
    assert rebuilt.fingerprint == dataset_fingerprint(copy) != first.fingerprint
    assert "again" in lines[-1]


def _damage_truncate(folder):
    path = folder / "joints.npy"
    path.write_bytes(path.read_bytes()[:-100])


def _damage_flip(folder):
    data = bytearray((folder / "roll.npy").read_bytes())
    data[-1] ^= 1
    (folder / "roll.npy").write_bytes(bytes(data))


def _damage_remove(folder):
    (folder / "pose.npy").unlink()


def _damage_version(folder):
    manifest = json.loads((folder / "store.json").read_text())
    manifest["version"] = 99
    (folder / "store.json").write_text(json.dumps(manifest))


def _damage_json(folder):
    (folder / "store.json").write_text("{not json")


@pytest.mark.parametrize(
    ("damage", "words"),
    [
        (_damage_truncate, "corrupt or truncated"),
        (_damage_flip, "bytes changed"),
        (_damage_remove, "missing"),
        (_damage_version, "version 99"),
        (_damage_json, "not valid JSON"),
    ],
)
def test_a_damaged_store_is_refused_in_one_line(store_folder, tmp_path, damage, words):
    folder = shutil.copytree(store_folder, tmp_path / "store")
    damage(folder)
    with pytest.raises(InputError, match=words) as caught:
        open_store(folder)
    assert "\n" not in str(caught.value) and str(folder) in str(caught.value)


def test_the_store_refuses_to_overwrite_other_files(dataset, tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="other files"):
        build_store(dataset, tmp_path)
