"""The per-pixel bank of leaky integrators (paper appendix "Event camera representation"), streaming and exact.

Channel c at pixel u obeys dZ/dt = -Z / tau_c + alpha_c * sum_i p_i delta(t - t_i), whose solution is the causal
exponential sum ``Z_c(t) = alpha_c * sum_{t_i <= t, u_i = u} p_i exp(-(t - t_i) / tau_c)``. It is computed as the
paper says: each pixel stores its state and the time t_l of its last update; an event (t, u, p) (1) decays the
pixel's state by exp(-(t - t_l) / tau_c), (2) adds alpha_c * p, (3) sets t_l = t. A readout at any time t_q applies
one decay step exp(-(t_q - t_l) / tau_c) to every pixel. p is +1 for ON and -1 for OFF events.

Numerics. State float64; times int64 ns, and the interval t - t_l is formed in int64 before it becomes a float
(no absolute time ever enters float arithmetic). The decay factors are computed by an inlined exp (range
reduction to r in [-ln2/2, ln2/2], a degree-11 Taylor polynomial, the power of two built from its bits; relative
error < 3e-14, checked against np.exp in the tests) whose argument is clipped at 700 (exp(-700) = 1e-304: a state
that old is zero to any output precision). The per-event update is split into three passes over blocks of
`BLOCK` events so that the exps vectorise: (a) gather/scatter the last-update times and form each event's
interval, (b) the decay factors of the block, SIMD, (c) the state update in event order. Same arithmetic as the
one-loop form; tests compare it with the closed form.

Memory: one row of C float64 states plus the int64 last-update time per pixel (32 bytes for C = 3), i.e.
bounded by the sensor size; no per-event state beyond one block's scratch.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from stages.events.denoise import NEVER_NS

BLOCK = 4096
LOG2E = 1.4426950408889634
LN2 = 0.6931471805599453
MAX_DECAY_ARG = 700.0
F16_MAX = 65504.0


@nb.njit(cache=True, inline="always", fastmath=True)
def _exp_neg_poly(y: float) -> tuple[float, int]:
    """exp(-y) for 0 <= y <= MAX_DECAY_ARG as (q, m): exp(-y) = q * 2**-m, q in [0.7, 1.42]."""
    m = np.floor(y * LOG2E + 0.5)
    r = m * LN2 - y
    q = 1.0 + r * (1.0 + r * (1.0 / 2 + r * (1.0 / 6 + r * (1.0 / 24 + r * (1.0 / 120 + r * (
        1.0 / 720 + r * (1.0 / 5040 + r * (1.0 / 40320 + r * (1.0 / 362880 + r * (
            1.0 / 3628800 + r * (1.0 / 39916800)))))))))))
    return q, np.int64(m)  # type: ignore[return-value]


@nb.njit(cache=True, boundscheck=False, fastmath=True, nogil=True)
def _decays(dt_ns: np.ndarray, n: int, inv_tau_ns: np.ndarray, q: np.ndarray, bits: np.ndarray) -> None:
    """q[c, i] * view(bits[c, i]) = exp(-dt_ns[i] * inv_tau_ns[c]) for i < n (the power of two in `bits`)."""
    for c in range(inv_tau_ns.size):
        it = inv_tau_ns[c]
        for i in range(n):
            y = min(dt_ns[i] * it, MAX_DECAY_ARG)
            qq, m = _exp_neg_poly(y)
            q[c, i] = qq
            bits[c, i] = (1023 - m) << 52


@nb.njit(cache=True, boundscheck=False, fastmath=True, nogil=True)
def _update(t_ns: np.ndarray, pix: np.ndarray, pol: np.ndarray, ibuf: np.ndarray, fbuf: np.ndarray,
            inv_tau_ns: np.ndarray, alpha: np.ndarray) -> None:
    """Any number of channels C; ibuf[:, C] holds the last-update times, fbuf[:, :C] (same memory) the states."""
    c_n = inv_tau_ns.size
    dt = np.empty(BLOCK)
    q = np.empty((c_n, BLOCK))
    bits = np.empty((c_n, BLOCK), dtype=np.int64)
    pow2 = bits.view(np.float64)
    for s in range(0, t_ns.size, BLOCK):
        n = min(BLOCK, t_ns.size - s)
        for i in range(n):  # (a) intervals since each pixel's last update; store the new times
            j = pix[s + i]
            t = t_ns[s + i]
            dt[i] = float(t - ibuf[j, c_n])
            ibuf[j, c_n] = t
        _decays(dt, n, inv_tau_ns, q, bits)  # (b) decay factors, vectorised
        for i in range(n):  # (c) decay, add alpha * p, in event order
            j = pix[s + i]
            p = 2.0 * pol[s + i] - 1.0  # branch-free: polarity is random, a branch would mispredict
            for c in range(c_n):
                fbuf[j, c] = fbuf[j, c] * (q[c, i] * pow2[c, i]) + alpha[c] * p


@nb.njit(cache=True, boundscheck=False, fastmath=True, nogil=True)
def _update3(t_ns: np.ndarray, pix: np.ndarray, pol: np.ndarray, ibuf: np.ndarray, fbuf: np.ndarray,
             inv_tau_ns: np.ndarray, alpha: np.ndarray) -> None:
    """`_update` for C = 3 with the channel loop unrolled (about 1.25x faster; same arithmetic)."""
    dt = np.empty(BLOCK)
    q = np.empty((3, BLOCK))
    bits = np.empty((3, BLOCK), dtype=np.int64)
    pow2 = bits.view(np.float64)
    a0, a1, a2 = alpha[0], alpha[1], alpha[2]
    for s in range(0, t_ns.size, BLOCK):
        n = min(BLOCK, t_ns.size - s)
        for i in range(n):
            j = pix[s + i]
            t = t_ns[s + i]
            dt[i] = float(t - ibuf[j, 3])
            ibuf[j, 3] = t
        _decays(dt, n, inv_tau_ns, q, bits)
        for i in range(n):
            j = pix[s + i]
            p = 2.0 * pol[s + i] - 1.0
            fbuf[j, 0] = fbuf[j, 0] * (q[0, i] * pow2[0, i]) + a0 * p
            fbuf[j, 1] = fbuf[j, 1] * (q[1, i] * pow2[1, i]) + a1 * p
            fbuf[j, 2] = fbuf[j, 2] * (q[2, i] * pow2[2, i]) + a2 * p


@nb.njit(cache=True, boundscheck=False, fastmath=True, nogil=True)
def _readout(t_q: int, ibuf: np.ndarray, fbuf: np.ndarray, inv_tau_ns: np.ndarray, out: np.ndarray) -> None:
    """out (C, P) float64 = every pixel's state decayed from its last update to t_q (vectorised per channel)."""
    c_n = inv_tau_ns.size
    n_pix = fbuf.shape[0]
    dt = np.empty(n_pix)
    for j in range(n_pix):
        dt[j] = float(t_q - ibuf[j, c_n])
    bits = np.empty(n_pix, dtype=np.int64)
    pow2 = bits.view(np.float64)
    for c in range(c_n):
        it = inv_tau_ns[c]
        for j in range(n_pix):
            qq, m = _exp_neg_poly(min(dt[j] * it, MAX_DECAY_ARG))
            out[c, j] = fbuf[j, c] * qq
            bits[j] = (1023 - m) << 52
        for j in range(n_pix):
            out[c, j] *= pow2[j]


