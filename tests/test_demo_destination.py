"""``demo OUT`` writes only into a new or empty folder, or over a demo session of its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from pipeline.core.errors import InputError
from pipeline.synthetic.demo import MARKER, DemoOptions, write_demo_session
from tests.test_cli import assert_one_line_error, run_main

QUICK = DemoOptions(seconds=1.0, video=False, seed=3)


def test_a_folder_that_looks_like_a_demo_is_not_replaced(tmp_path):
    folder = tmp_path / "x"
    (folder / "ground_truth").mkdir(parents=True)
    (folder / "precious.txt").write_text("keep")
    result = run_main("demo", str(folder), "--seconds", "1", "--no-video")
    assert_one_line_error(result, "demo did not write it")
    assert (folder / "precious.txt").read_text() == "keep"


def test_a_demo_is_replaced_by_a_new_one_but_not_once_it_holds_work(tmp_path):
    folder = tmp_path / "demo"
    write_demo_session(folder, QUICK)
    assert (folder / MARKER).is_file()
    first = (folder / "session.json").stat().st_mtime_ns
    write_demo_session(folder, QUICK)  # its own, unchanged: replaced
    assert (folder / "session.json").stat().st_mtime_ns != first
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing left over
    # The user's work in it (a note in session.json, results) makes it the user's.
    data = json.loads((folder / "session.json").read_text())
    data["notes"] = "my notes"
    (folder / "session.json").write_text(json.dumps(data))
    (folder / "results").mkdir()
    (folder / "results" / "keypoints3d.npz").write_bytes(b"x")
    with pytest.raises(InputError, match=r"holds 2 file\(s\) demo did not write or that changed"):
        write_demo_session(folder, QUICK)
    assert json.loads((folder / "session.json").read_text())["notes"] == "my notes"


def test_a_killed_runs_hidden_folders_are_cleaned_up(tmp_path):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = [tmp_path / f".demo.ab12cd34-{gone.pid}", tmp_path / f".demo.old-{gone.pid}"]
    alive = tmp_path / f".demo.ef56gh78-{os.getpid()}"
    unrelated = tmp_path / ".demo.backup"
    for path in (*stale, alive, unrelated):
        path.mkdir()
    write_demo_session(tmp_path / "demo", QUICK)
    assert not any(path.exists() for path in stale)
    assert alive.is_dir() and unrelated.is_dir()
