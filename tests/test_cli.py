"""The contract's commands: exit codes, one-line errors, the screenshot."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.sessions import write_minimal_session

ROOT = Path(__file__).resolve().parents[1]


def run_main(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run(
        [sys.executable, "main.py", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


def test_unknown_command_is_one_line():
    assert_one_line_error(run_main("frobnicate"), "invalid choice")


def test_open_missing_session_is_one_line(tmp_path):
    assert_one_line_error(run_main("open", str(tmp_path / "none")), str(tmp_path / "none"))


def test_open_session_with_a_missing_file_names_it(tmp_path):
    folder = write_minimal_session(tmp_path / "s")
    (folder / "calibration.toml").unlink()
    assert_one_line_error(
        run_main("open", str(folder), "--screenshot", str(tmp_path / "x.png")),
        "calibration.toml: does not exist",
        "'calibration'",
    )
    assert not (tmp_path / "x.png").exists()


def test_open_with_screenshot_writes_a_png(tmp_path):
    folder = write_minimal_session(tmp_path / "s", notes="hello")
    png = tmp_path / "shot.png"
    result = run_main("open", str(folder), "--screenshot", str(png))
    assert result.returncode == 0, result.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 5000


def test_screenshot_never_waits_for_a_recovery_answer(tmp_path):
    """An autosave newer than session.json would be offered in a modal question: not here."""
    from app.document import autosave_path

    folder = write_minimal_session(tmp_path / "s", notes="hello")
    autosave_path(folder).write_text((folder / "session.json").read_text(), encoding="utf-8")
    png = tmp_path / "shot.png"
    result = run_main("open", str(folder), "--screenshot", str(png))
    assert result.returncode == 0, result.stderr
    assert png.is_file()
    assert "unsaved edits from an earlier run are waiting; not offered" in result.stderr
    assert autosave_path(folder).is_file()  # left for the application to recover


def test_screenshot_into_a_missing_folder_is_refused(tmp_path):
    folder = write_minimal_session(tmp_path / "s")
    assert_one_line_error(
        run_main("open", str(folder), "--screenshot", str(tmp_path / "no" / "x.png")),
        "does not exist",
    )


def test_open_refuses_a_calibration_without_the_sessions_cameras(tmp_path):
    folder = write_minimal_session(tmp_path / "s", cameras=("cam0", "cam1"))
    data = (folder / "session.json").read_text().replace('"cam1"]', '"cam1", "cam7"]')
    (folder / "session.json").write_text(data)
    assert_one_line_error(
        run_main("open", str(folder), "--screenshot", str(tmp_path / "x.png")),
        "calibration.toml",
        "no camera named 'cam7'",
    )


def test_open_refuses_a_truncated_midi_file(tmp_path):
    folder = write_minimal_session(tmp_path / "s")
    midi = folder / "performance.mid"
    midi.write_bytes(midi.read_bytes()[:30])
    assert_one_line_error(
        run_main("open", str(folder), "--screenshot", str(tmp_path / "x.png")), "performance.mid"
    )


def test_corpus_without_sources_is_one_line(tmp_path):
    assert_one_line_error(run_main("corpus", str(tmp_path / "c")), "nothing to play")
    assert not (tmp_path / "c").exists()


def test_corpus_with_a_truncated_midi_file_names_it(tmp_path):
    truncated = tmp_path / "cut.mid"
    truncated.write_bytes((ROOT / "resources" / "midi" / "runs.mid").read_bytes()[:100])
    assert_one_line_error(
        run_main("corpus", str(tmp_path / "c"), "--midi", str(truncated)), "cut.mid", "truncated"
    )
    assert not (tmp_path / "c").exists()


def test_corpus_bad_hand_scales_are_a_usage_error(tmp_path):
    assert_one_line_error(
        run_main("corpus", str(tmp_path / "c"), "--exercises", "--hand-scales", "big"),
        "expected numbers",
    )


def test_corpus_writes_the_dataset_layout_from_a_midi_file(tmp_path):
    from pipeline.core.midi import Notes, write_midi
    from pipeline.data.dataset import read_dataset

    midi = tmp_path / "tiny.mid"
    write_midi(midi, Notes([0.0, 0.4, 0.8], [0.35, 0.75, 1.2], [60, 64, 67], 80))
    out = tmp_path / "corpus"
    result = run_main("corpus", str(out), "--midi", str(midi), "--workers", "1")
    assert result.returncode == 0, result.stderr
    assert "wrote 1 pieces" in result.stderr
    (piece,) = list(read_dataset(out))
    assert sorted(piece.notes.pitch.tolist()) == [60, 64, 67]
    assert piece.joints.shape[1:] == (2, 21, 3)


def test_a_bug_is_one_line_and_a_log_file_never_a_traceback(monkeypatch, tmp_path, capsys):
    import main as cli

    def broken(_args):
        raise ZeroDivisionError("a deliberate bug\nover two lines")

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    monkeypatch.setattr(cli, "_evaluate", broken)
    assert cli.main(["evaluate", str(tmp_path)]) == cli.EXIT_BUG
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "Traceback" not in lines[0]
    assert "unexpected error (ZeroDivisionError: a deliberate bug over two lines)" in lines[0]
    (log,) = (tmp_path / "furelise-studio" / "logs").glob("error-*.log")
    assert str(log) in lines[0]
    assert "Traceback" in log.read_text() and "ZeroDivisionError" in log.read_text()


def test_a_reader_that_goes_away_ends_the_output_quietly(processed_synthetic_session):
    import subprocess
    import sys

    folder = processed_synthetic_session
    # A reader that closes at once: the writer meets a broken pipe on its first write.
    reader = subprocess.Popen([sys.executable, "-c", "pass"], stdin=subprocess.PIPE)
    reader.wait()
    result = subprocess.run(
        [sys.executable, "main.py", "evaluate", str(folder), "--json"],
        cwd=ROOT,
        stdout=reader.stdin,
        stderr=subprocess.PIPE,
        text=True,
        timeout=120,
    )
    reader.stdin.close()
    assert "Traceback" not in result.stderr and "BrokenPipe" not in result.stderr
    assert result.returncode == 141, result.stderr  # as a shell reports a piped command


def test_a_bug_in_one_session_of_a_batch_does_not_stop_the_others(monkeypatch, tmp_path, capsys):
    import main as cli
    import pipeline.process

    done = []

    def process_session(path, stages, **kwargs):
        if str(path).endswith("a"):
            raise KeyError("a deliberate bug")
        done.append(path)
        return []

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    monkeypatch.setattr(pipeline.process, "process_session", process_session)
    assert cli.main(["process", str(tmp_path / "a"), str(tmp_path / "b")]) == cli.EXIT_BAD_INPUT
    assert done == [str(tmp_path / "b")]
    err = capsys.readouterr().err
    assert "unexpected error (KeyError: 'a deliberate bug')" in err and "Traceback" not in err
    assert err.strip().endswith(f"1 of 2 sessions processed; not processed: {tmp_path / 'a'}")
