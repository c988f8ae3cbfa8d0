"""Exact nearest-window search over binary piano rolls: the argmin of the paper's eq. 4.

For every window of :data:`WINDOW` frames (stride 1) of a new score's binary 88-key roll, find
the dataset window at least squared L2 distance, exactly, ties going to the lowest window index.
On binary rolls the squared L2 distance is the Hamming distance, and a window's distance is the
sum of its frames' distances: ``d(i, j) = sum_t H(D[i + t], Q[j + t])`` with ``H`` the number of
keys in which two frames differ.

Brute force over T dataset windows and N query windows costs ``T * N * 30 * 88`` bit operations
(20 s against 10 h: 2.5e9 window pairs). This search touches few of them, using three facts:

1. **Pigeonhole on frames.** Give each query frame ``n`` a threshold ``r_n`` (``-1``: none). A
   window pair none of whose 30 frame pairs has ``H <= r`` has distance at least
   ``sum_t (r_{j+t} + 1)``. So once the thresholds of window ``j`` sum (plus one each) to more
   than an upper bound ``UB_j`` of its best distance, every window at distance ``<= UB_j``
   (the best and all its ties) shares a *seed*, a frame pair with ``H <= r``, with the query.
2. **Few distinct frames.** A roll holds few distinct key sets (chords). The seeds of a query
   frame are the occurrences of the dataset's distinct non-empty frames within ``r`` keys of
   it: one Hamming row over the vocabulary of distinct frames, then posting lists.
3. **Diagonals.** A seed ``(m, n)`` puts the window pairs ``(m - t, n - t)``, ``t < 30``, on the
   diagonal ``delta = m - n``; the seeds of one diagonal merge into runs of consecutive windows,
   whose distances come from one prefix sum of frame distances along the run.

Thresholds are chosen greedily: each window not yet covered raises the threshold of its frame
whose next level adds the fewest seeds. A frame's threshold stays below its own key count, so
that an empty dataset frame (``H`` = the query frame's key count) is never a seed: silence would
seed almost every window. A window whose best so far is the first usable dataset window needs
one level less (no window can win a tie against it). A frame pair's distance is one lookup in a
table of the distinct query frames against the distinct dataset frames.

The upper bounds come from the lightest dataset window, from a first round of seeds (each query
frame's nearest distinct frames, :data:`_UB_OCCURRENCES` occurrences each) and from each
window's best diagonal tried on the 30 windows either side. After the seeded round the bounds are
exact where covered; what the seeds could not cover within ``max_seed_share`` (a window whose
best match is hardly better than silence) is scanned over every dataset window with per-key
prefix sums of the roll, and an empty query window takes the lightest dataset window. Seeded runs
and scans are spread over two threads (numpy releases the GIL in their array work).

Everything is exact: the result equals :func:`search_brute_force` (tested on random rolls).
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

from pipeline.core.midi import N_KEYS

__all__ = [
    "WINDOW",
    "FrameIndex",
    "SearchResult",
    "build_frame_index",
    "pack_roll",
    "search",
    "search_brute_force",
    "window_masses",
]

WINDOW = 30
"""Frames per retrieval window (the paper's 30, half a second at 59.94 fps)."""

_WORDS = 2  # 88 keys packed in two 64-bit words: keys 0-63 and 64-87
_UB_OCCURRENCES = 16  # occurrences per nearest distinct frame in the upper-bound round
_STEPS = 1000  # levels raised before the seeds are evaluated: in effect, until covered
_RUN_CHUNK = 1_000_000  # frame pairs evaluated at once (bounds the temporary arrays)
_THREADS = min(2, os.cpu_count() or 1)  # the target machine has two cores
_UNUSABLE = 1 << 40  # the mass given to windows across pieces: above any distance, no overflow


# ----------------------------------------------------------------------------------------------
# Packing and the index


def pack_roll(roll: ArrayLike) -> NDArray[np.uint64]:
    """(F, 88) bool -> (F, 2) uint64: bit ``k`` of word ``k // 64`` set where key ``k`` is down."""
    roll = np.asarray(roll, dtype=bool)
    if roll.ndim != 2 or roll.shape[1] != N_KEYS:
        raise ValueError(f"a roll must be (F, {N_KEYS}), got {roll.shape}")
    padded = np.zeros((len(roll), 64 * _WORDS), dtype=bool)
    padded[:, :N_KEYS] = roll
    # packbits with little bit order puts key 8b + q in bit q of byte b: byte b of the little-
    # endian uint64 is bits 8b..8b+7, so the words read key k at bit k % 64.
    packed = np.packbits(padded, axis=1, bitorder="little")
    return packed.view("<u8").astype(np.uint64, copy=False).reshape(len(roll), _WORDS)


def _popcount(codes: NDArray[np.uint64]) -> NDArray[np.uint8]:
    """(..., 2) uint64 -> (...) keys down."""
    counts = np.bitwise_count(codes)
    return (counts[..., 0] + counts[..., 1]).astype(np.uint8)


def _hamming(a: NDArray[np.uint64], b: NDArray[np.uint64]) -> NDArray[np.uint8]:
    """Keys in which packed frames differ, (..., 2) with (..., 2) broadcast -> (...)."""
    return _popcount(np.bitwise_xor(a, b))


@dataclass(frozen=True, eq=False)
class FrameIndex:
    """A dataset roll prepared for :func:`search` (arrays may be memory-mapped).

    Attributes
    ----------
    codes
        (T, 2) uint64: each frame's keys (:func:`pack_roll`).
    window_ok
        (T - 29,) bool: windows that lie inside one piece (the others are never returned).
    vocab
        (U, 2) uint64: the distinct non-empty frames, ordered by key count, then code.
    mass_start
        (90,) int64: ``vocab[mass_start[p]:mass_start[p + 1]]`` hold ``p`` keys.
    frame_ids
        (T,) int32: each frame's row of ``vocab``; ``U`` for an empty frame.
    postings
        (M,) int64: the non-empty frames grouped by their distinct frame, each group in frame
        order; ``M`` is the number of non-empty frames.
    posting_start
        (U + 1,) int64: distinct frame ``v`` occurs at ``postings[posting_start[v]:
        posting_start[v + 1]]``.
    """

    codes: NDArray[np.uint64]
    window_ok: NDArray[np.bool_]
    vocab: NDArray[np.uint64]
    mass_start: NDArray[np.int64]
    frame_ids: NDArray[np.int32]
    postings: NDArray[np.int64]
    posting_start: NDArray[np.int64]

    @property
    def frames(self) -> int:
        return len(self.codes)

    @property
    def windows(self) -> int:
        return len(self.window_ok)

    @property
    def nbytes(self) -> int:
        """Bytes of all arrays."""
        return sum(
            int(a.nbytes)
            for a in (
                self.codes,
                self.window_ok,
                self.vocab,
                self.mass_start,
                self.frame_ids,
                self.postings,
                self.posting_start,
            )
        )


def build_frame_index(codes: ArrayLike, piece_starts: ArrayLike) -> FrameIndex:
    """Index a dataset's packed roll.

    Parameters
    ----------
    codes
        (T, 2) uint64, the pieces' rolls packed and concatenated (:func:`pack_roll`).
    piece_starts
        (P + 1,) int: piece ``p`` holds frames ``[piece_starts[p], piece_starts[p + 1])``;
        the last entry is T. Windows crossing from one piece into the next are marked unusable.

    Returns
    -------
    FrameIndex
    """
    codes = np.ascontiguousarray(codes, dtype=np.uint64)
    starts = np.asarray(piece_starts, dtype=np.int64)
    total = len(codes)
    if codes.ndim != 2 or codes.shape[1] != _WORDS:
        raise ValueError(f"codes must be (T, {_WORDS}) uint64, got {codes.shape}")
    if starts.ndim != 1 or len(starts) < 2 or starts[0] != 0 or starts[-1] != total:
        raise ValueError("piece_starts must run from 0 to the number of frames")
    window_ok = _windows_inside_pieces(starts, total)
    mass = _popcount(codes)
    frames = np.flatnonzero(mass > 0)
    distinct, inverse = np.unique(codes[frames], axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    distinct_mass = _popcount(distinct)
    order = np.lexsort((distinct[:, 1], distinct[:, 0], distinct_mass))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vocab = distinct[order]
    ids = rank[inverse]
    by_id = np.argsort(ids, kind="stable")
    counts = np.bincount(ids, minlength=len(vocab))
    frame_ids = np.full(total, len(vocab), dtype=np.int32)
    frame_ids[frames] = ids
    return FrameIndex(
        codes=codes,
        window_ok=window_ok,
        vocab=vocab,
        mass_start=np.searchsorted(distinct_mass[order], np.arange(N_KEYS + 2)).astype(np.int64),
        frame_ids=frame_ids,
        postings=frames[by_id].astype(np.int64),
        posting_start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
    )


def _windows_inside_pieces(starts: NDArray[np.int64], total: int) -> NDArray[np.bool_]:
    ok = np.zeros(max(total - WINDOW + 1, 0), dtype=bool)
    for begin, end in itertools.pairwise(starts):
        if end - begin >= WINDOW:
            ok[begin : end - WINDOW + 1] = True
    return ok


def window_masses(codes: NDArray[np.uint64]) -> NDArray[np.int64]:
    """(F - 29,) keys down summed over each window of packed frames (cumulative sums)."""
    prefix = np.concatenate([[0], np.cumsum(_popcount(codes), dtype=np.int64)])
    return prefix[WINDOW:] - prefix[:-WINDOW]


# ----------------------------------------------------------------------------------------------
# Search


@dataclass(frozen=True)
class SearchResult:
    """The best dataset window for each query window.

    Attributes
    ----------
    match
        (N - 29,) int64: index of the best dataset window (its first frame), lowest on ties.
    distance
        (N - 29,) int64: its squared L2 (Hamming) distance, in frame-keys.
    scanned
        (N - 29,) bool: windows settled by a direct scan over all dataset windows.
    candidates
        Window pairs whose distance was computed in the seeded rounds.
    """

    match: NDArray[np.int64]
    distance: NDArray[np.int64]
    scanned: NDArray[np.bool_]
    candidates: int


def search(index: FrameIndex, query: ArrayLike, *, max_seed_share: float = 1 / 64) -> SearchResult:
    """The exact eq.-4 match of every query window (see the module docstring).

    Parameters
    ----------
    index
        The dataset (:func:`build_frame_index`); it must have a usable window.
    query
        (N, 88) bool, the new score's binary roll, N >= 30.
    max_seed_share
        A query frame's threshold is not raised to a level whose seeds exceed this share of the
        dataset's frames; windows left uncovered are scanned directly.

    Returns
    -------
    SearchResult
    """
    query = np.asarray(query, dtype=bool)
    if query.ndim != 2 or query.shape[1] != N_KEYS or len(query) < WINDOW:
        raise ValueError(f"the query must be (N >= {WINDOW}, {N_KEYS}), got {query.shape}")
    if not index.window_ok.any():
        raise ValueError(f"the dataset has no piece of {WINDOW} frames or more")
    state = _Query.make(index, pack_roll(query))
    state.upper_bounds()
    max_seeds = max(1, int(max_seed_share * index.frames))
    while state.choose_thresholds(max_seeds):
        state.seeded_round()
    state.scan_rest()
    return SearchResult(
        match=state.best_i,
        distance=state.best_d,
        scanned=state.scan,
        candidates=state.candidates,
    )


_HUGE = np.iinfo(np.int64).max // 4


@dataclass
class _Query:
    """The working state of one :func:`search`.

    ``table[v, u]`` is the Hamming distance between distinct query frame ``v`` and distinct
    dataset frame ``u`` (the last row and column: the empty frame), so that a frame pair's
    distance is one lookup.
    """

    index: FrameIndex
    codes: NDArray[np.uint64]  # (N, 2) query frames
    masses: NDArray[np.int64]  # (T - 29,) dataset window masses, _UNUSABLE across pieces
    frame_mass: NDArray[np.int64]  # (N,) keys down per query frame
    which: NDArray[np.int64]  # (N,) distinct query frame of each frame; V for the empty one
    table: NDArray[np.uint8]  # (V + 1, U + 1)
    cost: NDArray[np.int64]  # (V, 89) seeds at H <= level (cumulative), _HUGE above the cap
    best_d: NDArray[np.int64]  # (W,)
    best_i: NDArray[np.int64]  # (W,)
    scan: NDArray[np.bool_]  # (W,) windows left to the direct scan
    threshold: NDArray[np.int64]  # (N,) seed level per query frame, -1: none
    seeded: NDArray[np.int64]  # (N,) level up to which seeds were evaluated
    first_ok: int  # the first usable dataset window
    candidates: int = 0

    @classmethod
    def make(cls, index: FrameIndex, codes: NDArray[np.uint64]) -> _Query:
        masses = np.where(index.window_ok, window_masses(index.codes), _UNUSABLE)
        frame_mass = _popcount(codes).astype(np.int64)
        nonempty = np.flatnonzero(frame_mass > 0)
        distinct, inverse = np.unique(codes[nonempty], axis=0, return_inverse=True)
        which = np.full(len(codes), len(distinct), dtype=np.int64)
        which[nonempty] = inverse.reshape(-1)
        table, cost = _distance_table(index, distinct)
        windows = len(codes) - WINDOW + 1
        light = int(np.argmin(masses))  # the lightest usable window, lowest index
        state = cls(
            index=index,
            codes=codes,
            masses=masses,
            frame_mass=frame_mass,
            which=which,
            table=table,
            cost=cost,
            best_d=np.zeros(windows, dtype=np.int64),
            best_i=np.full(windows, light, dtype=np.int64),
            scan=np.zeros(windows, dtype=bool),
            threshold=np.full(len(codes), -1, dtype=np.int64),
            seeded=np.full(len(codes), -1, dtype=np.int64),
            first_ok=int(np.argmax(index.window_ok)),
        )
        state.best_d = state._window_distances(state.best_i, np.arange(windows))
        return state

    # -- rounds --------------------------------------------------------------------------------

    def upper_bounds(self) -> None:
        """First bounds: each frame's nearest distinct frames (a few occurrences each), then
        the diagonals of the best so far carried to the neighbouring windows."""
        seeds_m, seeds_n = [], []
        rows = self.table[:-1, :-1]
        for v in range(len(rows) if rows.shape[1] else 0):
            nearest = np.flatnonzero(rows[v] == rows[v].min())[:_UB_OCCURRENCES]
            frames = _occurrences(self.index, nearest, limit=_UB_OCCURRENCES)
            positions = np.flatnonzero(self.which == v)
            seeds_m.append(np.repeat(frames, len(positions)))
            seeds_n.append(np.tile(positions, len(frames)))
        if seeds_m:
            self._evaluate(np.concatenate(seeds_m), np.concatenate(seeds_n))
        for _ in range(2):
            self._spread()

    def _spread(self) -> None:
        """Try each window's best diagonal on the windows up to 30 either side of it."""
        windows = np.arange(len(self.best_d))
        self._evaluate(self.best_i + WINDOW, windows + WINDOW, reach=2 * WINDOW)

    def choose_thresholds(self, max_seeds: int, steps: int = _STEPS) -> bool:
        """Raise frame thresholds greedily, at most ``steps`` levels, for the windows whose
        bound they do not cover yet; whether any rose. Iterative deepening: the seeds of a few
        levels lower the bounds, and so what the next levels must cover. Windows that cannot be
        covered within ``max_seeds`` seeds per level are marked for the scan once nothing rises.
        """
        cost = np.where(self.cost > max_seeds, _HUGE, self.cost)
        empty = window_masses(self.codes) == 0
        raised = False
        for _ in range(steps):
            active = np.flatnonzero(self._uncovered() & ~empty)
            if not len(active):
                break
            view = sliding_window_view(self._next_cost(cost), WINDOW)[active]
            offset = view.argmin(axis=1)
            movable = view[np.arange(len(active)), offset] < _HUGE
            if not movable.any():
                break
            self.threshold[np.unique(active[movable] + offset[movable])] += 1
            raised = True
        if not raised:
            self.scan = self._uncovered() | empty
        return raised

    def _uncovered(self) -> NDArray[np.bool_]:
        """(W,) windows whose thresholds do not yet guarantee their best is seeded."""
        # A window at the bound ties with the current best; none can win the tie when that best
        # is the first usable window (often a silent lead-in), so less is needed there.
        need = self.best_d + (self.best_i != self.first_ok)
        return sliding_window_view(self.threshold + 1, WINDOW).sum(axis=1) < need

    def _next_cost(self, cost: NDArray[np.int64]) -> NDArray[np.int64]:
        """(N,) seeds added by raising each query frame's threshold one level."""
        step = np.full(len(self.codes), _HUGE, dtype=np.int64)
        nonempty = np.flatnonzero(self.frame_mass > 0)
        level = self.threshold[nonempty] + 1
        v = self.which[nonempty]
        allowed = level < self.frame_mass[nonempty]  # below the frame's own key count
        level = np.minimum(level, N_KEYS)
        now = cost[v, level]
        before = np.where(level > 0, cost[v, np.maximum(level - 1, 0)], 0)
        step[nonempty] = np.where(allowed & (now < _HUGE), now - before, _HUGE)
        return step

    def seeded_round(self) -> None:
        """Evaluate the window pairs through the seeds of the levels raised since last time."""
        seeds_m, seeds_n = [], []
        rows = self.table[:-1, :-1]
        for n in np.flatnonzero(self.threshold > self.seeded):
            row = rows[self.which[n]]
            near = np.flatnonzero((row <= self.threshold[n]) & (row > self.seeded[n]))
            frames = _occurrences(self.index, near)
            seeds_m.append(frames)
            seeds_n.append(np.full(len(frames), n, dtype=np.int64))
        self.seeded = self.threshold.copy()
        if seeds_m:
            self._evaluate(np.concatenate(seeds_m), np.concatenate(seeds_n))

    def scan_rest(self) -> None:
        """Settle the windows the seeds could not cover by a scan over every dataset window."""
        todo = np.flatnonzero(self.scan)
        if not len(todo):
            return
        q_masses = window_masses(self.codes)
        empty = q_masses[todo] == 0
        lightest = int(np.argmin(self.masses))
        self.best_i[todo[empty]] = lightest
        self.best_d[todo[empty]] = self.masses[lightest]
        todo = todo[~empty]
        runs = {int(j): list(_key_runs(self.codes[j : j + WINDOW])) for j in todo}
        keys = sorted({key for window in runs.values() for key, _, _ in window})
        columns = self._map(lambda key: _key_prefix(self.index.codes, key), keys)
        prefixes = dict(zip(keys, columns, strict=True))
        masses = np.minimum(self.masses, np.iinfo(np.int32).max // 2).astype(np.int32)

        def scan(j: int) -> tuple[int, int]:
            d = masses + np.int32(q_masses[j])
            for key, begin, end in runs[j]:
                prefix = prefixes[key]
                d -= 2 * (prefix[end : end + len(d)] - prefix[begin : begin + len(d)])
            i = int(np.argmin(d))
            return i, int(d[i])

        for j, (i, d) in zip(todo, self._map(scan, [int(j) for j in todo]), strict=True):
            self.best_i[j], self.best_d[j] = i, d

    def _map(self, function, items):
        """``map`` on :data:`_THREADS` threads (numpy releases the GIL in the array work)."""
        if len(items) < 2 or _THREADS < 2:
            return list(map(function, items))
        with ThreadPoolExecutor(_THREADS) as pool:
            return list(pool.map(function, items))

    # -- evaluation ----------------------------------------------------------------------------

    def _evaluate(self, seeds_m, seeds_n, reach: int = WINDOW - 1) -> None:
        """Distances of the window pairs ``(m - t, n - t)``, ``t <= reach``, of each seed; keep
        improvements (ties: the lower dataset window)."""
        windows = len(self.best_d)
        if not len(seeds_m):
            return
        # Sort the seeds by diagonal, then score frame, as one key (a sort, not an argsort).
        low, stride = int((seeds_m - seeds_n).min()), int(seeds_n.max()) + 1
        key = np.sort((seeds_m - seeds_n - low) * stride + seeds_n)
        delta, n = key // stride + low, key % stride
        lo = np.maximum(0, np.maximum(n - reach, -delta))
        hi = np.minimum(np.minimum(n, windows - 1), self.index.windows - 1 - delta)
        keep = lo <= hi
        if not keep.any():
            return
        chunks = list(_chunks(_merge_runs(delta[keep], lo[keep], hi[keep], windows)))
        for j, i, d, count in self._map(self._survivors, chunks):
            self.candidates += count
            self._keep(j, i, d)

    def _survivors(self, chunk) -> tuple[NDArray, NDArray, NDArray, int]:
        """Window pairs of runs no worse than the current bounds: ``(j, i, d)`` and how many
        pairs were computed. The bounds only fall, so a bound read while another chunk lowers it
        keeps at most a few pairs too many, which :meth:`_keep` drops."""
        delta, lo, hi = chunk
        j, d = self._run_distances(delta, lo, hi)
        ok = d <= self.best_d[j]
        i = j[ok] + np.repeat(delta, hi - lo + 1)[ok]
        usable = self.index.window_ok[i]
        return j[ok][usable], i[usable], d[ok][usable], len(j)

    def _keep(self, j, i, d) -> None:
        """Take the best pair per query window where it beats (or ties lower than) the best."""
        if not len(j):
            return
        order = np.lexsort((i, d, j))
        j, i, d = j[order], i[order], d[order]
        first = np.concatenate([[True], j[1:] != j[:-1]])
        j, i, d = j[first], i[first], d[first]
        better = (d < self.best_d[j]) | ((d == self.best_d[j]) & (i < self.best_i[j]))
        self.best_d[j[better]] = d[better]
        self.best_i[j[better]] = i[better]

    def _run_distances(self, delta, lo, hi) -> tuple[NDArray, NDArray]:
        """Window distances of runs: query windows ``lo..hi`` against dataset windows
        ``+ delta``; ``(j, d)``, both (sum of run lengths,), runs one after the other."""
        frames = (hi - lo + WINDOW).astype(np.int32)
        n = _ranges(lo.astype(np.int32), frames)
        m = n + np.repeat(delta.astype(np.int32), frames)
        columns = self.table.shape[1]
        wide = self.table.size >= np.iinfo(np.int32).max
        flat = self.which[n].astype(np.int64 if wide else np.int32) * columns
        flat += self.index.frame_ids[m]
        prefix = np.zeros(len(flat) + 1, dtype=np.int32)
        np.cumsum(self.table.reshape(-1)[flat], out=prefix[1:])
        first = np.cumsum(frames) - frames  # each run's offset in the flat frame pairs
        counts = (hi - lo + 1).astype(np.int32)
        w = _ranges(first, counts)
        return _ranges(lo.astype(np.int32), counts), (prefix[w + WINDOW] - prefix[w])

    def _window_distances(self, i: NDArray[np.int64], j: NDArray[np.int64]) -> NDArray[np.int64]:
        """(k,) distances of window pairs ``(i, j)``."""
        t = np.arange(WINDOW)
        flat = self.which[j[:, None] + t] * self.table.shape[1]
        flat = flat + self.index.frame_ids[i[:, None] + t]
        return self.table.reshape(-1)[flat].sum(axis=1, dtype=np.int64)


def _distance_table(
    index: FrameIndex, distinct: NDArray[np.uint64]
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """The Hamming table of the distinct query frames (and the empty one) against the
    vocabulary (and the empty frame), and each distinct query frame's cumulative seed counts per
    level up to its cap (its key count minus one)."""
    vocab = len(index.vocab)
    table = np.empty((len(distinct) + 1, vocab + 1), dtype=np.uint8)
    table[:-1, :-1] = _hamming(index.vocab[None, :, :], distinct[:, None, :])
    table[:-1, -1] = _popcount(distinct)
    table[-1, :-1] = _popcount(index.vocab)
    table[-1, -1] = 0
    counts = np.diff(index.posting_start)
    cost = np.full((len(distinct), N_KEYS + 1), _HUGE, dtype=np.int64)
    for v in range(len(distinct)):
        cap = int(table[v, -1])
        histogram = np.bincount(table[v, :-1], weights=counts, minlength=N_KEYS + 1)
        cost[v, :cap] = np.cumsum(histogram[:cap]).astype(np.int64)
    return table, cost


def _occurrences(index: FrameIndex, vocab_ids: NDArray[np.int64], limit: int | None = None):
    """(k,) int64 frames where the given distinct frames occur (the first ``limit`` of each)."""
    starts = index.posting_start[vocab_ids]
    lengths = index.posting_start[vocab_ids + 1] - starts
    if limit is not None:
        lengths = np.minimum(lengths, limit)
    return index.postings[_ranges(starts, lengths)]


def _ranges(starts: NDArray, lengths: NDArray) -> NDArray:
    """Concatenated ``arange(s, s + l)`` for each start and length (in the starts' type)."""
    starts = np.asarray(starts)
    total = int(lengths.sum(dtype=np.int64))
    offsets = (np.cumsum(lengths, dtype=np.int64) - lengths).astype(starts.dtype)
    return np.arange(total, dtype=starts.dtype) + np.repeat(starts - offsets, lengths)


def _merge_runs(delta, lo, hi, windows: int):
    """Union of the intervals ``[lo, hi]`` of query windows per diagonal: (delta, lo, hi) runs.

    The intervals come sorted by diagonal, then by ``lo``."""
    stride = windows + 2  # keeps diagonals apart on one line
    base = (delta - delta.min()) * stride
    a, b = base + lo, base + hi
    reach = np.maximum.accumulate(b)
    new = np.concatenate([[True], a[1:] > reach[:-1] + 1])
    starts = np.flatnonzero(new)
    ends = np.concatenate([starts[1:], [len(a)]]) - 1
    run_delta = delta[starts]
    run_base = (run_delta - delta.min()) * stride
    return run_delta, a[starts] - run_base, reach[ends] - run_base


def _chunks(runs):
    """Split runs into groups of at most :data:`_RUN_CHUNK` frame pairs."""
    delta, lo, hi = runs
    size = np.cumsum(hi - lo + WINDOW)
    group = size // _RUN_CHUNK
    edges = np.flatnonzero(np.diff(group)) + 1
    for part in np.split(np.arange(len(delta)), edges):
        if len(part):
            yield delta[part], lo[part], hi[part]


def _key_runs(codes: NDArray[np.uint64]):
    """``(key, begin, end)`` for each run of frames ``[begin, end)`` a key is down in codes."""
    roll = _unpack(codes)
    padded = np.zeros((len(roll) + 2, N_KEYS), dtype=np.int8)
    padded[1:-1] = roll
    edges = np.diff(padded, axis=0)
    for key in np.flatnonzero(roll.any(axis=0)):
        begins = np.flatnonzero(edges[:, key] == 1)
        ends = np.flatnonzero(edges[:, key] == -1)
        for begin, end in zip(begins, ends, strict=True):
            yield int(key), int(begin), int(end)


def _unpack(codes: NDArray[np.uint64]) -> NDArray[np.bool_]:
    """(F, 2) uint64 -> (F, 88) bool."""
    as_bytes = np.ascontiguousarray(codes, dtype="<u8").view(np.uint8).reshape(len(codes), -1)
    return np.unpackbits(as_bytes, axis=1, bitorder="little")[:, :N_KEYS].astype(bool)


def _key_prefix(codes: NDArray[np.uint64], key: int) -> NDArray[np.int32]:
    """(T + 1,) frames key ``key`` is down before each frame."""
    down = ((codes[:, key // 64] >> np.uint64(key % 64)) & np.uint64(1)).astype(np.int32)
    prefix = np.zeros(len(codes) + 1, dtype=np.int32)
    np.cumsum(down, out=prefix[1:])
    return prefix


def search_brute_force(
    dataset: ArrayLike, query: ArrayLike, window_ok: ArrayLike | None = None
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The twin of :func:`search` that computes every window pair (for tests and small data).

    Parameters
    ----------
    dataset
        (T, 88) bool.
    query
        (N, 88) bool.
    window_ok
        (T - 29,) bool, usable dataset windows; all by default.

    Returns
    -------
    match, distance
        (N - 29,) int64 each: argmin of the squared L2 distance, lowest index on ties.
    """
    dataset = np.asarray(dataset, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    d_win = sliding_window_view(dataset, WINDOW, axis=0).reshape(len(dataset) - WINDOW + 1, -1)
    q_win = sliding_window_view(query, WINDOW, axis=0).reshape(len(query) - WINDOW + 1, -1)
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, exact in float64 for these small integers.
    product = q_win @ d_win.T
    distance = (q_win.sum(axis=1)[:, None] + d_win.sum(axis=1)[None, :] - 2 * product).round()
    distance = distance.astype(np.int64)
    if window_ok is not None:
        distance[:, ~np.asarray(window_ok, dtype=bool)] = np.iinfo(np.int64).max
    match = distance.argmin(axis=1)
    return match.astype(np.int64), distance[np.arange(len(q_win)), match]
