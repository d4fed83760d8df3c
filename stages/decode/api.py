"""Reading a decode output: the only module of `stages.decode` that other stages (and their tests) import.

A decode output is one shard directory (`pipeline.shards`) with one sub-directory per stream, named after the
rig sensor (`cam0`, `lidar`, `event_camera_0`, `can`, ...; without a rig, after the topic). Every function
here takes that directory (a path) or the `ShardSet` from `open_decoded`, and a stream name. Times are int64:
`*_ns` nanoseconds (header stamps and record times on the host clock, `t_dev_ns` on the sensor's), EVT3 `t_us`
microseconds on the camera's clock. Nothing here is on the main clock: that is `clock_sync`'s output.

    decoded = open_decoded("data/mini/decoded")
    with DecodedVideo(decoded, "cam0") as video:
        image = video.frame(10)                                    # (H, W, 3) uint8 RGB
        for row, image in video.between(t0_ns, t1_ns):             # header stamp in [t0_ns, t1_ns)
            ...
    scan = read_lidar_scan(decoded, "lidar", 0)                    # LidarScan, staggered (H, W) arrays
    signals = read_can_signals(decoded, "can", ["BRAKE.BRAKE_PRESSURE"])
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.errors import ShardError
from pipeline.shards import ShardSet, open_shards
from stages.decode.codecs.hevc import PixelFormat, VideoReader
from stages.decode.writers.lidar import IMU as LIDAR_IMU
from stages.decode.writers.lidar import INDEX as LIDAR_INDEX
from stages.decode.writers.lidar import METADATA_FILE as LIDAR_METADATA_FILE
from stages.decode.writers.lidar import SCANS as LIDAR_SCANS
from stages.decode.writers.lidar import scan_name
from stages.decode.writers.video import FRAMES as VIDEO_FRAMES_TABLE
from stages.decode.writers.video import VIDEO_FILE

__all__ = [
    "LIDAR_METADATA_FILE", "VIDEO_FILE", "DecodedVideo", "LidarScan", "PixelFormat", "iter_cd_events",
    "iter_lidar_scans", "lidar_fields", "lidar_imu", "lidar_metadata", "lidar_metadata_json", "lidar_returns",
    "lidar_scan_count", "lidar_scan_index", "lidar_sensor_info", "open_decoded", "read_can_frames",
    "read_can_signals", "read_lidar_fields", "read_lidar_scan", "read_triggers", "scan_name", "streams_of_type",
    "video_frames", "video_path"
]

Decoded = ShardSet | str | Path


def open_decoded(directory: Decoded) -> ShardSet:
    """The decode output at `directory`, validated (a `ShardError` for anything incomplete or of another stage)."""
    return directory if isinstance(directory, ShardSet) else open_shards(directory, stage="decode")


def streams_of_type(decoded: Decoded, stream_type: str) -> list[str]:
    """Sorted stream names whose manifest `type` is `stream_type` (a rig sensor kind such as `ouster_lidar`,
    `event_camera`, `flir_camera`, `can`; without a rig the message kind's, e.g. `video`, `imu`, `gnss`)."""
    shards = open_decoded(decoded)
    return sorted(name for name, rec in shards.streams.items() if rec.get("info", {}).get("type") == stream_type)


# ------------------------------------------------------------------------------------------------ cameras
def video_path(decoded: Decoded, stream: str) -> Path:
    """The remuxed HEVC `<stream>/video.mp4` (frame i = row i of `<stream>/frames`, synthetic MP4 timestamps)."""
    return open_decoded(decoded).file(stream, VIDEO_FILE)


def video_frames(decoded: Decoded, stream: str) -> pa.Table:
    """The camera stream's frame table (`schemas.shards.VIDEO_FRAMES`): row i is frame i of its video.mp4."""
    return open_decoded(decoded).read_table(f"{stream}/{VIDEO_FRAMES_TABLE}")


class DecodedVideo:
    """The frames of camera stream `stream` by frame index or header-stamp time range.

    A thin layer over `VideoReader` (random access from the last keyframe) and the stream's frame table
    (`<stream>/frames/`, `schemas.shards.VIDEO_FRAMES`: frame, packet, pts, header_stamp_ns, log_time_ns,
    keyframe, packet_bytes and the joined camera metadata): frame `i` of `video.mp4` is row `i` of the table.
    `pixel_format`: "rgb24" -> (H, W, 3) uint8, "gray" -> (H, W) uint8, "nv12" -> (H*3/2, W) uint8.
    """

    def __init__(self, decoded: Decoded, stream: str, pixel_format: PixelFormat = "rgb24") -> None:
        shards = open_decoded(decoded)
        self.table = shards.read_table(f"{stream}/{VIDEO_FRAMES_TABLE}")
        self.stamps_ns = self.table["header_stamp_ns"].to_numpy()
        self.reader = VideoReader(shards.file(stream, VIDEO_FILE), pixel_format)
        if self.reader.num_frames != self.table.num_rows:
            self.reader.close()
            raise ShardError(
                f"{shards.directory}/{stream}: {VIDEO_FILE} has {self.reader.num_frames} frames but the frame "
                f"table {self.table.num_rows} rows; rerun the decode stage"
            )

    def __len__(self) -> int:
        return self.table.num_rows

    def row(self, index: int) -> dict[str, Any]:
        """The frame-table row of frame `index` (times, pts, keyframe, camera metadata)."""
        return {name: col[0] for name, col in self.table.slice(index, 1).to_pydict().items()}

    def frame(self, index: int) -> np.ndarray:
        """The decoded image of frame `index` (shape and dtype per `pixel_format`)."""
        return self.reader.frame(index)

    def frames(self, indices: Iterable[int]) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
        """(row, image) for each index, decoding forward through runs of increasing indices."""
        for index in indices:
            yield self.row(int(index)), self.reader.frame(int(index))

    def indices_between(self, t_start_ns: int, t_end_ns: int) -> np.ndarray:
        """Frame indices (int64) whose header stamp lies in [t_start_ns, t_end_ns), in frame order."""
        return np.flatnonzero((self.stamps_ns >= t_start_ns) & (self.stamps_ns < t_end_ns))

    def between(self, t_start_ns: int, t_end_ns: int) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
        """(row, image) of every frame with header stamp in [t_start_ns, t_end_ns), in frame order."""
        return self.frames(self.indices_between(t_start_ns, t_end_ns).tolist())

    def close(self) -> None:
        """Close the video file."""
        self.reader.close()

    def __enter__(self) -> DecodedVideo:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------ LiDAR
@dataclass(frozen=True, eq=False)
class LidarScan:
    """One decoded Ouster scan (`<stream>/scans/scan_<NNNNNN>.npz`), STAGGERED as the sensor reports it
    (`ouster.sdk.core.destagger(lidar_sensor_info(...), a)` to view), seen through one return.

    Pixels (H, W) of return `return_` (1 = first/strongest, the default; 2 = the second return of a dual-return
    profile): `range_mm` uint32 (0 = no return), `signal` uint16, `reflectivity` uint8; `nir` uint16 (one per
    pixel, shared by both returns). `signal`, `reflectivity`, `nir` are None when the profile does not carry them
    (e.g. RNG15_RFL8_NIR8 has no signal). Columns (W,): `t_dev_ns` int64 sensor clock (0 for missing columns),
    `status` uint32 (bit 0 = valid), `measurement_id` uint16. `frame_id`: the sensor's (wraps at 65536);
    `complete`: every column valid. `fields`: every pixel member of the scan file, both returns
    (`range_mm`, `range2_mm`, `flags`, ...; see `lidar_fields`).
    """

    scan: int
    frame_id: int
    complete: bool
    range_mm: np.ndarray
    signal: np.ndarray | None
    reflectivity: np.ndarray | None
    nir: np.ndarray | None
    t_dev_ns: np.ndarray
    status: np.ndarray
    measurement_id: np.ndarray
    return_: int = 1
    fields: dict[str, np.ndarray] = field(default_factory=dict)


_COLUMN_MEMBERS = ("t_dev_ns", "status", "measurement_id", "frame_id", "complete")
_RETURN_SUFFIX = {1: "", 2: "2"}


def lidar_metadata_json(decoded: Decoded, stream: str) -> str:
    """The Ouster sensor metadata JSON text the stream's packets were decoded with (`<stream>/metadata.json`)."""
    return open_decoded(decoded).file(stream, LIDAR_METADATA_FILE).read_text()


def lidar_metadata(decoded: Decoded, stream: str) -> dict[str, Any]:
    """`lidar_metadata_json`, parsed."""
    parsed: dict[str, Any] = json.loads(lidar_metadata_json(decoded, stream))
    return parsed


def lidar_sensor_info(decoded: Decoded, stream: str) -> Any:
    """The metadata as an `ouster.sdk.core.SensorInfo` (beam angles, column window, lidar mode...)."""
    from ouster.sdk import core

    return core.SensorInfo(lidar_metadata_json(decoded, stream))


def lidar_scan_index(decoded: Decoded, stream: str) -> pa.Table:
    """One row per scan in decode order (`schemas.shards.LIDAR_SCAN_INDEX`: scan, frame_id, first/last valid
    column `*_t_dev_ns`, complete, n_valid_columns, n_missing_packets, n_packets, first/last packet record time)."""
    return open_decoded(decoded).read_table(f"{stream}/{LIDAR_INDEX}")


def lidar_scan_count(decoded: Decoded, stream: str) -> int:
    """Number of scans of the stream (NPZ files `scan_000000` .. `scan_<count - 1>`)."""
    return len(open_decoded(decoded).streams[f"{stream}/{LIDAR_SCANS}"]["files"])


def lidar_fields(decoded: Decoded, stream: str) -> list[str]:
    """The pixel members of the stream's scan files (`range_mm`, `signal`, `reflectivity`, `nir`, `flags`,
    `range2_mm`, ...: what its packet profile carries), from the manifest."""
    info = open_decoded(decoded).streams.get(stream, {}).get("info", {})
    return list(info.get("fields", ["range_mm", "signal", "reflectivity", "nir"]))


def lidar_returns(decoded: Decoded, stream: str) -> int:
    """Returns per pixel of the stream: 2 for a dual-return profile, else 1."""
    return int(open_decoded(decoded).streams.get(stream, {}).get("info", {}).get("returns", 1))


def read_lidar_scan(decoded: Decoded, stream: str, scan: int, return_: int = 1) -> LidarScan:
    """Scan number `scan` (0-based, decode order = row `scan` of `lidar_scan_index`), seen through return
    `return_` (1 = first, the default; 2 = second return of a dual-return profile, a `ShardError` otherwise)."""
    shards = open_decoded(decoded)
    if return_ not in _RETURN_SUFFIX:
        raise ShardError(f"{shards.directory}/{stream}: return_={return_!r}; an Ouster pixel has return 1 or 2")
    d = shards.npz(f"{stream}/{LIDAR_SCANS}", scan_name(scan))
    pixels = {k: v for k, v in d.items() if k not in _COLUMN_MEMBERS}
    suffix = _RETURN_SUFFIX[return_]
    range_key = f"range{suffix}_mm"
    if range_key not in pixels:
        what = "a second return (single-return profile)" if return_ == 2 else "a range field"
        raise ShardError(f"{shards.directory}/{stream}: scan {scan} has no {what}; its members are "
                         f"{sorted(pixels)} (read them with read_lidar_fields)")
    return LidarScan(scan=int(scan), frame_id=int(d["frame_id"]), complete=bool(d["complete"]),
                     range_mm=pixels[range_key], signal=pixels.get(f"signal{suffix}"),
                     reflectivity=pixels.get(f"reflectivity{suffix}"), nir=pixels.get("nir"),
                     t_dev_ns=d["t_dev_ns"], status=d["status"], measurement_id=d["measurement_id"],
                     return_=return_, fields=pixels)


def read_lidar_fields(decoded: Decoded, stream: str, scan: int) -> dict[str, np.ndarray]:
    """Every member of scan `scan`'s file: the pixel fields of its profile and the column arrays."""
    return open_decoded(decoded).npz(f"{stream}/{LIDAR_SCANS}", scan_name(scan))


def iter_lidar_scans(decoded: Decoded, stream: str, return_: int = 1) -> Iterator[LidarScan]:
    """Every scan of the stream in decode order, one at a time (bounded memory), through return `return_`."""
    shards = open_decoded(decoded)
    for scan in range(lidar_scan_count(shards, stream)):
        yield read_lidar_scan(shards, stream, scan, return_)


def lidar_imu(decoded: Decoded, stream: str) -> pa.Table | None:
    """The Ouster IMU packets (`schemas.shards.OUSTER_IMU`: sensor-clock times, accel m/s^2, gyro rad/s), or
    None when the stream had none."""
    shards = open_decoded(decoded)
    name = f"{stream}/{LIDAR_IMU}"
    return shards.read_table(name) if name in shards.streams else None


# ------------------------------------------------------------------------------------------------ events
def iter_cd_events(decoded: Decoded, stream: str, columns: list[str] | None = None,
                   batch_rows: int = 1 << 20) -> Iterator[pa.RecordBatch]:
    """The clean CD events of an event camera in time order, in record batches of at most `batch_rows`
    (`schemas.shards.EVENTS_CD`: t_us int64 sensor clock, non-decreasing; x, y uint16 px; p uint8, 1 = ON)."""
    yield from open_decoded(decoded).iter_batches(f"{stream}/cd", columns=columns, batch_rows=batch_rows)


def read_triggers(decoded: Decoded, stream: str) -> pa.Table:
    """The clean external-trigger events (`schemas.shards.EVENTS_TRIGGER`: t_us int64, edge uint8, id uint8)."""
    return open_decoded(decoded).read_table(f"{stream}/trigger")


# ------------------------------------------------------------------------------------------------ CAN
def read_can_signals(decoded: Decoded, stream: str = "can", columns: list[str] | None = None) -> pa.Table:
    """Decoded CAN signals: one row per frame of a DBC message; log_time_ns, header_stamp_ns (int64 host ns),
    id (uint32) and one float64 column `<MESSAGE>.<SIGNAL>` per DBC signal in physical units (NaN in rows of
    other messages). `columns` selects some (the time and id columns are always included)."""
    keep = None if columns is None else list(dict.fromkeys(["log_time_ns", "header_stamp_ns", "id", *columns]))
    return open_decoded(decoded).read_table(f"{stream}/signals", keep)


def read_can_frames(decoded: Decoded, stream: str = "can") -> pa.Table:
    """Every CAN frame as received (`schemas.shards.CAN_FRAMES`: times, id, flags, dlc, 8 data bytes)."""
    return open_decoded(decoded).read_table(f"{stream}/frames")