@nb.njit(cache=True, inline="always", fastmath=True)
def _tone_value(v: float, g: float, k: float) -> float:
    """sign(v) |v|**g * k, clipped to +-F16_MAX (|v| above the caller's zero threshold); sqrt when g = 0.5."""
    av = abs(v)
    a = (math.sqrt(av) if g == 0.5 else av**g) * k
    a = min(a, F16_MAX)
    return a if v > 0 else -a


@nb.njit(cache=True, boundscheck=False, fastmath=True, nogil=True)
def _tone(z: np.ndarray, gamma: np.ndarray, inv_norm: np.ndarray, out: np.ndarray) -> int:
    """out (C, P) float32 = sign(z) |z|**gamma_c / norm_c, clipped to +-65504. Returns the clipped count.

    Values whose result is below 2**-25 (half float16's smallest subnormal: they round to 0 in float16) are set
    to 0 without the power (exact after the float16 rounding; most pixels of a frame are such decayed ones).
    """
    clipped = 0
    for c in range(z.shape[0]):
        g, k = gamma[c], inv_norm[c]
        tiny = (2.0 ** -25 / k) ** (1.0 / g)
        big = (F16_MAX / k) ** (1.0 / g)
        for j in range(z.shape[1]):
            v = z[c, j]
            if abs(v) < tiny:
                out[c, j] = 0
                continue
            clipped += abs(v) > big
            out[c, j] = _tone_value(v, g, k)
    return clipped


