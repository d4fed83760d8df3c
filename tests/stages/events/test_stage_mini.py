"""The events stage end to end on the simulated mini recording (decoded and synced by the fixtures).

Checks the output against truth and against itself: denoise rates on the simulator's `is_noise` labels, one frame
per paired LiDAR scan at the left RGB frame's mid-exposure time, frames through the read API equal to a direct
recomputation from the events, the QA files, and the bad-input policy (no events, missing calibration).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import av
import numpy as np
import pytest
import yaml

from pipeline.errors import ConfigError
from pipeline.shards import open_shards
from schemas.units import NS_PER_MS
from stages.clock_sync.api import iter_events_on_main, lidar_scan_index, read_synced_table
from stages.events.api import EventFrames, cameras
from stages.events.filter_bank import FilterBank, tone_map
from stages.events.params import EventsParams
from stages.events.stage import run

CAM = "event_camera_0"


def test_manifest_accuracy_and_counts(events_mini: Path) -> None:
    m = open_shards(events_mini, stage="events").manifest
    acc = m["qa"]["accuracy"]
    # BAF 3x3 / 1 ms on the mini stream (measured 0.968 / 0.687): a filter that keeps everything, removes
    # everything, includes the pixel itself (signal 0.79) or ignores the window would leave these bounds
    assert 0.95 < acc[f"{CAM}.noise_removed_rate"] < 0.99
    assert 0.60 < acc[f"{CAM}.signal_kept_rate"] < 0.75
    counts = m["streams"][f"{CAM}/frames"]["counts"]
    assert counts["truth_unmatched_events"] == 0 and counts["out_of_order_events"] == 0
    assert counts["events"] == counts["truth_noise_events"] + counts["truth_signal_events"] + \
        counts["outside_image_events"]
    assert counts["bank_events"] == counts["events"] - counts["outside_image_events"] - counts["denoise_removed_events"]
    assert 0 < counts["outside_image_events"] < 0.1 * counts["events"]  # barrel distortion: the rim leaves
    assert counts["samples_before_events"] == counts["samples_after_events"] == 0
    for label, rel in m["qa"]["figures"].items():
        assert (events_mini / rel).is_file(), label
    assert set(m["qa"]["figures"].values()) == {f"qa/{CAM}.png", f"qa/{CAM}_preview.mp4"}


def test_samples_are_rgb_mid_exposure_times_of_lidar_scans(events_mini: Path, events_inputs: dict) -> None:
    bank = EventFrames(events_mini, CAM)
    frames = read_synced_table(events_inputs["synced"], "cam0/frames", ["frame", "t_ns"]).to_pydict()
    t_of = dict(zip(frames["frame"], frames["t_ns"]))
    index = lidar_scan_index(events_inputs["synced"], "lidar").to_pydict()
    end_of = dict(zip(index["scan"], index["last_t_ns"]))
    mapped = dict(zip(index["scan"], index["n_mapped_columns"]))  # pre-lock scans have negative times: not the sign
    ft = np.array(frames["t_ns"])
    paired = {int(ft[np.argmin(np.abs(ft - t))]) for scan, t in end_of.items()
              if mapped[scan] > 0 and np.min(np.abs(ft - t)) <= EventsParams().max_pair_gap_ns}
    assert len(bank) == len(paired) > 100 and set(bank.t_ns.tolist()) == paired
    assert np.all(np.diff(bank.t_ns) > 0)
    for i in range(len(bank)):
        row = bank.row(i)
        assert row["t_ns"] == t_of[row["rgb_frame"]]
        gaps = np.abs(np.array(frames["t_ns"]) - end_of[row["lidar_scan"]])
        assert abs(row["t_ns"] - end_of[row["lidar_scan"]]) == gaps.min()  # the nearest frame
    counts = open_shards(events_mini).manifest["streams"][f"{CAM}/frames"]["counts"]
    # every bank event up to the last sample is in exactly one frame's `events`; the drive ends at ~12 s, so
    # only a handful come after the last sample
    assert 0.99 * counts["bank_events"] < int(bank.table["events"].sum()) <= counts["bank_events"]
    assert np.all(bank.table["in_span"])


def test_frames_equal_a_direct_recomputation(events_mini: Path, events_inputs: dict) -> None:
    """Frames read through the API == the bank recomputed here, in one piece, from the events on the main clock
    through the stage's table and filter (a different chunking from the stage's)."""
    from stages.events.denoise import BackgroundActivityFilter

    bank = EventFrames(events_mini, CAM)
    p = EventsParams()
    baf = BackgroundActivityFilter(320, 240)
    kept: dict[str, list[np.ndarray]] = {"t": [], "pix": [], "p": []}
    for batch in iter_events_on_main(events_inputs["decoded"], events_inputs["synced"], CAM, batch_rows=300_000):
        t = batch.column("t_ns").to_numpy()
        rect = bank.lut[batch.column("y").to_numpy().astype(np.int64) * 320 + batch.column("x").to_numpy()]
        keep = baf(t, rect) & (rect >= 0)
        kept["t"].append(t[keep])
        kept["pix"].append(rect[keep])
        kept["p"].append(batch.column("p").to_numpy()[keep])
    t, pix, pol = (np.concatenate(v) for v in kept.values())
    fb = FilterBank(bank.lut.size, np.asarray(p.tau_ms) * NS_PER_MS, p.alpha)
    pos = 0
    for i in (0, len(bank) // 2, len(bank) - 1):
        ts = int(bank.t_ns[i])
        cut = int(np.searchsorted(t, ts, side="right"))
        fb.update(t[pos:cut], pix[pos:cut], pol[pos:cut])
        pos = cut
        want = tone_map(fb.readout(ts).reshape(3, 240, 320), p.gamma, p.norm)[0]
        np.testing.assert_array_equal(bank.frame(i), want)
        np.testing.assert_array_equal(bank.at_time(ts), want)
    assert bank.frame(0).dtype == np.float16 and bank.frame(0).shape == (3, 240, 320)
    assert np.count_nonzero(bank.frame(len(bank) // 2)) > 1000


def test_readout_independent_of_chunking(events_inputs: dict, tmp_path: Path) -> None:
    a = EventsParams(readout="rate", rate_hz=20.0, qa_figures=False, batch_rows=1 << 20)
    b = dataclasses.replace(a, batch_rows=77_777, frames_per_shard=5)
    assert run(a, events_inputs, tmp_path / "a") == 0
    assert run(b, events_inputs, tmp_path / "b") == 0
    fa, fb = EventFrames(tmp_path / "a", CAM), EventFrames(tmp_path / "b", CAM)
    assert len(fa) == len(fb) > 200 and np.array_equal(fa.t_ns, fb.t_ns)
    assert np.all(fa.t_ns % 50_000_000 == 0)  # the 20 Hz grid on the main clock
    for i in range(0, len(fa), 23):
        np.testing.assert_array_equal(fa.frame(i), fb.frame(i))
    np.testing.assert_array_equal(fa.table["events"], fb.table["events"])


def test_preview_is_a_video_at_the_rgb_rate(events_mini: Path) -> None:
    with av.open(str(events_mini / "qa" / f"{CAM}_preview.mp4")) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(stream))
        assert stream.average_rate is not None and abs(float(stream.average_rate) - 100.0) < 0.5
    assert frames == 1200  # every left RGB frame of the 12 s of video
    assert cameras(events_mini) == [CAM]


def _rig_copy(src: Path, dst: Path, edit) -> Path:
    shutil.copytree(src, dst)
    doc = yaml.safe_load((dst / "rig.yaml").read_text())
    edit(doc)
    (dst / "rig.yaml").write_text(yaml.safe_dump(doc))
    return dst


def test_missing_calibration_is_a_clear_error(events_inputs: dict, tmp_path: Path) -> None:
    rig = _rig_copy(events_inputs["rig"], tmp_path / "rig", lambda d: d["sensors"][CAM].pop("camera"))
    with pytest.raises(ConfigError, match=rf"rig.yaml: sensors.{CAM} has no camera calibration.*Add the block"):
        run(EventsParams(qa_figures=False), {**events_inputs, "rig": rig}, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_camera_without_events_is_skipped_with_a_warning(events_inputs: dict, tmp_path: Path) -> None:
    def add_camera(doc: dict) -> None:
        extra = json.loads(json.dumps(doc["sensors"][CAM]))
        extra["topic"], extra["role"] = "/event_camera_9/events", "spare"
        doc["sensors"]["event_camera_9"] = extra

    rig = _rig_copy(events_inputs["rig"], tmp_path / "rig", add_camera)
    params = EventsParams(qa_figures=False, readout="rate", strict=True)
    assert run(params, {**events_inputs, "rig": rig, "truth": None}, tmp_path / "out") == 1  # strict: warned
    m = open_shards(tmp_path / "out").manifest
    assert m["streams"]["event_camera_9"]["counts"]["cameras_skipped"] == 1
    assert any(w.startswith("event_camera_9: skipped") or w.startswith("event_camera_9: no CD events")
               for w in m["warnings"])
    assert cameras(tmp_path / "out") == [CAM] and m["qa"]["accuracy"] == {}


def test_empty_stream_and_samples_outside_the_span(events_inputs: dict, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from stages.clock_sync import api as sync_api

    real = sync_api.iter_events_on_main
    monkeypatch.setattr(sync_api, "iter_events_on_main", lambda *a, **k: iter(()))
    params = EventsParams(qa_figures=False)
    assert run(params, events_inputs, tmp_path / "empty") == 0
    m = open_shards(tmp_path / "empty").manifest
    assert m["streams"][CAM]["counts"]["cameras_skipped"] == 1 and cameras(tmp_path / "empty") == []
    assert any("no CD events" in w and "no frames written" in w for w in m["warnings"])

    def first_six_seconds(*a, **k):  # the recording's events stop early: later samples are after the span
        for batch in real(*a, **k):
            t = batch.column("t_ns").to_numpy()
            yield batch.slice(0, int(np.searchsorted(t, 6_000_000_000)))

    monkeypatch.setattr(sync_api, "iter_events_on_main", first_six_seconds)
    assert run(dataclasses.replace(params, strict=True), events_inputs, tmp_path / "short") == 1
    m = open_shards(tmp_path / "short").manifest
    counts = m["streams"][f"{CAM}/frames"]["counts"]
    bank = EventFrames(tmp_path / "short", CAM)
    t_last = bank.info["event_span_ns"][1]
    assert 5_990_000_000 < t_last < 6_000_000_000
    after = bank.t_ns > t_last
    assert counts["samples_after_events"] == int(after.sum()) > 40
    assert np.array_equal(bank.table["in_span"], ~after)
    assert any(f"{CAM}: {int(after.sum())} of {len(bank)} sample times lie outside" in w for w in m["warnings"])
