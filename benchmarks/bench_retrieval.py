"""Speed of the exact eq.-4 retrieval search against faiss's exact binary search, same run.

Run ``python benchmarks/bench_retrieval.py [--store STORE] [--score MIDI] [--hours 0.5,2,10]``.

The dataset is the binary roll of a motion store (``--store``, e.g. one built from
``main.py corpus``) or, without one, the scores the corpus plays (60 minutes of exercises and 120
Bach chorales from music21, in a fixed random order, as notes only: the search reads no motion).
It is tiled to each size
with every copy transposed by another interval (-10..+10 semitones, notes pushed off the keyboard
dropped), so that no copy repeats another: identical copies would give every window exact twins.
The query is the first 20 s (1,199 frames, 1,170 windows) of ``--score`` from its first note,
by default ``resources/midi/chords.mid``, which is in neither.

Figures per size, one line each:

- ``ours``: :func:`pipeline.synthesis.search.search` wall time (best of ``--repeats``), the index
  build time (once per store, as ``main.py motion-store`` does it), the index's bytes and the
  search's peak of new allocations (tracemalloc), the windows settled by a direct scan;
- ``faiss``: ``IndexBinaryFlat`` over the same windows as 2,640-bit codes (Hamming distance =
  squared L2 on binary rolls), k = 1, on ``--threads`` OpenMP threads: search time, code bytes;
- the ratio, and whether both found the same distances (ours are checked against faiss's).
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.midi import piano_roll, read_midi
from pipeline.data.dataset import FPS
from pipeline.synthesis.search import WINDOW, build_frame_index, pack_roll, search

SHIFTS = (0, 2, -3, 5, -5, 7, -7, 4, -4, 1, -1, 3, -2, 6, -6, 8, -8, 9, -9, 10, -10)


def base_material(store: str | None) -> tuple[np.ndarray, np.ndarray]:
    """(T, 88) bool roll and (P + 1,) piece starts of the material to tile."""
    if store:
        from pipeline.synthesis.store import open_store

        opened = open_store(store, verify=False)
        return np.asarray(opened.roll), np.asarray(opened.piece_start)
    from pipeline.synthetic.corpus import bach_chorales, exercise_scores

    rolls = []
    scores = exercise_scores(60.0, seed=1) + bach_chorales(120)
    # Pieces in a fixed random order, so that every size mixes exercises and chorales.
    for k in np.random.default_rng(0).permutation(len(scores)):
        notes = scores[k].notes.shifted(1.0 - float(scores[k].notes.onset_s.min()))
        rolls.append(piano_roll(notes, FPS, int((notes.end_s + 1.0) * FPS)))
    lengths = [len(r) for r in rolls]
    return np.vstack(rolls), np.concatenate([[0], np.cumsum(lengths)])


def tiled(roll: np.ndarray, starts: np.ndarray, hours: float) -> tuple[np.ndarray, np.ndarray]:
    """The material transposed and repeated (or cut) to ``hours`` of frames."""
    frames = round(hours * 3600 * FPS)
    parts, piece_starts, total, k = [], [0], 0, 0
    while total < frames:
        shift = SHIFTS[k % len(SHIFTS)]
        k += 1
        moved = np.zeros_like(roll)
        if shift >= 0:
            moved[:, shift:] = roll[:, : roll.shape[1] - shift]
        else:
            moved[:, :shift] = roll[:, -shift:]
        parts.append(moved)
        piece_starts += list(starts[1:] + total)
        total += len(roll)
    out = np.vstack(parts)[:frames]
    cut = np.array([s for s in piece_starts if s < frames] + [frames])
    return out, cut


def faiss_search(roll: np.ndarray, query: np.ndarray, window_ok: np.ndarray, threads: int):
    """Seconds, code bytes and distances of faiss's exact binary search over the usable windows."""
    import faiss

    faiss.omp_set_num_threads(threads)
    usable = np.flatnonzero(window_ok)
    index = faiss.IndexBinaryFlat(WINDOW * 88)
    for chunk in np.array_split(usable, max(1, len(usable) // 200_000)):
        index.add(_window_codes(roll, chunk))
    codes_q = _window_codes(query, np.arange(len(query) - WINDOW + 1))
    began = time.perf_counter()
    distance, _ = index.search(codes_q, 1)
    return time.perf_counter() - began, index.ntotal * index.code_size, distance[:, 0]


def _window_codes(roll: np.ndarray, first: np.ndarray) -> np.ndarray:
    windows = roll[first[:, None] + np.arange(WINDOW)]  # (n, 30, 88)
    return np.packbits(windows.reshape(len(first), -1), axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", help="motion store whose roll is tiled (default: scores)")
    parser.add_argument("--score", default="resources/midi/chords.mid", help="the query's MIDI")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--hours", default="0.5,2,10", help="dataset sizes, comma-separated")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="faiss's OpenMP threads")
    parser.add_argument("--no-faiss", action="store_true")
    args = parser.parse_args(argv)

    notes = read_midi(args.score).notes
    held = piano_roll(notes, FPS)
    first = int(np.flatnonzero(held.any(axis=1))[0])
    query = held[first : first + int(args.seconds * FPS)]
    roll, starts = base_material(args.store)
    print(
        f"query {args.score}: {len(query)} frames, {len(query) - WINDOW + 1} windows, "
        f"{query.sum(axis=1).mean():.2f} keys down per frame; material "
        f"{len(roll) / FPS / 3600:.2f} h, {len(starts) - 1} pieces"
    )
    for hours in (float(h) for h in args.hours.split(",")):
        data, piece_starts = tiled(roll, starts, hours)
        began = time.perf_counter()
        index = build_frame_index(pack_roll(data), piece_starts)
        build_s = time.perf_counter() - began
        times = []
        for _ in range(args.repeats):
            tracemalloc.start()
            began = time.perf_counter()
            found = search(index, query)
            times.append(time.perf_counter() - began)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        ours = min(times)
        print(
            f"{hours:g} h ({len(data)} frames, {len(index.vocab)} distinct frames): ours "
            f"{ours:.3f} s (runs {', '.join(f'{t:.2f}' for t in times)}), index built in "
            f"{build_s:.1f} s, index {index.nbytes / 2**20:.0f} MiB + search peak "
            f"{peak / 2**20:.0f} MiB, {found.candidates / len(found.match):.0f} window pairs "
            f"per window, {int(found.scanned.sum())} windows scanned"
        )
        if args.no_faiss:
            continue
        faiss_s, code_bytes, distance = faiss_search(data, query, index.window_ok, args.threads)
        same = bool(np.array_equal(distance.astype(np.int64), found.distance))
        print(
            f"{hours:g} h: faiss IndexBinaryFlat {faiss_s:.3f} s on {args.threads} threads "
            f"({code_bytes / 2**20:.0f} MiB of codes); ours is {faiss_s / ours:.1f}x faster; "
            f"same distances: {same}"
        )
        del data, index
    return 0


if __name__ == "__main__":
    sys.exit(main())
