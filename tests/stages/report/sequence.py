"""A small sequence directory for the report tests, built with `ShardWriter` like real stages write one.

The sequence holds three complete outputs written like real stages write them (a simulate-like `raw`, a
`decoded` with a stream PNG, an H.264 preview, warnings and input damage, a `synced` with `qa.figures` and a
nested `qa.accuracy`), an `odometry` directory without a manifest (incomplete: its files must not be read), an
`events` directory whose manifest is not JSON, and no `ground_truth` directory at all (not run).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.shards import MANIFEST_NAME, ShardWriter

SEQUENCE = "drive_01"
SOURCES = ("raw", "decoded", "synced", "odometry", "ground_truth", "events")
WARNING_TEXT = "<b>bold</b> & <script>alert('x')</script> gap at t=1.5 s"
DAMAGE_LOST = "3 messages <truncated>"
SECRET_FIGURE = "secret_odometry.png"
ACCURACY = {"ate_m": 0.0123, "clock": {"cam0": {"rms_ns": 17639.3, "max_ns": 40000}}}


def make_png(path: Path, title: str) -> Path:
    """A small matplotlib figure (Agg backend) saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 2.5), dpi=60)
    t = np.linspace(0.0, 10.0, 50)
    ax.plot(t, np.sin(t), label="residual")
    ax.set_title(title)
    ax.set_xlabel("main time (s)")
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
    return path


def make_mp4(path: Path, frames: int = 10) -> Path:
    """A tiny H.264 MP4 (a white bar moving right), which browsers play."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(frames):
            img = np.zeros((48, 64, 3), np.uint8)
            img[:, i * 6 : i * 6 + 6] = 255
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def build_sequence(root: Path) -> Path:
    """Write the test sequence (see the module docstring) under `root`; returns the sequence directory."""
    seq = root / SEQUENCE
    with ShardWriter(seq / "raw", "simulate", {"preset": "mini", "seed": 0, "faults": []}) as w:
        w.count("bag", "/vectornav/imu", 400)
        w.set_info("bag", preset="mini", t_start_ns=-3_000_000_000)
        w.add_file("rig", "rig.yaml").write_text("sensors: {}\n")
    with ShardWriter(seq / "decoded", "decode", {"strict": False, "bag": "raw/bag"},
                     inputs={"rig": seq / "raw" / "rig"}) as w:
        imu = w.table("imu/imu", pa.schema([("t_dev_ns", pa.int64()), ("gyro_z", pa.float64())]))
        imu.append({"t_dev_ns": np.arange(5, dtype=np.int64), "gyro_z": np.zeros(5)})
        w.count("imu", "imu_rows", 5)
        make_png(w.add_file("qa", "gaps.png"), "decode gaps")
        make_mp4(w.add_file("cam0", "preview.mp4"))
        w.warn(WARNING_TEXT)
        w.qa["input_damage"] = [{"file": "bag/bag.mcap", "offset": 1234, "lost": DAMAGE_LOST}]
    with ShardWriter(seq / "synced", "clock_sync", {"gate_sigma": 5.0, "event_strategy": "on_read"},
                     inputs={"decoded": seq / "decoded"}) as w:
        make_png(w.add_file("qa", "clock.png"), "clock residuals")
        make_png(w.path / "qa" / "drift.png", "drift")
        w.qa["figures"] = {"clock residuals": "qa/clock.png", "drift": "qa/drift.png"}
        w.qa["accuracy"] = ACCURACY
        w.qa["sensors"] = {"cam0": {"drift_ppm": 9.6471, "status": "ok"}}
    make_png(seq / "odometry" / SECRET_FIGURE, "must not be read")
    (seq / "odometry" / "poses").mkdir()
    (seq / "events").mkdir()
    (seq / "events" / MANIFEST_NAME).write_text("{not json")
    return seq


def sequence_inputs(seq: Path) -> dict[str, Path | None]:
    """The report inputs of `seq`, as the composition root finds them (absent directories are None)."""
    from stages.report import report_stage

    return report_stage(SOURCES).sequence_inputs(seq)
