"""Triangulation speed and accuracy against aniposelib's ``CameraGroup.triangulate_ransac``.

Run ``python benchmarks/bench_triangulation.py`` for a demo-like data set made on the spot (two
hands wandering over the keys, seen by the demo's five-camera rig at 640x360, with the demo's
detector model: 2 px noise at 1920 px, occlusion, 5% misses, 3% outliers), or
``python benchmarks/bench_triangulation.py SESSION`` for a synthetic session written by
``main.py demo`` (its keypoints are put on the common timeline with the session's offsets and
compared with ``ground_truth/joints3d.npz``).

Both triangulate the same detections in the same run. aniposelib is slow (a Python loop over
points and camera subsets), so it is timed on a subset of frames (``--anipose-frames``, 20 by
default: 840 points) and its rate extrapolated; ours runs on every frame. Printed figures:
frames per second of each (wall clock, best of three; ours also per CPU second, which is what a
busy shared machine still measures fairly), their ratio, and the median and mean 3D error of each
against the truth on the subset. Targets: at least 5,000 frames/s, 1,000 times aniposelib's rate,
a median 3D error no larger than aniposelib's.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.data.calibration import Calibration, save_calibration
from pipeline.data.capture import load_capture
from pipeline.data.keypoints2d import keypoints_on_common_timeline, load_keypoints2d
from pipeline.reconstruction.triangulation import triangulate
from pipeline.synthetic.cameras import synthetic_calibration
from pipeline.synthetic.detections import DetectorNoise, detect


def demo_like_data(frames: int, seed: int = 0):
    """``(calibration, xy (C, F, 2, 21, 2), score (C, F, 2, 21), truth (F, 2, 21, 3))``."""
    rng = np.random.default_rng(seed)
    hand = np.zeros((21, 3))
    for finger in range(5):
        for phalanx in range(4):
            hand[1 + 4 * finger + phalanx] = [(finger - 2) * 0.02, 0.03 + 0.025 * phalanx, 0.05]
    drift = np.cumsum(rng.normal(0.0, 0.002, (frames, 2, 1, 3)), axis=0)
    drift -= drift.mean(axis=0)
    wiggle = rng.normal(0.0, 0.004, (frames, 2, 21, 3))
    truth = np.stack([hand + [-0.2, 0.0, 0.0], hand + [0.2, 0.0, 0.0]])[None] + drift + wiggle
    calibration = synthetic_calibration(5, (640, 360), seed, focus_x=0.0, span_m=0.9)
    found = [detect(truth, camera, DetectorNoise(), rng) for camera in calibration]
    xy = np.stack([f.xy for f in found]).astype(np.float64)
    score = np.stack([f.score for f in found]).astype(np.float64)
    return calibration, xy, score, truth


def session_data(folder: Path):
    """The same four arrays from a synthetic session (keypoints on its common timeline)."""
    capture = load_capture(folder)
    session = capture.session
    truth = np.load(folder / "ground_truth" / "joints3d.npz")["xyz"].astype(np.float64)
    keypoints = load_keypoints2d(session.keypoints2d_path, session.cameras)
    xy, score, _ = keypoints_on_common_timeline(
        keypoints,
        session.cameras,
        session.sync.camera_offsets,
        len(truth),
        image_widths={camera.name: camera.size[0] for camera in capture.calibration},
    )
    return capture.calibration, xy, score, truth


def best_of_three(step):
    """Best wall-clock and CPU seconds of three runs of ``step`` (after one warm-up)."""
    step()
    walls, cpus = [], []
    for _ in range(3):
        wall, cpu = time.perf_counter(), time.process_time()
        step()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus)


def anipose_group(calibration: Calibration, folder: Path):
    """aniposelib's CameraGroup for ``calibration``, through the TOML file both read."""
    from aniposelib.cameras import CameraGroup

    path = folder / "calibration.toml"
    save_calibration(path, calibration)
    group = CameraGroup.load(str(path))
    names = [camera.get_name() for camera in group.cameras]
    return group.subset_cameras([names.index(name) for name in calibration.names])


