"""Faults: a killed ``process`` leaves every file whole (old or new), and the next run succeeds."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from pipeline.core.npz_io import read_npz
from pipeline.process import process_session
from tests.test_cli import ROOT


def assert_every_file_whole(folder) -> None:
    """Each result and record reads completely; the session file too."""
    json.loads((folder / "session.json").read_text(encoding="utf-8"))
    results = folder / "results"
    for path in results.glob("*") if results.is_dir() else []:
        if path.name.startswith("."):
            continue  # a killed write's temporary file: removed by the next write of its target
        if path.suffix == ".npz":
            read_npz(path)
        else:
            json.loads(path.read_text(encoding="utf-8"))


@pytest.fixture()
def session(small_synthetic_session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(small_synthetic_session, folder)
    return folder


def test_a_crash_at_each_write_leaves_old_or_new_files_and_the_rerun_succeeds(session, monkeypatch):
    real_replace = os.replace
    writes = 0

    class Crash(BaseException):
        pass

    def crashing_at(k):
        def replace(source, target):
            nonlocal writes
            writes += 1
            if writes == k:
                raise Crash(target)
            return real_replace(source, target)

        return replace

    monkeypatch.setattr(os, "replace", crashing_at(0))  # counts, never crashes
    process_session(session)  # the writes of a first run
    monkeypatch.setattr(os, "replace", real_replace)
    total = writes
    assert total >= 6  # session.json and at least one result and record per stage
    for k in range(1, total + 1):
        writes = 0
        monkeypatch.setattr(os, "replace", crashing_at(k))
        with pytest.raises(Crash):
            process_session(session, force=True)
        monkeypatch.setattr(os, "replace", real_replace)
        assert_every_file_whole(session)
    outcomes = process_session(session)
    assert all(o.status in ("ran", "up to date", "kept") for o in outcomes)
    assert not [p for p in (session / "results").iterdir() if p.name.startswith(".")]


def test_killing_process_at_random_moments(session):
    command = [sys.executable, "main.py", "process", str(session), "--force"]
    for delay in (0.5, 1.5, 2.5, 4.0):
        run = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        run.send_signal(signal.SIGKILL)
        run.wait()
        assert_every_file_whole(session)
    finished = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    assert_every_file_whole(session)
