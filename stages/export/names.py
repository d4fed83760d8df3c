"""Our rig's sensors under the released names: sides `left` / `right` by the rig's roles, the reference's
calibration keys (`imgl`, `imgr` FLIR cameras, `evl`, `evr` event cameras, `imu` the VectorNav; REFERENCE_PIPELINE
section 1.4.8), and the one sensor of each other kind the release has a group for."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import OctoError
from schemas.rig import Rig

# calib/<key> = A_T_B of the reference, as (A, B) short names
CALIB_KEYS = {
    "imgr_T_imu": ("imgr", "imu"), "imgl_T_imu": ("imgl", "imu"), "imgl_T_imgr": ("imgl", "imgr"),
    "evr_T_imgl": ("evr", "imgl"), "evl_T_evr": ("evl", "evr"), "evl_T_imgr": ("evl", "imgr"),
    "evl_T_imgl": ("evl", "imgl"), "evl_T_evl": ("evl", "evl"),
}


def _one(rig: Rig, kind: str) -> str | None:
    found = sorted(n for n, s in rig.sensors.items() if s.kind == kind)
    if len(found) > 1:
        raise OctoError(f"rig.yaml: {len(found)} {kind} sensors ({found}); the release has one {kind} group")
    return found[0] if found else None


def _sides(rig: Rig, kind: str) -> dict[str, str]:
    """{side: sensor} of the cameras of `kind`: by role, or `left` for a single camera without one."""
    cams = sorted(n for n, s in rig.sensors.items() if s.kind == kind)
    sides = {rig.sensors[n].role: n for n in cams if rig.sensors[n].role in ("left", "right")}
    if not sides and len(cams) == 1:
        sides = {"left": cams[0]}
    return sides


@dataclass(frozen=True)
class ReleaseNames:
    """The rig's sensor for each released name (None / absent where the rig has none)."""

    rgb: dict[str, str]
    events: dict[str, str]
    imu: str | None
    lidar: str | None
    gps: str | None
    can: str | None

    @classmethod
    def of(cls, rig: Rig) -> ReleaseNames:
        """The names of `rig`'s sensors."""
        return cls(_sides(rig, "flir_camera"), _sides(rig, "event_camera"), _one(rig, "vectornav_imu"),
                   _one(rig, "ouster_lidar"), _one(rig, "gnss"), _one(rig, "can"))

    def short(self) -> dict[str, str]:
        """{reference short name: sensor} for the calibration keys."""
        out = {f"img{side[0]}": s for side, s in self.rgb.items()} | {f"ev{side[0]}": s for side, s in
                                                                        self.events.items()}
        return out | ({"imu": self.imu} if self.imu else {})

    def calib_pairs(self) -> dict[str, tuple[str, str]]:
        """{calib key: (sensor A, sensor B)} for each reference key whose two sensors exist."""
        short = self.short()
        return {k: (short[a], short[b]) for k, (a, b) in CALIB_KEYS.items() if a in short and b in short}
