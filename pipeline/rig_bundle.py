"""Loading a rig bundle: `<dir>/rig.yaml` -> `schemas.rig.Rig`, strictly, plus the files it names.

A rig bundle is a directory with `rig.yaml` plus the files it names (Ouster metadata JSON, CAN DBC, camera
calibrations); `RigBundle.file` resolves those names and refuses one that is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import from_mapping, read_yaml
from pipeline.errors import ConfigError, OctoError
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


def body_T_sensor(rig: Rig, name: str) -> np.ndarray:
    """(4, 4) float64 pose of sensor `name` in the body frame (rig.yaml `body_T_sensor`, row-major)."""
    return np.asarray(rig.sensors[name].body_T_sensor, np.float64).reshape(4, 4)


def pick_sensor(rig: Rig, kind: str, name: str, key: str, role: str | None = None) -> str:
    """The rig sensor a stage uses: `name` when given (a ConfigError unless it is a `kind` sensor), else the one
    of `kind` with `role`, else the only one of `kind`; otherwise an OctoError saying which key to set.

    key: the params key that names it (e.g. `ground_truth.rgb_camera`), quoted in the errors."""
    found = sorted(n for n, s in rig.sensors.items() if s.kind == kind)
    if name:
        if name not in found:
            raise ConfigError(f"params.yaml: {key}={name!r} is not a {kind} of the rig ({found})")
        return name
    with_role = [n for n in found if role is not None and rig.sensors[n].role == role]
    if with_role:
        return with_role[0]
    if len(found) != 1:
        raise OctoError(f"the rig has {len(found)} {kind} sensors {found} and none with role {role!r}; set {key}")
    return found[0]
