"""Scrubbing and playback latency of the camera grid, against decoding on the GUI thread.

Usage (from the repository root, with a display or under ``scripts/with_display.sh``)::

    .venv/bin/python benchmarks/bench_scrub.py [SESSION] [--requests N] [--pace-ms MS]
        [--seconds S] [--around AFTER,BEFORE] [--size WxH] [--screenshot PNG --frame F]

``SESSION`` is a capture session with videos; without it, a 5 s demo session is written into a
temporary folder first (``python main.py demo OUT --seconds 5``). A :class:`CameraGrid` of every
camera, fed by a :class:`FrameSource`, then

- **scrubs**: a fixed random sequence of jumps anywhere and runs of single steps forward and
  back, at most one request per ``MS`` (key repeat); the latency from each request until every
  view shows its frame (``frameShown``) and until it is painted (p50 / p95 / max, ms);
- **drags** the timeline: a mouse move every 1/60 s, 2 to 8 frames each, handled as Qt delivers
  moves (only the latest when the GUI thread comes back from other work); how long after the
  last move its frame shows, and the longest the GUI thread was busy with one move;
- **plays** at the session's frame rate for ``S`` seconds, asking on each timer tick for the
  frame that is due now (prefetching the next ones): frames shown by every view, frames
  dropped, and how late each frame was shown (drift, ms);
- repeats the scrub and the drag **naively**: one reader per camera on the GUI thread, each
  request decoding every camera's frame in turn before showing it; the ratio of latencies.

Overlays (detections, verdicts, reprojections) are built from the session's files before the
timing and set with each frame, as the application does. Figures only: no assertion on time.
With ``--screenshot``, the grid at common frame ``F`` is saved instead.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from PySide6.QtCore import QElapsedTimer, QEventLoop, Qt, QTimer  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from pipeline.data.capture import Capture, load_capture  # noqa: E402
from pipeline.data.keypoints2d import load_keypoints2d  # noqa: E402
from pipeline.data.layout import KEYPOINTS3D_FILE, results_file  # noqa: E402
from pipeline.data.video import VideoReader  # noqa: E402
from pipeline.reconstruction.triangulation import overrides_from_session  # noqa: E402
from widgets.camera_view import CameraGrid, DetectionOverlay, overlay_from_results  # noqa: E402
from widgets.frame_source import (  # noqa: E402
    DEFAULT_PREFETCH_AROUND,
    FrameSource,
    rgb_to_qimage,
)

PREFETCH_FRAMES = 8
WAIT_LIMIT_S = 5.0


# --------------------------------------------------------------------------------------------
# The session's frames and overlays


class SessionFrames:
    """Which video frame and overlay each camera shows at a common frame of a session."""

    def __init__(self, capture: Capture) -> None:
        session = capture.session
        self.session = session
        self.cameras = list(session.cameras)
        self.calibration = capture.calibration
        path = session.keypoints2d_path
        self.keypoints = None
        if path is not None and path.exists():
            self.keypoints = load_keypoints2d(path, self.cameras)
        self.results = None
        triangulated = results_file(session.root, KEYPOINTS3D_FILE)
        if triangulated.exists():
            with np.load(triangulated) as npz:
                self.results = {key: npz[key] for key in ("xyz", "inliers", "reproj_error")}
        self.overrides = None
        if self.results is not None:
            frames = self.results["xyz"].shape[0]
            self.overrides, _ = overrides_from_session(session, frames)

    def video_frames(self, common_frame: int) -> dict[str, int]:
        offsets = self.session.sync.camera_offsets
        return {c: round(common_frame + offsets[c]) for c in self.cameras}

    def overlays(self, common_frame: int) -> dict[str, DetectionOverlay | None]:
        return {
            camera: self.overlay(common_frame, camera, frame)
            for camera, frame in self.video_frames(common_frame).items()
        }

    def overlay(self, common_frame: int, camera: str, video_frame: int) -> DetectionOverlay | None:
        if self.keypoints is None:
            return None
        detections = self.keypoints[camera]
        if not 0 <= video_frame < detections.frame_count:
            return None
        xy, score = detections.xy[video_frame], detections.score[video_frame]
        results = self.results
        if results is None or not 0 <= common_frame < results["xyz"].shape[0]:
            return overlay_from_results(xy, score)
        c = self.cameras.index(camera)
        reprojected = self.calibration[camera].project(results["xyz"][common_frame])
        return overlay_from_results(
            xy,
            score,
            inliers=results["inliers"][c, common_frame],
            reprojected=reprojected,
            reproj_error=results["reproj_error"][c, common_frame],
            force_in=self.overrides.force_in[c, common_frame],
            force_out=self.overrides.force_out[c, common_frame],
        )


def write_demo_session(folder: Path) -> Path:
    out = folder / "demo"
    print(f"writing a 5 s demo session into {out} ...", file=sys.stderr)
    subprocess.run(
        [sys.executable, str(ROOT / "main.py"), "demo", str(out), "--seconds", "5"], check=True
    )
    return out


# --------------------------------------------------------------------------------------------
# Measuring


def wait_until(app: QApplication, done: Callable[[], bool], limit_s: float = WAIT_LIMIT_S) -> bool:
    """Process events until ``done()`` or ``limit_s`` seconds; whether it got done."""
    deadline = time.perf_counter() + limit_s
    while not done():
        if time.perf_counter() > deadline:
            return False
        app.processEvents(QEventLoop.ProcessEventsFlag.WaitForMoreEvents, 5)
    return True


def scrub_sequence(frame_count: int, requests: int, seed: int) -> list[int]:
    """Common frames to visit: random jumps, each followed by a run of single steps."""
    rng = np.random.default_rng(seed)
    frames: list[int] = []
    while len(frames) < requests:
        frame = int(rng.integers(0, frame_count))
        frames.append(frame)
        step = 1 if rng.random() < 0.6 else -1  # forward more often than back, as people do
        for _ in range(int(rng.integers(3, 12))):
            frame = min(max(frame + step, 0), frame_count - 1)
            frames.append(frame)
    return frames[:requests]


def percentiles_ms(seconds: list[float]) -> str:
    ms = np.asarray(seconds) * 1000
    return (
        f"p50 {np.percentile(ms, 50):6.1f}  p95 {np.percentile(ms, 95):6.1f}  "
        f"max {ms.max():6.1f} ms"
    )


def paint_pending(app: QApplication) -> None:
    """Paint what is waiting to be painted (each view once, as the event loop would)."""
    app.sendPostedEvents()
    app.processEvents()


def idle_until(app: QApplication, moment: float) -> None:
    """Let the event loop run (paints, prefetch results) until ``moment`` (perf_counter s)."""
    app.processEvents()
    while time.perf_counter() < moment:
        app.processEvents(QEventLoop.ProcessEventsFlag.WaitForMoreEvents, 1)


def bench_scrub(
    app, grid: CameraGrid, frames: SessionFrames, sequence: list[int], pace_s: float
) -> list[float]:
    """Latency of each request until every view shows it, then until it is painted (s)."""
    shown, painted, lost = [], [], 0
    start = time.perf_counter()
    for common in sequence:
        overlays = frames.overlays(common)
        video_frames = frames.video_frames(common)
        idle_until(app, start + pace_s)  # what is left of the pause between two requests
        start = time.perf_counter()
        grid.show_frame(common, video_frames, overlays)
        if not wait_until(app, grid.is_frame_shown):
            lost += 1
            continue
        shown.append(time.perf_counter() - start)
        paint_pending(app)
        painted.append(time.perf_counter() - start)
    print(f"  request -> every view has its frame: {percentiles_ms(shown)}")
    print(f"  request -> painted on screen:        {percentiles_ms(painted)}")
    if lost:
        print(f"  {lost} requests not shown within {WAIT_LIMIT_S:g} s")
    return painted


def show_decoded(app, grid: CameraGrid, frames: SessionFrames, readers, common: int, overlays):
    """The peer's way: decode every camera's frame of ``common`` in turn on the GUI thread,
    show it with its overlay, paint."""
    for camera, video_frame in frames.video_frames(common).items():
        reader, view = readers[camera], grid.view(camera)
        inside = 0 <= video_frame < len(reader)
        view.set_image(rgb_to_qimage(reader.frame(video_frame)) if inside else None)
        view.set_overlay(overlays[camera])
    paint_pending(app)


def bench_naive(
    app, grid: CameraGrid, frames: SessionFrames, sequence: list[int], pace_s: float
) -> list[float]:
    """The same requests, decoding each camera's frame in turn on the GUI thread (s)."""
    grid.set_frame_source(None)
    readers = {c: VideoReader(frames.session.video_path(c)) for c in frames.cameras}
    latencies = []
    start = time.perf_counter()
    try:
        for common in sequence:
            overlays = frames.overlays(common)
            idle_until(app, start + pace_s)
            start = time.perf_counter()
            show_decoded(app, grid, frames, readers, common, overlays)
            latencies.append(time.perf_counter() - start)
    finally:
        for reader in readers.values():
            reader.close()
    print(f"  request -> painted on screen:        {percentiles_ms(latencies)}")
    return latencies


