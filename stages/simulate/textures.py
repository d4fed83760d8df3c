"""Procedural textures: albedo multipliers at texture coordinates (metres), evaluated per hit by numba kernels.

A triangle's albedo at a hit is its base albedo times `texture_pattern(texture id, u, v)`, so cameras and event
cameras see edges and gradients (asphalt noise, facade windows, panels, foliage, paving, grass, car paint).
"""

from __future__ import annotations

import numpy as np
from numba import njit

TEX_FLAT, TEX_ASPHALT, TEX_FACADE, TEX_PANELS, TEX_FOLIAGE, TEX_PAVING, TEX_GRASS, TEX_CAR = range(8)


@njit(cache=True)
def _hash01(ix: int | np.integer, iy: int | np.integer, salt: int) -> float:
    """Deterministic lattice hash -> [0, 1)."""
    h = (ix * 374761393 + iy * 668265263 + salt * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return h / 4294967296.0


@njit(cache=True)
def _noise(u: float, v: float, salt: int) -> float:
    """Smooth lattice value noise in [0, 1] with unit cell size."""
    fu0, fv0 = np.floor(u), np.floor(v)
    iu, iv = np.int64(fu0), np.int64(fv0)
    fu, fv = u - fu0, v - fv0
    fu, fv = fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv)
    a, b = _hash01(iu, iv, salt), _hash01(iu + 1, iv, salt)
    c, d = _hash01(iu, iv + 1, salt), _hash01(iu + 1, iv + 1, salt)
    return (a + (b - a) * fu) * (1.0 - fv) + (c + (d - c) * fu) * fv


@njit(cache=True)
def _fmod(x: float, p: float) -> float:
    return x - p * np.floor(x / p)


@njit(cache=True)
def _line(x: float, pitch: float, width: float) -> bool:
    f = _fmod(x, pitch)
    return f < width or f > pitch - width


@njit(cache=True)
def texture_value(tex: int, u: float, v: float) -> float:
    """Albedo multiplier of procedural texture `tex` at texture coords (u, v) in metres."""
    if tex == TEX_ASPHALT:
        return 0.85 + 0.3 * (_noise(u * 0.35, v * 0.35, 1) - 0.5) + 0.2 * (_noise(u * 2.5, v * 2.5, 2)
                                                                          - 0.5)
    if tex == TEX_FACADE:
        fu, fv = _fmod(u, 2.8), _fmod(v, 3.2)
        if v < 3.2:
            window = 0.25 < fu < 2.55 and 0.5 < fv < 2.7
        else:
            window = 0.6 < fu < 2.2 and 0.9 < fv < 2.5
        if window:
            return 0.25 + 0.35 * _hash01(np.int64(np.floor(u / 2.8)), np.int64(np.floor(v / 3.2)), 3)
        if v >= 3.2 and 0.75 < fv < 0.9:
            return 0.7
        return 0.92 + 0.16 * (_noise(u * 0.8, v * 0.8, 4) - 0.5)
    if tex == TEX_PANELS:
        if _line(u, 1.5, 0.04) or _line(v + 0.375 * (np.floor(u / 1.5) % 2.0), 0.75, 0.04):
            return 0.45
        return 0.9 + 0.2 * (_noise(u * 0.6, v * 0.6, 5) - 0.5)
    if tex == TEX_FOLIAGE:
        return 0.65 + 0.5 * (_noise(u * 1.7, v * 1.7, 6) - 0.5) + 0.3 * (_noise(u * 5.0, v * 5.0, 7)
                                                                        - 0.5)
    if tex == TEX_PAVING:
        if _line(u, 1.0, 0.025) or _line(v, 1.0, 0.025):
            return 0.55
        return 0.9 + 0.2 * (_hash01(np.int64(np.floor(u)), np.int64(np.floor(v)), 8) - 0.5)
    if tex == TEX_GRASS:
        return 0.8 + 0.4 * (_noise(u * 0.25, v * 0.25, 9) - 0.5) + 0.3 * (_noise(u * 3.0, v * 3.0, 10)
                                                                         - 0.5)
    if tex == TEX_CAR:
        return 0.95 + 0.1 * _noise(u * 2.0, v * 2.0, 11)
    return 1.0


@njit(cache=True)
def texture_pattern(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) float32 albedo multipliers of textures tex (N,) int at texture coords u, v (N,) in metres."""
    out = np.empty(len(tex), np.float32)
    for i in range(len(tex)):
        out[i] = texture_value(tex[i], u[i], v[i])
    return out


@njit(cache=True)
def value_noise(u: np.ndarray, v: np.ndarray, salt: int) -> np.ndarray:
    """(N,) float64 smooth value noise in [0, 1] (unit cell) at coordinates u, v (N,)."""
    out = np.empty(len(u))
    for i in range(len(u)):
        out[i] = _noise(u[i], v[i], salt)
    return out
