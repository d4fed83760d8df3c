"""Loading a rig bundle: `<dir>/rig.yaml` -> `schemas.rig.Rig`, strictly, plus the files it names.

A rig bundle is a directory with `rig.yaml` plus the files it names (Ouster metadata JSON, CAN DBC, camera
calibrations); `RigBundle.file` resolves those names and refuses one that is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.config import from_mapping, read_yaml
from pipeline.errors import ConfigError
from schemas.rig import Rig


@dataclass(frozen=True)
class RigBundle:
    """A parsed rig bundle and the directory its relative file names resolve against."""

    directory: Path
    rig: Rig

    def file(self, relname: str) -> Path:
        """Absolute path of a file named in rig.yaml; a clear error when it is missing."""
        path = self.directory / relname
        if not path.is_file():
            raise ConfigError(f"{self.directory / 'rig.yaml'} names {relname!r}, which is not in the bundle")
        return path


def load_rig(directory: str | Path) -> RigBundle:
    """Parse `<directory>/rig.yaml` strictly (errors name the key and the file)."""
    directory = Path(directory)
    path = directory / "rig.yaml"
    rig = from_mapping(Rig, read_yaml(path), str(path))
    for name, sensor in rig.sensors.items():
        if len(sensor.body_T_sensor) != 16:
            raise ConfigError(f"{path}: sensors.{name}.body_T_sensor must have 16 numbers (row-major 4x4)")
    return RigBundle(directory, rig)