def due_moves(start: float, count: int, rate_hz: float):
    """Indices of the mouse moves to handle, as Qt delivers them: when the GUI thread comes back
    from other work, only the latest move that happened meanwhile (Qt compresses mouse moves)."""
    handled = -1
    while handled < count - 1:
        due = min(int((time.perf_counter() - start) * rate_hz), count - 1)
        if due > handled:
            handled = due
            yield due
        else:
            yield None  # nothing new yet


def drag(app, grid: CameraGrid, moves: list[int], rate_hz: float, show) -> tuple[int, float]:
    """Play a drag; ``show(common)`` handles a move. Moves handled, the GUI's longest move (s)."""
    handled, longest = 0, 0.0
    start = time.perf_counter()
    for k in due_moves(start, len(moves), rate_hz):
        if k is None:
            app.processEvents(QEventLoop.ProcessEventsFlag.WaitForMoreEvents, 1)
            continue
        before = time.perf_counter()
        show(moves[k])
        longest = max(longest, time.perf_counter() - before)
        handled += 1
    return handled, longest


def bench_drag(app, grid: CameraGrid, frames: SessionFrames, moves: list[int], rate_hz: float):
    """A drag of the timeline: a request per mouse move handled, never waiting for frames."""
    complete = []
    grid.frameShown.connect(complete.append)

    def show(common: int) -> None:
        grid.show_frame(common, frames.video_frames(common), frames.overlays(common))

    start = time.perf_counter()
    handled, longest = drag(app, grid, moves, rate_hz, show)
    last_move = start + (len(moves) - 1) / rate_hz
    wait_until(app, grid.is_frame_shown)
    settled = time.perf_counter() - last_move
    grid.frameShown.disconnect(complete.append)
    during = len(set(complete) - {moves[-1]})
    print(
        f"  frame source: last frame shown {1000 * settled:4.0f} ms after the last move; "
        f"{handled} moves handled, {during} complete frames shown on the way; "
        f"GUI busy at most {1000 * longest:.1f} ms per move"
    )


