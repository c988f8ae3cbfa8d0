"""One writer per session: the lock, its holder, and a dead holder's lock released by the OS."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.core.errors import InputError
from pipeline.data.session_lock import SessionLock, SessionLocked, lock_holder, session_lock
from tests.test_cli import ROOT, run_main

HOLD = """
import sys, time
from pipeline.data.session_lock import session_lock
with session_lock(sys.argv[1], "a test writer"):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def hold_in_another_process(folder: Path, seconds: float = 60.0) -> subprocess.Popen:
    """A process that takes the session's lock and keeps it ``seconds`` (until killed)."""
    child = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), str(seconds)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert child.stdout.readline().strip() == "held"
    return child


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    child = hold_in_another_process(tmp_path)
    try:
        assert "a test writer (process" in lock_holder(tmp_path)
        written_by = r"is being written by a test writer \(process \d+"
        with pytest.raises(SessionLocked, match=written_by), session_lock(tmp_path, "me"):
            pass
        start = time.monotonic()
        with pytest.raises(SessionLocked):
            SessionLock(tmp_path, "me").acquire(wait_s=0.3)
        assert time.monotonic() - start >= 0.3
    finally:
        child.kill()
        child.wait()


def test_a_killed_holder_leaves_the_session_free(tmp_path):
    child = hold_in_another_process(tmp_path)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert lock_holder(tmp_path) is None
    with session_lock(tmp_path, "me"):
        assert lock_holder(tmp_path).startswith("me (process")
    assert lock_holder(tmp_path) is None


def test_a_waiting_writer_gets_the_lock_when_the_holder_finishes(tmp_path):
    child = hold_in_another_process(tmp_path, seconds=0.5)
    try:
        with session_lock(tmp_path, "me", wait_s=10):
            assert child.wait(timeout=10) == 0
    finally:
        child.kill()


def test_a_missing_or_read_only_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no such session"):
        SessionLock(tmp_path / "missing", "me").acquire()
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(InputError, match="cannot be written"):
            SessionLock(folder, "me").acquire()
    finally:
        folder.chmod(0o755)


def test_process_refuses_a_session_another_writer_holds(small_synthetic_session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(small_synthetic_session, folder)
    child = hold_in_another_process(folder)
    try:
        result = run_main("process", str(folder))
        assert result.returncode == 2
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, result.stderr
        assert "is being written by a test writer" in lines[0] and str(folder) in lines[0]
        assert not (folder / "results").exists()
    finally:
        child.kill()
        child.wait()
    assert run_main("process", str(folder), "--stages", "sync,triangulate").returncode == 0


def test_two_process_runs_at_once_never_both_write(small_synthetic_session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(small_synthetic_session, folder)
    command = [sys.executable, "main.py", "process", str(folder), "--force"]
    first = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    # The second starts once the first writes (on a loaded machine the first could otherwise
    # be done before the second has started, and both would rightly succeed).
    deadline = time.monotonic() + 120
    while lock_holder(folder) is None and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    second = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    outcomes = [(run.wait(timeout=300), run.stderr.read()) for run in (first, second)]
    codes = sorted(code for code, _ in outcomes)
    assert codes == [0, 2], outcomes
    refused = next(err for code, err in outcomes if code == 2)
    assert "is being written by main.py process" in refused
