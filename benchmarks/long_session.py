"""A long processed session for the benchmarks, made by repeating a short one in time.

Performing and reconstructing ten minutes of music takes most of an hour on two cores; what a
benchmark of the application measures (reading, sampling and drawing arrays of that length)
does not depend on the motion being new. So a short demo session is made and processed once,
and its MIDI, keypoints, results and ground truth are tiled to ``frames`` frames, with fresh
stage records (every stage up to date, as after ``process``).

    python benchmarks/long_session.py OUT [--minutes 10] [--seed-seconds 20]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.core.midi import Notes, read_midi, write_midi  # noqa: E402
from pipeline.data.capture import load_capture  # noqa: E402
from pipeline.data.layout import GROUND_TRUTH_DIR, RESULTS_DIR  # noqa: E402
from pipeline.data.results import write_record  # noqa: E402
from pipeline.process import process_session  # noqa: E402
from pipeline.stages import STAGES  # noqa: E402
from pipeline.synthetic.demo import DemoOptions, write_demo_session  # noqa: E402

#: Arrays whose first axis is not frames (kept as they are when tiling).
_NOT_PER_FRAME = {"betas"}


def write_long_session(out: Path, frames: int, seed_seconds: float = 20.0) -> Path:
    """Write a processed session of ``frames`` frames at ``out`` (a new folder)."""
    with tempfile.TemporaryDirectory() as scratch:
        short = Path(scratch) / "short"
        write_demo_session(short, DemoOptions(seconds=seed_seconds, video=False, seed=7))
        process_session(short, keep_sync=True)
        _tile_folder(short, out, frames)
    _refresh_records(out)
    return out


def _tile_folder(short: Path, out: Path, frames: int) -> None:
    import shutil

    shutil.copytree(short, out)
    capture = load_capture(out)
    fps = capture.session.fps
    short_frames = _frame_count(out / "keypoints2d.npz", capture.session.cameras[0])
    repeats = -(-frames // short_frames)
    _tile_npz(out / "keypoints2d.npz", frames, per_camera_frames=True)
    for folder in (out / RESULTS_DIR, out / GROUND_TRUTH_DIR):
        for path in folder.glob("*.npz"):
            _tile_npz(path, frames, per_camera_frames=path.name in ("outliers.npz",))
    performance = read_midi(out / "performance.mid")
    period_s = short_frames / fps
    notes = Notes.concatenate(performance.notes.shifted(k * period_s) for k in range(repeats))
    write_midi(out / "performance.mid", notes[notes.onset_s < frames / fps])


def _frame_count(path: Path, camera: str) -> int:
    with np.load(path) as data:
        return len(data[f"{camera}/score"])


def _tile_npz(path: Path, frames: int, *, per_camera_frames: bool) -> None:
    """Repeat every per-frame array of ``path`` to ``frames`` frames (the frame axis is the
    first, or the second for per-camera arrays ``(C, F, ...)``)."""
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    tiled = {}
    for key, array in arrays.items():
        axis = 1 if (array.ndim >= 2 and key in ("inliers", "reproj_error")) else 0
        if key in _NOT_PER_FRAME or array.ndim == 0:
            tiled[key] = array
            continue
        if per_camera_frames or "/" in key:
            axis = 0
        count = array.shape[axis]
        reps = [1] * array.ndim
        reps[axis] = -(-frames // count)
        tiled[key] = np.take(np.tile(array, reps), np.arange(frames), axis=axis)
    np.savez_compressed(path, **tiled)


def _refresh_records(out: Path) -> None:
    capture = load_capture(out)
    for stage in STAGES:
        result = stage.result_path(out)
        if result.is_file():
            inputs = stage.inputs(capture)
            write_record(out, stage.name, result, inputs, stage.parameters(capture))


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--seed-seconds", type=float, default=20.0)
    args = parser.parse_args(argv)
    out = Path(args.out)
    frames = round(args.minutes * 60 * 59.94)
    write_long_session(out, frames, args.seed_seconds)
    print(f"wrote {out}: {frames} frames")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