def bench_drag_naive(app, grid: CameraGrid, frames: SessionFrames, moves, rate_hz: float):
    grid.set_frame_source(None)
    readers = {c: VideoReader(frames.session.video_path(c)) for c in frames.cameras}

    def show(common: int) -> None:
        show_decoded(app, grid, frames, readers, common, frames.overlays(common))

    start = time.perf_counter()
    try:
        handled, longest = drag(app, grid, moves, rate_hz, show)
    finally:
        for reader in readers.values():
            reader.close()
    settled = time.perf_counter() - (start + (len(moves) - 1) / rate_hz)
    print(
        f"  naive:        last frame shown {1000 * settled:4.0f} ms after the last move; "
        f"{handled} moves handled, each shown; GUI busy at most {1000 * longest:.1f} ms per move"
    )


def drag_moves(frame_count: int, seed: int, count: int = 90) -> list[int]:
    """Frames under the cursor during a drag: 2 to 8 frames per move, mostly one way."""
    rng = np.random.default_rng(seed + 1)
    frame = frame_count // 3
    moves = []
    for _ in range(count):
        frame = int(np.clip(frame + rng.integers(2, 9) * (1 if rng.random() < 0.8 else -1),
                            0, frame_count - 1))  # fmt: skip
        moves.append(frame)
    return moves


def bench_playback(app, grid: CameraGrid, frames: SessionFrames, start: int, last: int) -> None:
    fps = frames.session.fps
    shown_at: dict[int, float] = {}
    grid.frameShown.connect(lambda common: shown_at.setdefault(common, clock()))
    timer_clock = QElapsedTimer()
    timer_clock.start()

    def clock() -> float:
        return timer_clock.nsecsElapsed() * 1e-9

    asked = {"frame": None}

    def tick() -> None:
        due = min(start + int(clock() * fps), last)
        if due != asked["frame"]:
            asked["frame"] = due
            grid.show_frame(
                due, frames.video_frames(due), frames.overlays(due), prefetch=PREFETCH_FRAMES
            )

    timer = QTimer()
    timer.setTimerType(Qt.TimerType.PreciseTimer)
    timer.setInterval(4)
    timer.timeout.connect(tick)
    tick()
    timer.start()
    wait_until(app, lambda: asked["frame"] == last and last in shown_at, (last - start) / fps + 3)
    timer.stop()
    timer.timeout.disconnect(tick)
    total = last - start + 1
    lag_ms = [1000 * (t - (f - start) / fps) for f, t in sorted(shown_at.items())]
    print(
        f"  {total / fps:.1f} s at {fps:g} fps: {len(shown_at)} of {total} frames shown, "
        f"{total - len(shown_at)} dropped"
    )
    if lag_ms:
        lag = np.asarray(lag_ms)
        print(
            f"  drift (shown after due): p50 {np.percentile(lag, 50):5.1f}  "
            f"p95 {np.percentile(lag, 95):5.1f}  max {lag.max():5.1f} ms; "
            f"at the end {lag[-1]:5.1f} ms"
        )


