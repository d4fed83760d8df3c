"""Window planning on hand-made time bases with known answers: pairing, strides, splits, motion and gaps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from stages.windows.plan import (
    PlanInputs,
    PlanRules,
    imu_grid_ns,
    imu_sample_range,
    nearest_index,
    plan_windows,
    step_in_scans,
)

MS = 1_000_000
S = 1_000_000_000


def _inputs(drop_scan: int | None = None, imu_gap_s: float | None = None) -> PlanInputs:
    scan_ids = np.arange(400, dtype=np.int64)
    scan_t = scan_ids * 100 * MS + 3 * MS
    if drop_scan is not None:
        keep = scan_ids != drop_scan
        scan_ids, scan_t = scan_ids[keep], scan_t[keep]
    rgb_frame = np.arange(4000, dtype=np.int64)
    rgb_t = rgb_frame * 10 * MS + 5 * MS
    event_t = rgb_t[nearest_index(rgb_t, scan_t)]
    imu_t = np.arange(0, 40 * S, 2_500_000, dtype=np.int64)
    if imu_gap_s is not None:
        imu_t = imu_t[(imu_t < imu_gap_s * S) | (imu_t > imu_gap_s * S + 50 * MS)]
    return PlanInputs(scan_ids, scan_t, rgb_frame, rgb_t, event_t, imu_t, (0, 40 * S), 0)


RULES = PlanRules(frames=8, step_scans=2, imu_window_ns=1600 * MS, imu_samples=640, imu_max_gap_ns=10 * MS,
                  max_pair_gap_ns=50 * MS, event_max_gap_ns=5 * MS,
                  stride_ns={"train": 400 * MS, "val": 1400 * MS, "test": 1400 * MS}, stride_tolerance_ns=50 * MS,
                  min_speed_mps=1.0, split_block_ns=3 * S, split_cycle=("train", "train", "val", "test"))


def _speed(t_ns: np.ndarray) -> np.ndarray:
    """Standing still for the first 2 s, then 5 m/s."""
    return np.where(t_ns < 2 * S, 0.0, 5.0)


def _block_split(t_ns: int) -> str:
    return RULES.split_cycle[(t_ns // RULES.split_block_ns) % len(RULES.split_cycle)]


def test_frames_are_every_second_scan_paired_with_the_nearest_rgb_frame() -> None:
    plan, _ = plan_windows(_inputs(), RULES, _speed)
    assert len(plan) > 10
    assert np.all(np.diff(plan.scans, axis=1) == 2)
    # scans at 3 ms past each 100 ms, frames at 5 ms past each 10 ms: the nearest frame is 2 ms after its scan
    np.testing.assert_array_equal(plan.slot_t_ns - plan.scan_t_ns, 2 * MS)
    np.testing.assert_array_equal(plan.rgb_frame, (plan.slot_t_ns - 5 * MS) // (10 * MS))


def test_no_window_or_its_imu_span_in_two_splits_and_strides_hold() -> None:
    plan, counts = plan_windows(_inputs(), RULES, _speed)
    for w in range(len(plan)):
        t0 = int(plan.imu_t0_ns[w])
        t_last = int(imu_grid_ns(t0, RULES.imu_samples, RULES.imu_window_ns)[-1])
        assert _block_split(t0) == _block_split(t_last) == plan.split[w]
        centre = (plan.slot_t_ns[w, 0] + plan.slot_t_ns[w, -1]) // 2
        assert abs(int(centre) - (t0 + RULES.imu_window_ns // 2)) <= 1
    assert counts["split_boundary"] > 0
    for split, stride in RULES.stride_ns.items():
        starts = plan.slot_t_ns[plan.split == split, 0]
        assert starts.size >= 2, split
        assert np.all(np.diff(starts) >= stride - RULES.stride_tolerance_ns), split
    held_out = plan.slot_t_ns[plan.split != "train"].ravel()
    assert np.unique(held_out).size == held_out.size  # val/test windows share no frame
    # greedy packing: the train windows of the first train run [0, 6 s) start every 0.4 s once moving
    first_run = plan.slot_t_ns[(plan.split == "train") & (plan.slot_t_ns[:, -1] < 6 * S), 0]
    np.testing.assert_array_equal(np.diff(first_run), 400 * MS)


def test_standing_still_windows_are_dropped_and_counted() -> None:
    plan, counts = plan_windows(_inputs(), RULES, _speed)
    assert counts["standing_still"] > 0
    assert np.all(plan.mean_speed_mps >= 1.0)
    moving_share = np.mean(_speed(plan.slot_t_ns) > 0, axis=1)
    assert np.all(moving_share >= 0.2)


def test_a_missing_scan_or_imu_gap_removes_exactly_the_windows_that_need_it() -> None:
    plan, counts = plan_windows(_inputs(drop_scan=40), RULES, _speed)
    assert counts["missing_scan"] > 0
    assert not np.any(plan.scans == 40)
    base, _ = plan_windows(_inputs(), RULES, _speed)
    assert np.any(base.scans == 40)

    gap_at = 10 * S
    plan, counts = plan_windows(_inputs(imu_gap_s=10.0), RULES, _speed)
    assert counts["imu_gap"] > 0
    for w in range(len(plan)):
        t0 = int(plan.imu_t0_ns[w])
        t_last = int(imu_grid_ns(t0, RULES.imu_samples, RULES.imu_window_ns)[-1])
        assert not (t0 - 10 * MS <= gap_at <= t_last + 60 * MS)


def test_no_event_readout_near_the_frames_rejects_the_window() -> None:
    inputs = _inputs()
    late = replace(inputs, event_t_ns=inputs.event_t_ns + 20 * MS)
    plan, counts = plan_windows(late, RULES, _speed)
    assert len(plan) == 0 and counts["no_event_frame"] > 0


def test_step_in_scans_rounds_the_spacing_over_the_scan_period() -> None:
    ids = np.arange(50, dtype=np.int64)
    assert step_in_scans(ids, ids * 100 * MS, 0.2) == 2
    assert step_in_scans(ids, ids * 50 * MS, 0.2) == 4
    assert step_in_scans(ids[::2], ids[::2] * 100 * MS, 0.2) == 2  # missing scans do not change the period


def test_no_raw_sample_in_two_splits_and_held_out_windows_disjoint() -> None:
    """Footprints (scans, frames, readouts, the IMU samples interpolation reads) per window: windows of two
    splits never share one, held-out windows of one split neither; training windows do (0.4 s stride)."""
    inputs = _inputs()
    plan, _ = plan_windows(inputs, RULES, _speed)
    spans = []
    for w in range(len(plan)):
        t0 = int(plan.imu_t0_ns[w])
        lo, hi = imu_sample_range(inputs.imu_t_ns, t0, int(imu_grid_ns(t0, RULES.imu_samples,
                                                                         RULES.imu_window_ns)[-1]))
        spans.append({"scan": (plan.scans[w, 0], plan.scans[w, -1]), "rgb": (plan.rgb_frame[w, 0],
                      plan.rgb_frame[w, -1]), "imu": (lo, hi)})
    train_overlaps = 0
    for a in range(len(plan)):
        for b in range(a + 1, len(plan)):
            overlap = any(spans[b][k][0] <= spans[a][k][1] for k in spans[a])
            if plan.split[a] == plan.split[b] == "train":
                train_overlaps += overlap
            else:
                assert not overlap, (a, plan.split[a], b, plan.split[b], spans[a], spans[b])
    assert train_overlaps > 0
    held = plan.slot_t_ns[plan.split == "val", 0]
    assert np.all(np.diff(held) >= RULES.imu_window_ns)  # the IMU span, not only the 1.4 s of frames