def median_error_mm(points, truth) -> tuple[float, float]:
    error = np.linalg.norm(points - truth, axis=-1) * 1000.0
    return float(np.nanmedian(error)), float(np.nanmean(error))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", type=Path, help="a synthetic session folder")
    parser.add_argument("--frames", type=int, default=6000, help="frames of the made-up data")
    parser.add_argument("--anipose-frames", type=int, default=20, help="frames aniposelib gets")
    parser.add_argument("--threshold-px", type=float, default=None, help="ours (default: auto)")
    args = parser.parse_args(argv)
    if args.session is not None:
        calibration, xy, score, truth = session_data(args.session)
        source = f"session {args.session}"
    else:
        calibration, xy, score, truth = demo_like_data(args.frames)
        source = "demo-like data made on the spot"
    cameras, frames = xy.shape[:2]
    print(
        f"triangulation benchmark: {source}; {cameras} cameras, {frames} frames x 42 joints, "
        f"{int((score > 0).sum()):,} detections"
    )

    result = None

    def ours():
        nonlocal result
        result = triangulate(xy, score, calibration, threshold_px=args.threshold_px)

    wall, cpu = best_of_three(ours)
    ours_fps, ours_cpu_fps = frames / wall, frames / cpu
    print(
        f"  ours:       {ours_fps:>12,.0f} frames/s wall   {ours_cpu_fps:>12,.0f} frames/s CPU "
        f"({wall:.3f} s wall, {cpu:.3f} s CPU for {frames} frames)"
    )

    # aniposelib on evenly spread frames, the same detections (it takes no scores).
    subset = np.linspace(0, frames - 1, args.anipose_frames).round().astype(int)
    points = np.where((score[:, subset] > 0)[..., None], xy[:, subset], np.nan)
    points = points.reshape(cameras, -1, 2)
    # It fails on a point nobody saw; points seen once it returns as they are, so give it the
    # points seen at least twice (the others are NaN in both answers).
    seen = np.isfinite(points).all(axis=-1).sum(axis=0) >= 2
    anipose_xyz = np.full((points.shape[1], 3), np.nan)
    with tempfile.TemporaryDirectory() as folder:
        group = anipose_group(calibration, Path(folder))
        group.triangulate_ransac(points[:, seen][:, :5], undistort=True, min_cams=2)  # JAX warm-up
        wall_start, cpu_start = time.perf_counter(), time.process_time()
        anipose_xyz[seen] = group.triangulate_ransac(points[:, seen], undistort=True, min_cams=2)[0]
        anipose_wall = time.perf_counter() - wall_start
        anipose_cpu = time.process_time() - cpu_start
    anipose_fps, anipose_cpu_fps = len(subset) / anipose_wall, len(subset) / anipose_cpu
    print(
        f"  aniposelib: {anipose_fps:>12,.2f} frames/s wall   {anipose_cpu_fps:>12,.2f} frames/s "
        f"CPU ({anipose_wall:.1f} s wall for {len(subset)} frames, triangulate_ransac)"
    )
    print(
        f"  ratio:      {ours_fps / anipose_fps:>12,.0f} x (wall)   "
        f"{ours_cpu_fps / anipose_cpu_fps:>12,.0f} x (CPU)"
    )

    ours_subset = result.xyz[subset].reshape(-1, 3)
    truth_subset = truth[subset].reshape(-1, 3)
    anipose_median, anipose_mean = median_error_mm(anipose_xyz, truth_subset)
    ours_median, ours_mean = median_error_mm(ours_subset, truth_subset)
    all_median, all_mean = median_error_mm(result.xyz, truth)
    print(
        f"  3D error on the {len(subset)} frames: ours median {ours_median:.2f} mm "
        f"(mean {ours_mean:.2f}), aniposelib median {anipose_median:.2f} mm "
        f"(mean {anipose_mean:.2f})"
    )
    print(
        f"  3D error of ours on all frames: median {all_median:.2f} mm, mean {all_mean:.2f} mm; "
        f"{np.isfinite(result.xyz).all(axis=-1).mean():.2%} of joints triangulated; "
        f"aniposelib triangulated {np.isfinite(anipose_xyz).all(axis=-1).mean():.2%}"
    )
    met = (ours_fps >= 5000, ours_fps / anipose_fps >= 1000, ours_median <= anipose_median)
    print(
        "targets (>= 5,000 frames/s wall; >= 1,000 x aniposelib; median error <= aniposelib's): "
        + ", ".join("met" if ok else "MISSED" for ok in met)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