def exp_neg(y: np.ndarray) -> np.ndarray:
    """The bank's exp(-y) on an array (y >= 0), for tests."""
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    q = np.empty((1, y.size))
    bits = np.empty((1, y.size), dtype=np.int64)
    _decays(y, y.size, np.ones(1), q, bits)
    return (q * bits.view(np.float64))[0]


class FilterBank:
    """Streaming leaky-integrator bank over `n_pixels` pixels (see the module docstring).

    tau_ns: (C,) time constants (ns); alpha: (C,) impulse gains. `update` takes events in non-decreasing time
    order (across calls); `readout(t_q)` requires t_q >= the last event time fed.
    """

    def __init__(self, n_pixels: int, tau_ns: np.ndarray | tuple[float, ...], alpha: np.ndarray | tuple[float, ...],
                 t_start_ns: int = NEVER_NS) -> None:
        tau = np.asarray(tau_ns, dtype=np.float64)
        self.inv_tau_ns = 1.0 / tau
        self.alpha = np.asarray(alpha, dtype=np.float64)
        if self.alpha.shape != tau.shape:
            raise ValueError(f"alpha {self.alpha.shape} and tau {tau.shape} must have one value per channel")
        self.channels = tau.size
        self.n_pixels = int(n_pixels)
        self._ibuf = np.zeros((self.n_pixels, self.channels + 1), dtype=np.int64)
        self._ibuf[:, self.channels] = t_start_ns
        self._fbuf = self._ibuf.view(np.float64)
        self._fbuf[:, : self.channels] = 0.0

    @property
    def nbytes(self) -> int:
        """Bytes of state (bounded by the sensor size)."""
        return int(self._ibuf.nbytes)

    @property
    def t_last_ns(self) -> np.ndarray:
        """(P,) int64 time of each pixel's last update (a view)."""
        return self._ibuf[:, self.channels]

    def update(self, t_ns: np.ndarray, pix: np.ndarray, pol: np.ndarray) -> None:
        """Feed events: t_ns (N,) int64 main ns, pix (N,) linear pixel index in [0, P), pol (N,) uint8 (1 = ON)."""
        kernel = _update3 if self.channels == 3 else _update
        kernel(np.ascontiguousarray(t_ns, dtype=np.int64), np.ascontiguousarray(pix),
               np.ascontiguousarray(pol, dtype=np.uint8), self._ibuf, self._fbuf, self.inv_tau_ns, self.alpha)

    def readout(self, t_q_ns: int) -> np.ndarray:
        """(C, P) float64 bank state at t_q_ns (one decay step per pixel)."""
        out = np.empty((self.channels, self.n_pixels))
        _readout(int(t_q_ns), self._ibuf, self._fbuf, self.inv_tau_ns, out)
        return out


def tone_map_f32(z: np.ndarray, gamma: np.ndarray | tuple[float, ...],
                 norm: np.ndarray | tuple[float, ...]) -> tuple[np.ndarray, int]:
    """`tone_map` before its float16 cast (the preview uses it): ((C, ...) float32, clipped count)."""
    flat = np.ascontiguousarray(z, dtype=np.float64).reshape(z.shape[0], -1)
    out = np.empty(flat.shape, dtype=np.float32)  # numba has no float16 arrays
    clipped = _tone(flat, np.asarray(gamma, dtype=np.float64), 1.0 / np.asarray(norm, dtype=np.float64), out)
    return out.reshape(z.shape), int(clipped)


def tone_map(z: np.ndarray, gamma: np.ndarray | tuple[float, ...],
             norm: np.ndarray | tuple[float, ...]) -> tuple[np.ndarray, int]:
    """Gamma and normalisation of a (C, ...) float64 readout -> ((C, ...) float16, values clipped at 65504).

    Gamma is an odd power, ``sign(z) * |z| ** gamma_c`` (the paper gives only the coefficients; the signed bank
    needs a sign-preserving power, and this one keeps zero at zero). Normalisation divides by norm_c (the paper's
    "per-channel normalization with coefficients", read as the channel's scale). Computed in float64, rounded to
    float32, then to float16 (the double rounding moves ~5e-5 of the values by one float16 ulp).
    """
    out, clipped = tone_map_f32(z, gamma, norm)
    return out.astype(np.float16), clipped