# --------------------------------------------------------------------------------------------


def open_grid(
    frames: SessionFrames, size: tuple[int, int], around: tuple[int, int] = DEFAULT_PREFETCH_AROUND
) -> tuple[CameraGrid, FrameSource]:
    sizes = {camera.name: camera.size for camera in frames.calibration}
    grid = CameraGrid(frames.cameras, sizes)
    grid.resize(*size)
    grid.setWindowTitle("Camera grid")
    videos = {c: frames.session.video_path(c) for c in frames.cameras}
    source = FrameSource(videos, prefetch_around=around)
    grid.set_frame_source(source)
    grid.show()
    return grid, source


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", type=Path, help="session folder (with videos)")
    parser.add_argument("--requests", type=int, default=300, help="scrub requests")
    parser.add_argument("--seconds", type=float, default=5.0, help="playback duration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--pace-ms", type=float, default=33.0, help="least time between two scrub requests"
    )
    parser.add_argument(
        "--around",
        default=",".join(map(str, DEFAULT_PREFETCH_AROUND)),
        help="frames prefetched AFTER,BEFORE each decoded request",
    )
    parser.add_argument("--size", default="1600x900", help="grid size WxH")
    parser.add_argument("--screenshot", type=Path, help="save the grid at --frame and stop")
    parser.add_argument("--frame", type=int, default=0, help="common frame of the screenshot")
    args = parser.parse_args(argv)
    app = QApplication.instance() or QApplication(sys.argv[:1])
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.session or write_demo_session(Path(scratch))
        frames = SessionFrames(load_capture(folder))
        missing = [c for c in frames.cameras if frames.session.video_path(c) is None]
        if missing:
            print(f"{folder}: cameras without video: {', '.join(missing)}", file=sys.stderr)
            return 2
        width, height = (int(v) for v in args.size.lower().split("x"))
        around = tuple(int(v) for v in args.around.split(","))
        grid, source = open_grid(frames, (width, height), around)
        try:
            return run(app, args, grid, source, frames)
        finally:
            source.close()
            grid.close()


def run(app, args, grid: CameraGrid, source: FrameSource, frames: SessionFrames) -> int:
    cameras = frames.cameras
    problems: list[str] = []
    source.failed.connect(lambda camera, message: problems.append(message))

    def settled() -> bool:
        return all(source.frame_count(c) is not None or not source.has_video(c) for c in cameras)

    if not wait_until(app, settled):
        print("the videos did not open in time", file=sys.stderr)
        return 2
    for problem in problems:
        print(problem, file=sys.stderr)
    if args.screenshot is None and problems:
        return 2
    frame_count = source.frame_count(cameras[0])
    if args.screenshot is not None:
        common = args.frame
        grid.show_frame(common, frames.video_frames(common), frames.overlays(common))
        wait_until(app, grid.is_frame_shown)
        grid.grab().save(str(args.screenshot))
        print(f"saved {args.screenshot}")
        return 0
    sequence = scrub_sequence(frame_count, args.requests, args.seed)
    width, height = grid.width(), grid.height()
    print(
        f"{frames.session.root}: {len(cameras)} cameras, {frame_count} frames, "
        f"grid {width}x{height}, {os.cpu_count()} CPU threads"
    )
    pace_s = args.pace_ms / 1000
    print(
        f"scrubbing, {len(sequence)} requests (random jumps and single steps), at most one per "
        f"{args.pace_ms:g} ms; prefetch around each request {args.around}:"
    )
    ours = bench_scrub(app, grid, frames, sequence, pace_s)
    rate_hz = 60.0
    moves = drag_moves(frame_count, args.seed)
    print(f"dragging the timeline: {len(moves)} moves at {rate_hz:g} Hz, 2 to 8 frames each:")
    source.clear_cache()
    bench_drag(app, grid, frames, moves, rate_hz)
    print("playback:")
    source.clear_cache()
    start = frame_count // 4
    last = min(frame_count - 1, start + round(args.seconds * frames.session.fps))
    bench_playback(app, grid, frames, start, last)
    print("naive peer (same requests, decoding on the GUI thread):")
    naive = bench_naive(app, grid, frames, sequence, pace_s)
    bench_drag_naive(app, grid, frames, moves, rate_hz)
    ratio = [np.percentile(naive, q) / np.percentile(ours, q) for q in (50, 95)]
    print(f"  naive / frame source (painted): {ratio[0]:.1f}x at p50, {ratio[1]:.1f}x at p95")
    return 0


if __name__ == "__main__":
    sys.exit(main())
