"""The exact eq.-4 search equals its brute-force twin, on random rolls of every kind."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.synthesis.search import (
    WINDOW,
    build_frame_index,
    pack_roll,
    search,
    search_brute_force,
    window_masses,
)


def _blocky_roll(rng: np.random.Generator, frames: int, keys, density: float, hold: int):
    """(frames, 88) bool: keys down in blocks of ``hold`` frames (notes held), on ``keys`` only."""
    roll = np.zeros((frames, 88), dtype=bool)
    blocks = -(-frames // hold)
    roll[:, keys] = np.repeat(rng.random((blocks, len(keys))) < density, hold, axis=0)[:frames]
    return roll


@st.composite
def rolls(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    frames = draw(st.integers(WINDOW, 300))
    query_frames = draw(st.integers(WINDOW, 100))
    keys = rng.choice(88, size=draw(st.integers(1, 8)), replace=False)
    density = draw(st.floats(0.0, 0.4))
    hold = draw(st.sampled_from([1, 3, 8]))
    dataset = _blocky_roll(rng, frames, keys, density, hold)
    query = _blocky_roll(rng, query_frames, keys, density, hold)
    if draw(st.booleans()):
        dataset[: draw(st.integers(1, 2 * WINDOW))] = False  # a silent lead-in, as pieces have
    cuts = draw(st.lists(st.integers(1, frames - 1), max_size=3, unique=True))
    starts = np.array([0, *sorted(cuts), frames])
    share = draw(st.sampled_from([1 / 64, 0.01, 1.0]))
    return dataset, query, starts, share


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rolls())
def test_the_search_equals_brute_force(case):
    dataset, query, starts, share = case
    index = build_frame_index(pack_roll(dataset), starts)
    if not index.window_ok.any():
        return
    found = search(index, query, max_seed_share=share)
    match, distance = search_brute_force(dataset, query, index.window_ok)
    np.testing.assert_array_equal(found.distance, distance)
    np.testing.assert_array_equal(found.match, match)


def test_ties_go_to_the_lowest_index_and_windows_never_cross_pieces():
    dataset = np.zeros((200, 88), dtype=bool)
    dataset[40:70, 10] = True  # one note, twice: the later copy must lose the tie
    dataset[140:170, 10] = True
    query = np.zeros((30, 88), dtype=bool)
    query[:, 10] = True
    starts = np.array([0, 55, 200])  # piece 0 ends inside the first copy
    found = search(build_frame_index(pack_roll(dataset), starts), query)
    assert found.match.tolist() == [140] and found.distance.tolist() == [0]
    found = search(build_frame_index(pack_roll(dataset), np.array([0, 200])), query)
    assert found.match.tolist() == [40]


def test_a_silent_window_matches_the_first_lightest_window():
    rng = np.random.default_rng(3)
    dataset = rng.random((300, 88)) < 0.05
    dataset[100:140] = False
    query = np.zeros((40, 88), dtype=bool)
    found = search(build_frame_index(pack_roll(dataset), np.array([0, 300])), query)
    assert set(found.match.tolist()) == {100} and set(found.distance.tolist()) == {0}


def test_packing_and_window_masses():
    roll = np.zeros((31, 88), dtype=bool)
    roll[0, [0, 63, 64, 87]] = True
    codes = pack_roll(roll)
    assert codes[0, 0] == (1 | (1 << 63)) and codes[0, 1] == (1 | (1 << 23))
    assert window_masses(codes).tolist() == [4, 0]


def test_a_dataset_without_a_whole_window_is_refused():
    roll = np.zeros((40, 88), dtype=bool)
    index = build_frame_index(pack_roll(roll), np.array([0, 20, 40]))
    with pytest.raises(ValueError, match="no piece of 30 frames"):
        search(index, np.zeros((30, 88), dtype=bool))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 120))
def test_the_retrieval_segments_cover_every_frame_once(seed, frames):
    from types import SimpleNamespace

    from pipeline.synthesis.retrieval import _segments
    from pipeline.synthesis.search import SearchResult

    rng = np.random.default_rng(seed)
    windows = max(frames, WINDOW) - WINDOW + 1
    result = SearchResult(
        match=rng.integers(0, 500, windows),
        distance=rng.integers(0, 5, windows),
        scanned=np.zeros(windows, dtype=bool),
        candidates=0,
    )
    store = SimpleNamespace(roll=rng.random((600, 88)) < 0.05)
    roll = rng.random((max(frames, WINDOW), 88)) < 0.05
    segments = _segments(store, result, roll, frames)
    assert segments[0][0] == 0 and segments[-1][1] == frames
    for (first, end, window), following in zip(segments, segments[1:] + [None], strict=True):
        assert first < end
        assert window <= first < window + WINDOW or window == windows - 1
        assert end <= window + WINDOW or window == windows - 1
        assert following is None or following[0] == end
