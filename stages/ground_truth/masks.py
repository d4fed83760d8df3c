"""Extra per-frame masks of pixels to leave without depth (for example a segmentation model's people and cyclists,
run elsewhere: nothing is downloaded here).

File format (`NpzMaskSource`): a directory with one sub-directory per camera, one file per frame:
``<mask_dir>/<camera>/frame_NNNNNN.npz`` (NNNNNN = the camera frame index, zero-padded to 6 digits) holding
``mask``: (H, W) bool (or an integer type, non-zero = True) in that camera's rectified image
(`pipeline.camera_geometry`), True = no depth there. A frame without a file has no extra mask; an unreadable
file, one without a `mask` member, another shape or a float / object dtype (a probability map must be
thresholded first) is a ConfigError naming it.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Protocol

import numpy as np

from pipeline.errors import ConfigError


class MaskSource(Protocol):
    """Where extra per-frame masks come from."""

    def mask(self, camera: str, frame: int, shape: tuple[int, int]) -> np.ndarray | None:
        """(H,W) bool mask of `frame` of `camera` (True = drop), or None when there is none."""


class NoMasks:
    """No extra masks."""

    def mask(self, camera: str, frame: int, shape: tuple[int, int]) -> np.ndarray | None:
        """Always None."""
        return None


class NpzMaskSource:
    """Masks read from `<directory>/<camera>/frame_NNNNNN.npz` (module docstring)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise ConfigError(f"params.yaml: ground_truth.mask_dir={str(directory)!r} is not a directory; "
                              "create it (one sub-directory per camera) or leave mask_dir empty")

    def mask(self, camera: str, frame: int, shape: tuple[int, int]) -> np.ndarray | None:
        """The frame's mask, or None when it has no file."""
        path = self.directory / camera / f"frame_{int(frame):06d}.npz"
        if not path.is_file():
            return None
        how = "write the mask as np.savez(path, mask=bool_array)"
        try:
            loaded = np.load(path, allow_pickle=False)
            if not isinstance(loaded, np.lib.npyio.NpzFile):
                raise ConfigError(f"{path}: a bare .npy array, not an .npz archive; {how}")
            with loaded as d:
                if "mask" not in d:
                    raise ConfigError(f"{path}: no `mask` member (members: {sorted(d.files)}); {how}")
                raw = d["mask"]
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
            raise ConfigError(f"{path}: unreadable mask file ({type(err).__name__}: {err}); {how}") from err
        if raw.dtype != np.bool_ and not np.issubdtype(raw.dtype, np.integer):
            raise ConfigError(f"{path}: mask dtype {raw.dtype}; masks are bool (True = no depth): threshold a "
                              f"probability map before writing it; {how}")
        m = raw.astype(bool)
        if m.shape != shape:
            raise ConfigError(f"{path}: mask shape {m.shape}, but the rectified {camera} image is {shape}; "
                              "write masks at the rectified image size")
        return m


def mask_source(mask_dir: str) -> MaskSource:
    """The mask source of params `mask_dir` ("" = none)."""
    return NpzMaskSource(mask_dir) if mask_dir else NoMasks()
