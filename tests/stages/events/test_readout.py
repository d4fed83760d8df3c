"""Sample times (readout.py) and the chunked camera pass (camera_run.py) on synthetic events."""

from __future__ import annotations

import dataclasses

import numpy as np

from schemas.units import NS_PER_MS
from stages.events.camera_run import EventChunk, run_camera
from stages.events.params import EventsParams
from stages.events.readout import OUTPUT, PREVIEW, RateGrid, Samples, SampleTable, lidar_samples
from stages.events.rectify import PixelMap

W, H = 16, 12


def identity_map() -> PixelMap:
    return PixelMap(np.arange(W * H, dtype=np.int32), W, H, np.eye(3), np.eye(3), "none", 0)


class Sink:
    def __init__(self) -> None:
        self.out: list[tuple[int, int, np.ndarray, int, bool]] = []
        self.prev: list[tuple[int, int]] = []

    def output(self, index: int, t_ns: int, z: np.ndarray, events_since: int, in_span: bool) -> None:
        self.out.append((index, t_ns, z.copy(), events_since, in_span))

    def preview(self, index: int, t_ns: int, z: np.ndarray) -> None:
        self.prev.append((index, t_ns))


def chunks(t, x, y, p, size):
    for s in range(0, t.size, size):
        yield EventChunk(t[s:s + size], x[s:s + size], y[s:s + size], p[s:s + size])


def events(n: int = 4000, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 400 * NS_PER_MS, n)).astype(np.int64) + 5 * 10**9
    t[1000:1010] = t[1000]  # a run of equal times, split across chunks below
    return t, rng.integers(0, W, n).astype(np.uint16), rng.integers(0, H, n).astype(np.uint16), \
        rng.integers(0, 2, n).astype(np.uint8)


def test_lidar_pairing_rules() -> None:
    frame = np.arange(10)
    frame_t = frame * 10 * NS_PER_MS + 1_000  # 100 Hz, mid-exposure
    scans = np.array([0, 1, 2, 3, 4])
    ends = np.array([-1, 14 * NS_PER_MS, 16 * NS_PER_MS, 95 * NS_PER_MS, 400 * NS_PER_MS])
    table, counts = lidar_samples(scans, ends, ends != -1, frame, frame_t, max_gap_ns=20 * NS_PER_MS)
    # scan 1 -> frame 1 (10 ms), scan 2 -> frame 2 (20 ms), scan 3 -> frame 9; scan 0: no time; scan 4: too far
    assert table.rgb_frame.tolist() == [1, 2, 9] and table.lidar_scan.tolist() == [1, 2, 3]
    assert table.t_ns.tolist() == frame_t[[1, 2, 9]].tolist()
    assert counts == {"scans": 5, "scans_without_time": 1, "scans_without_rgb_frame": 1, "scans_sharing_a_frame": 0}
    ends = np.array([14, 15]) * NS_PER_MS
    _, counts = lidar_samples(np.array([0, 1]), ends, ends > 0, frame, frame_t, NS_PER_MS * 20)
    assert counts["scans_sharing_a_frame"] == 1


def test_rate_grid_and_merge_order() -> None:
    grid = RateGrid(3.0)
    grid.start(10)
    assert [grid.pop() for _ in range(3)] == [333_333_333, 666_666_667, 1_000_000_000]
    s = Samples(SampleTable.empty(), np.array([5, 400_000_000]), RateGrid(3.0))
    s.start(0)
    s.stop(700_000_000)
    got = []
    while s.peek() is not None:
        got.append(s.pop())
    assert got == [(0, OUTPUT, 0), (5, PREVIEW, 0), (333_333_333, OUTPUT, 1), (400_000_000, PREVIEW, 1),
                   (666_666_667, OUTPUT, 2)]


def test_readout_independent_of_chunking_and_includes_events_at_the_sample_time() -> None:
    t, x, y, p = events()
    sample_t = np.array([t[0] - 1, t[500], t[1000], t[1000] + 1, t[-1], t[-1] + 7 * NS_PER_MS])
    table = SampleTable(sample_t, np.full(6, -1), np.full(6, -1))
    params = EventsParams(denoise=False)
    results = []
    for size in (4000, 1005, 1, 333):
        sink = Sink()
        run = run_camera(chunks(t, x, y, p, size), identity_map(), (W, H), params,
                         Samples(table, np.zeros(0, np.int64)), sink)
        results.append(sink.out)
    for other in results[1:]:
        for a, b in zip(results[0], other, strict=True):
            assert a[:2] == b[:2] and a[3:] == b[3:]
            np.testing.assert_array_equal(a[2], b[2])
    out = results[0]
    # events_since sums to all events <= the last sample; frame 2 (at t[1000]) holds the whole equal-time run
    assert [o[3] for o in out] == [0, 501, 509, 0, 2990, 0]
    assert [o[4] for o in out] == [False, True, True, True, True, False]  # before / after the event span
    assert run.counts.samples_before_events == 1 and run.counts.samples_after_events == 1
    assert np.all(out[0][2] == 0)
    # the event at exactly t[500] is in frame 1: its pixel's channel 0 differs from a readout 1 ns before
    px = int(y[500]) * W + int(x[500])
    just_before = sum(0.0247 * (1 if p[i] else -1) * np.exp(-(t[500] - t[i]) / 8e6)
                      for i in range(500) if int(y[i]) * W + int(x[i]) == px)
    assert abs(out[1][2][0].ravel()[px] - (just_before + 0.0247 * (1 if p[500] else -1))) < 1e-12


def test_outside_events_and_denoise_counts() -> None:
    t, x, y, p = events()
    lut = np.arange(W * H, dtype=np.int32)
    lut[:W] = -1  # the first row leaves the image
    pmap = dataclasses.replace(identity_map(), lut=lut, unmapped_pixels=W)
    sink = Sink()
    run = run_camera(chunks(t, x, y, p, 999), pmap, (W, H), EventsParams(),
                     Samples(SampleTable.empty(), np.zeros(0, np.int64), RateGrid(10.0)), sink)
    c = run.counts
    assert c.outside_image_events == int(np.sum(y == 0))
    assert c.bank_events == c.events - c.outside_image_events - c.denoise_removed_events
    assert c.output_frames == len(sink.out) == 3 and all(o[4] for o in sink.out)  # 5.1, 5.2, 5.3 s: in span
