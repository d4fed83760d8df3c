"""RTK GNSS model (u-blox ZED-F9P): NavSatFix positions of the antenna from the true trajectory.

Positions are the antenna's (the caller applies the lever arm). World (x east, y north, z up) is a local
tangent plane at `ORIGIN_LLA`; the
small-area conversion uses the WGS-84 meridian and prime-vertical radii at the origin (error < 1 mm over a few
km, far below the simulated noise). Noise: RTK-fixed, 2 cm horizontal and 4 cm vertical standard deviation;
the covariance reported is that noise (DIAGONAL_KNOWN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ORIGIN_LLA = (42.375812, -71.147395, 7.3)  # deg, deg, m: an arbitrary suburban origin
WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.69437999014e-3
STATUS_GBAS_FIX = 2
COVARIANCE_TYPE_DIAGONAL_KNOWN = 2


def enu_to_lla(enu_m: np.ndarray, origin_lla: tuple[float, float, float] = ORIGIN_LLA) -> np.ndarray:
    """(N,3) east/north/up metres -> (N,3) latitude deg, longitude deg, altitude m."""
    lat0 = np.radians(origin_lla[0])
    s2 = np.sin(lat0) ** 2
    r_meridian = WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    r_normal = WGS84_A_M / np.sqrt(1 - WGS84_E2 * s2)
    lat = origin_lla[0] + np.degrees(enu_m[:, 1] / r_meridian)
    lon = origin_lla[1] + np.degrees(enu_m[:, 0] / (r_normal * np.cos(lat0)))
    return np.stack([lat, lon, origin_lla[2] + enu_m[:, 2]], axis=1)


@dataclass(frozen=True)
class GnssFixes:
    """N fixes: true and measured ENU (N,3) m, measured LLA (N,3), covariance diagonal (3,) m^2."""

    t_ns: np.ndarray
    enu_true_m: np.ndarray
    enu_m: np.ndarray
    lla: np.ndarray
    covariance_diag_m2: np.ndarray


def simulate_fixes(position_world_m: np.ndarray, t_ns: np.ndarray, rng: np.random.Generator,
                   sigma_h_m: float = 0.02, sigma_v_m: float = 0.04) -> GnssFixes:
    """Noisy fixes of the true antenna positions `position_world_m` (N,3) at main times `t_ns`."""
    sigma = np.array([sigma_h_m, sigma_h_m, sigma_v_m])
    enu = position_world_m + rng.normal(0.0, 1.0, position_world_m.shape) * sigma
    return GnssFixes(t_ns, position_world_m, enu, enu_to_lla(enu), sigma**2)
