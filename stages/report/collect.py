"""What the report reads: each stage output's manifest, and the figures and videos its manifest lists.

An output is complete only when `pipeline.shards.open_shards` accepts it (a valid `_manifest.json` of a known
schema version); otherwise the report names it with the reason and reads none of its files. Media are found
generically, with no stage-specific code: every file of a stream whose extension is a known image or video
type, plus every entry of `qa.figures` (``{label: path relative to the output directory}``). A listed file that
is missing, or whose path leaves the output directory, is reported as a problem instead of being read.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from pipeline.errors import ShardError
from pipeline.shards import MANIFEST_NAME, open_shards

IMAGE_TYPES = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".gif": "image/gif",
    ".webp": "image/webp",
    ".svg": "image/svg+xml",
}
VIDEO_TYPES = {".mp4": "video/mp4", ".webm": "video/webm"}

Status = Literal["complete", "incomplete", "not-run"]
MediaKind = Literal["image", "video", "file"]


@dataclass(frozen=True)
class OutputView:
    """One stage output of the sequence, as the report sees it.

    name: the input name (the sequence sub-directory, e.g. ``decoded``).
    directory: where it lies; None when the stage has not run (no directory).
    manifest: the parsed manifest of a complete output, else None.
    problem: why an output is not complete (None when it is).
    """

    name: str
    directory: Path | None
    manifest: dict[str, Any] | None
    problem: str | None

    @property
    def status(self) -> Status:
        """``complete``, ``incomplete`` (a directory without a valid manifest) or ``not-run``."""
        if self.manifest is not None:
            return "complete"
        return "not-run" if self.directory is None else "incomplete"

    def section(self, key: str) -> Any:
        """A top-level manifest entry (None when absent or the output is not complete)."""
        return None if self.manifest is None else self.manifest.get(key)


@dataclass(frozen=True)
class Media:
    """A figure or video listed in a manifest.

    label: caption (the `qa.figures` label, else ``<stream>/<file>``).
    relpath: POSIX path relative to the output directory.
    path: the file, inside the output directory.
    mime: its media type; kind: ``image`` or ``video`` (anything else in `qa.figures` is ``file``).
    problem: why it cannot be shown (missing, outside the output directory), else None.
    """

    label: str
    relpath: str
    path: Path
    mime: str
    kind: MediaKind
    problem: str | None = None


def load_output(name: str, directory: Path | None) -> OutputView:
    """The view of input `name` at `directory`: complete when its manifest is valid, else with the reason."""
    if directory is None or not directory.exists():
        return OutputView(name, None, None, "not run: no output directory")
    try:
        shards = open_shards(directory)
    except ShardError as err:
        return OutputView(name, directory, None, f"incomplete: {err}")
    manifest = shards.manifest
    if not isinstance(manifest.get("stage"), str):
        return OutputView(name, directory, None, f"incomplete: {directory / MANIFEST_NAME} names no stage")
    return OutputView(name, directory, manifest, None)


def as_mapping(value: Any) -> Mapping[str, Any]:
    """`value` when it is a mapping, else an empty one (a malformed manifest entry reads as empty)."""
    return value if isinstance(value, Mapping) else {}


def _figure_entries(figures: Any, prefix: str = "") -> Iterator[tuple[str, str]]:
    """(label, relpath) of `qa.figures`: a mapping (nested mappings give ``a / b`` labels) or a list of paths."""
    if isinstance(figures, Mapping):
        for label, value in figures.items():
            full = f"{prefix}{label}"
            if isinstance(value, str):
                yield full, value
            else:
                yield from _figure_entries(value, f"{full} / ")
    elif isinstance(figures, list | tuple):
        for value in figures:
            if isinstance(value, str):
                yield prefix + value, value


def _kind(relpath: str) -> tuple[str, MediaKind]:
    suffix = PurePosixPath(relpath).suffix.lower()
    if suffix in IMAGE_TYPES:
        return IMAGE_TYPES[suffix], "image"
    if suffix in VIDEO_TYPES:
        return VIDEO_TYPES[suffix], "video"
    return "application/octet-stream", "file"


def _media(directory: Path, label: str, relpath: str) -> Media:
    mime, kind = _kind(relpath)
    path = directory / relpath
    root = os.path.realpath(directory)
    problem = None
    if PurePosixPath(relpath).is_absolute() or os.path.commonpath([root, os.path.realpath(path)]) != root:
        problem = "its path leaves the output directory; not read"
    elif not path.is_file():
        problem = "listed in the manifest but missing"
    return Media(label, relpath, path, mime, kind, problem)


def media_of(view: OutputView) -> list[Media]:
    """Every figure and video of a complete output: stream files first (manifest order), then `qa.figures`.

    A file listed both ways appears once, with the `qa.figures` label.
    """
    if view.manifest is None or view.directory is None:
        return []
    found: dict[str, Media] = {}
    for stream, record in as_mapping(view.manifest.get("streams")).items():
        files = as_mapping(record).get("files")
        for name in files if isinstance(files, list) else []:
            if not isinstance(name, str):
                continue
            if _kind(name)[1] != "file":
                relpath = str(PurePosixPath(stream, name)) if stream else name
                found.setdefault(os.path.normpath(relpath), _media(view.directory, relpath, relpath))
    for label, relpath in _figure_entries(as_mapping(view.manifest.get("qa")).get("figures")):
        found[os.path.normpath(relpath)] = _media(view.directory, label, relpath)
    return list(found.values())


# Video codecs that Chromium, Firefox and Safari all play from an MP4/WebM data URI.
BROWSER_CODECS = frozenset({"h264", "vp8", "vp9", "av1"})


def video_codec(path: Path) -> str | None:
    """The codec of the first video stream of `path` (None when it cannot be read as a video)."""
    import av  # PyAV is a project dependency; imported here so the page renders fast without videos

    try:
        with av.open(str(path)) as container:
            streams = container.streams.video
            return streams[0].codec_context.name if streams else None
    except (av.FFmpegError, OSError, UnicodeDecodeError):
        return None
