"""Which frames are labelled (`stages.ground_truth.samples`): nearest-frame pairing, span and flow-target checks,
the nearest-index rule and the accumulation window's travel bound, on hand-made times."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipeline.errors import OctoError
from pipeline.shards import ShardWriter
from stages.ground_truth.samples import choose_samples, nearest_index, window_positions
from stages.ground_truth.stage import frame_times

MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # absolute main-clock ns: float arithmetic would lose the last digits


def test_nearest_index_picks_the_nearest_and_the_earlier_on_ties() -> None:
    """Nearest element of a sorted array (before the first, after the last, ties to the earlier, exact hits)."""
    t = T0 + np.array([0, 10, 20, 40], np.int64)
    q = T0 + np.array([-5, 0, 4, 5, 6, 30, 31, 29, 100], np.int64)
    assert nearest_index(t, q).tolist() == [0, 0, 0, 0, 1, 2, 3, 2, 3]
    assert nearest_index(t[:1], q[:3]).tolist() == [0, 0, 0]
    assert nearest_index(T0 + np.array([0, 10, 10, 20]), np.array([T0 + 10])).tolist() == [1]
    assert nearest_index(t, T0 + np.array([1], np.int64)).dtype == np.int64


def _frames(n: int, period_ms: float = 10.0, start_ms: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    frame = np.arange(n, dtype=np.int64)
    return frame, T0 + np.round((start_ms + frame * period_ms) * MS).astype(np.int64)


def test_lidar_rule_pairs_each_scan_with_its_nearest_frame_within_the_gap() -> None:
    """Scans 10 Hz, frames 100 Hz: each scan takes its nearest frame, sample times are the frames' own, the flow
    target is `gap` frame numbers on, lidar_pos is the scan nearest the frame; a frame whose target lies past the
    last frame is left out and counted."""
    frame, t = _frames(200)
    scan_t = T0 + np.array([52, 151, 253, 349, 1800]) * MS + 300_000  # 0.3 .. 3.3 ms off the nearest frame
    s, counts = choose_samples("lidar", frame, t, scan_t, (int(t[0]), int(t[-1])), 4 * MS, 20)
    assert s.frame.tolist() == [5, 15, 25, 35]  # 180's target 200 does not exist
    np.testing.assert_array_equal(s.t_ns, t[s.frame])
    assert s.flow_frame.tolist() == [25, 35, 45, 55]
    np.testing.assert_array_equal(s.flow_t_ns, t[s.flow_frame])
    assert s.lidar_pos.tolist() == [0, 1, 2, 3]
    assert counts == {"scans_without_frame": 0, "scans_sharing_a_frame": 0, "frames_without_flow_target": 1,
                      "frames_outside_trajectory": 0}


def test_lidar_rule_counts_scans_far_from_every_frame_and_shared_frames() -> None:
    """A scan in a frame drop (> max gap from every frame) gets no sample; two scans nearest the same frame give one
    sample; both are counted."""
    frame, t = _frames(100)
    keep = (frame < 40) | (frame > 60)  # frames 40..60 dropped
    frame, t = frame[keep], t[keep]
    scan_t = T0 + np.array([100, 102, 500, 800]) * MS  # 100 and 102 ms both nearest frame 10; 500 ms in the drop
    s, counts = choose_samples("lidar", frame, t, scan_t, (int(t[0]), int(t[-1])), 5 * MS, 5)
    assert s.frame.tolist() == [10, 80]
    assert counts == {"scans_without_frame": 1, "scans_sharing_a_frame": 1, "frames_without_flow_target": 0,
                      "frames_outside_trajectory": 0}
    assert s.lidar_pos.tolist() == [0, 3]


def test_lidar_rule_gap_bound_is_inclusive() -> None:
    """A scan exactly max_pair_gap_ns from its nearest frame is paired; 1 ns more is not."""
    frame, t = _frames(50)
    span = (int(t[0]), int(t[-1]))
    on_edge = np.array([t[10] + 3 * MS])
    assert choose_samples("lidar", frame, t, on_edge, span, 3 * MS, 1)[0].frame.tolist() == [10]
    s, counts = choose_samples("lidar", frame, t, on_edge, span, 3 * MS - 1, 1)
    assert len(s) == 0 and counts["scans_without_frame"] == 1


def test_frames_outside_the_trajectory_or_whose_flow_target_is_are_left_out_and_counted() -> None:
    """Span [100 ms, 500 ms]: a sample before it, one whose flow target (gap 10 frames = 100 ms on) falls after it,
    and one whose target frame was dropped are left out and counted; inside samples stay."""
    frame, t = _frames(80)
    frame, t = frame[frame != 35], t[frame != 35]  # frame 35 (the target of 25) was dropped
    span = (int(T0 + 100 * MS), int(T0 + 500 * MS))
    scan_t = T0 + np.array([50, 100, 250, 300, 400, 450]) * MS
    s, counts = choose_samples("lidar", frame, t, scan_t, span, 2 * MS, 10)
    # 5: before the span; 10 -> 20 in; 25 -> 35 dropped; 30 -> 40 in; 40 -> 50 (= 500 ms, the span end) in;
    # 45 -> 55 past the end
    assert s.frame.tolist() == [10, 30, 40]
    assert s.flow_frame.tolist() == [20, 40, 50]
    assert counts["frames_outside_trajectory"] == 2 and counts["frames_without_flow_target"] == 1
    assert (s.t_ns >= span[0]).all() and (s.flow_t_ns <= span[1]).all()


def test_flow_target_is_by_frame_number_not_by_position() -> None:
    """With a dropped frame before the target, `gap` frames on means frame number + gap, not the gap-th next row."""
    frame, t = _frames(40)
    keep = frame != 12
    s, _ = choose_samples("every_frame", frame[keep], t[keep], np.array([T0]), (int(t[0]), int(t[-1])), MS, 5)
    row = s.frame.tolist().index(10)
    assert s.flow_frame[row] == 15
    assert s.flow_t_ns[row] == t[15]


def test_every_frame_rule_takes_every_frame_in_time_order_whatever_the_input_order() -> None:
    """`every_frame` labels every frame with a target inside the span, sorted by time even when given shuffled;
    lidar_pos is the nearest scan to each frame."""
    frame, t = _frames(30)
    perm = np.random.default_rng(0).permutation(frame.size)
    scan_t = T0 + np.array([0, 100, 200, 300]) * MS
    s, counts = choose_samples("every_frame", frame[perm], t[perm], scan_t, (int(t[0]), int(t[-1])), MS, 3)
    assert s.frame.tolist() == list(range(27))
    assert np.all(np.diff(s.t_ns) > 0)
    assert s.flow_frame.tolist() == list(range(3, 30))
    assert s.lidar_pos.tolist() == [int(x) for x in nearest_index(scan_t, t[:27])]
    assert s.lidar_pos[4] == 0 and s.lidar_pos[6] == 1 and s.lidar_pos[26] == 3
    assert counts == {"frames_without_flow_target": 3, "frames_outside_trajectory": 0}


def test_window_positions_bounds_by_index_and_by_travel_and_keeps_the_center() -> None:
    """Positions within `window` of the center, clipped to the sequence, and within max_travel_m of the body at the
    sample time; the center is kept even when the body there is too far."""
    body = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])  # 1 m per scan along x
    assert window_positions(5, 3, 10, body, body[5], 100.0).tolist() == [2, 3, 4, 5, 6, 7, 8]
    assert window_positions(1, 3, 10, body, body[1], 100.0).tolist() == [0, 1, 2, 3, 4]
    assert window_positions(8, 3, 10, body, body[8], 100.0).tolist() == [5, 6, 7, 8, 9]
    assert window_positions(5, 3, 10, body, body[5] + [0.4, 0.0, 0.0], 1.5).tolist() == [4, 5, 6]
    assert window_positions(5, 3, 10, body, body[5] + [0.0, 0.0, 50.0], 1.5).tolist() == [5]
    assert window_positions(5, 0, 10, body, body[5], 100.0).tolist() == [5]


def test_no_frames_gives_no_samples_under_the_lidar_rule() -> None:
    """A camera without synced frames yields no samples (the stage then stops with its own clear error)."""
    none = np.zeros(0, np.int64)
    s, counts = choose_samples("lidar", none, none, T0 + np.array([0, 100]) * MS, (T0, T0 + 100 * MS), MS, 20)
    assert len(s) == 0 and counts["scans_without_frame"] == 2


def _synced(tmp_path: Path, tables: dict[str, dict[str, list[int]]]) -> Path:
    """A hand-written clock_sync output holding `tables` (stream -> int64 columns)."""
    with ShardWriter(tmp_path / "synced", "clock_sync", {}) as writer:
        for stream, cols in tables.items():
            table = pa.table({k: pa.array(v, pa.int64()) for k, v in cols.items()})
            writer.table(stream, table.schema).append(table)
    return tmp_path / "synced"


def test_frame_times_from_the_video_frames_else_the_camera_metadata(tmp_path: Path) -> None:
    """`<rgb>/frames` when the video was decoded; without it (a recording with no image topic) `<rgb>/meta`, one row
    per frame, numbered by row; neither is an OctoError naming the camera."""
    both = _synced(tmp_path / "a", {"cam0/frames": {"frame": [3, 4], "t_ns": [30, 40]},
                                   "cam0/meta": {"t_ns": [31, 41, 51]}})
    frame, t, source = frame_times(both, "cam0")
    assert frame.tolist() == [3, 4] and t.tolist() == [30, 40] and source == "cam0/frames"
    meta_only = _synced(tmp_path / "b", {"cam0/meta": {"t_ns": [31, 41, 51]}})
    frame, t, source = frame_times(meta_only, "cam0")
    assert frame.tolist() == [0, 1, 2] and t.tolist() == [31, 41, 51] and source == "cam0/meta"
    with pytest.raises(OctoError, match="cam1/frames"):
        frame_times(meta_only, "cam1")
