"""The background-activity filter's exact rule (stages/events/denoise.py), on hand-built events."""

from __future__ import annotations

import numpy as np
import pytest

from stages.events.denoise import BackgroundActivityFilter

W, H = 8, 6
MS = 1_000_000


def pix(x: int, y: int) -> int:
    return y * W + x


def run(events: list[tuple[int, int, int]], window_px: int = 3, chunk: int | None = None) -> list[bool]:
    """events: (t_ns, x, y) in stream order -> keep flags."""
    f = BackgroundActivityFilter(W, H, window_px, 1 * MS)
    t = np.array([e[0] for e in events], dtype=np.int64)
    p = np.array([pix(e[1], e[2]) if e[1] >= 0 else -1 for e in events], dtype=np.int32)
    step = chunk or len(events)
    return np.concatenate([f(t[s:s + step], p[s:s + step]) for s in range(0, len(events), step)]).tolist()


def test_a_neighbour_within_the_window_supports_an_event() -> None:
    assert run([(0, 3, 3), (MS, 4, 4)]) == [False, True]  # diagonal neighbour 1 ms earlier: inclusive
    assert run([(0, 3, 3), (MS + 1, 4, 4)]) == [False, False]  # 1 ns too late
    assert run([(0, 3, 3), (10, 5, 3)]) == [False, False]  # two pixels away: not a neighbour


def test_the_pixel_itself_does_not_count() -> None:
    assert run([(0, 3, 3), (10, 3, 3), (20, 3, 3)]) == [False, False, False]  # a hot pixel cannot support itself


def test_every_event_leaves_its_time_even_when_removed() -> None:
    # a and b are isolated when they fire, but b supports c; removed events still update the map
    assert run([(0, 1, 1), (100, 2, 1), (200, 3, 1)]) == [False, True, True]


def test_polarity_is_ignored_and_order_decides_ties() -> None:
    f = BackgroundActivityFilter(W, H)
    keep = f(np.array([5, 5]), np.array([pix(2, 2), pix(2, 3)], dtype=np.int32))
    assert keep.tolist() == [False, True]  # same timestamp: the earlier row supports the later one


def test_image_border_and_dropped_pixels() -> None:
    assert run([(0, 0, 0), (10, 1, 0), (20, W - 1, H - 1), (30, 0, H - 1)]) == [False, True, False, False]
    assert run([(0, -1, -1), (10, 0, 0)]) == [False, False]  # pixel -1 (outside): dropped, leaves no trace


def test_chunking_does_not_change_the_result() -> None:
    rng = np.random.default_rng(0)
    ev = [(int(t), int(x), int(y)) for t, x, y in zip(np.sort(rng.integers(0, 500 * MS, 3000)),
                                                      rng.integers(0, W, 3000), rng.integers(0, H, 3000))]
    whole = run(ev)
    assert 0.1 < np.mean(whole) < 0.99
    assert run(ev, chunk=7) == whole == run(ev, chunk=1)


def test_larger_window() -> None:
    assert run([(0, 1, 1), (10, 3, 3)], window_px=5) == [False, True]
    assert run([(0, 1, 1), (10, 3, 3)], window_px=3) == [False, False]
    with pytest.raises(ValueError, match="odd"):
        BackgroundActivityFilter(W, H, 4)
    assert BackgroundActivityFilter(640, 480).nbytes == 642 * 482 * 8  # one int64 per (padded) pixel
