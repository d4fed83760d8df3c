"""Read decoded camera frames of a decode output by frame index or by header-stamp time range.

A thin layer over `VideoReader` (random access from the last keyframe) and the stream's frame table
(`<stream>/frames/`, VIDEO_FRAMES): frame `i` of `video.mp4` is row `i` of the table.

    with DecodedVideo(decode_dir, "cam0") as video:
        image = video.frame(10)                                    # (H, W, 3) uint8 RGB
        for row, image in video.between(t0_ns, t1_ns):             # header stamp in [t0_ns, t1_ns)
            ...
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from pipeline.errors import ShardError
from pipeline.shards import open_shards
from stages.decode.video import PixelFormat, VideoReader
from stages.decode.video_stream import VIDEO_FILE


class DecodedVideo:
    """The frames of camera stream `stream` in the decode output `decode_dir` (see the module docstring)."""

    def __init__(self, decode_dir: str | Path, stream: str, pixel_format: PixelFormat = "rgb24") -> None:
        shards = open_shards(decode_dir, stage="decode")
        self.table = shards.read_table(f"{stream}/frames")
        self.stamps_ns = self.table["header_stamp_ns"].to_numpy()
        self.reader = VideoReader(shards.file(stream, VIDEO_FILE), pixel_format)
        if self.reader.num_frames != self.table.num_rows:
            self.reader.close()
            raise ShardError(
                f"{decode_dir}/{stream}: {VIDEO_FILE} has {self.reader.num_frames} frames but the frame table "
                f"{self.table.num_rows} rows; rerun the decode stage"
            )

    def __len__(self) -> int:
        return self.table.num_rows

    def row(self, index: int) -> dict[str, Any]:
        """The frame-table row of frame `index` (times, pts, keyframe, camera metadata)."""
        return {name: col[0] for name, col in self.table.slice(index, 1).to_pydict().items()}

    def frame(self, index: int) -> np.ndarray:
        """The decoded image of frame `index` (shape and dtype per `pixel_format`, see `VideoReader`)."""
        return self.reader.frame(index)

    def frames(self, indices: Iterable[int]) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
        """(row, image) for each index, decoding forward through runs of increasing indices."""
        for index in indices:
            yield self.row(int(index)), self.reader.frame(int(index))

    def indices_between(self, t_start_ns: int, t_end_ns: int) -> np.ndarray:
        """Frame indices whose header stamp lies in [t_start_ns, t_end_ns), in frame order."""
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
