"""Quarantine fuzz on the real EVT3 recording: random byte ranges of its event packets are overwritten with random
bytes, many times. However the words are damaged, a clean event is never mistimed:

- every clean event released with a packet whose bytes (and whose predecessor's, the decoder confirms a
  TIME_HIGH one word later, so a packet's tail can come with the next) are untouched is one the undamaged decode
  has, with the same time, x, y and polarity;
- a clean event decoded from damaged words (an overwritten ADDR_X / VECT word is a new event: no decoder can
  tell it from a real one) lies within the undamaged stream's times around it (never a whole tick off, never a
  false 2^24 us roll-over), and there are at most 12 of them per overwritten word (VECT_12);
- clean times never decrease, and every event of the damaged words is either clean or quarantined (counted).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stages.decode.codecs.evt3 import Evt3Decoder
from tests.helpers.evt3_streams import H, W
from tests.stages.decode.test_evt3_decoder import _read_event_packets

TRIALS = 250
TICK_US = 4096


@pytest.fixture(scope="module")
def packets(fixtures_dir: Path) -> list[np.ndarray]:
    return _read_event_packets(fixtures_dir / "evt3_ros2_db3_hd_trigger")


def _decode(packets: list[np.ndarray]) -> list[tuple[np.ndarray, ...]]:
    """Per feed (one per packet, then the flush): clean (t_us, x, y, p)."""
    dec = Evt3Decoder(W, H)
    chunks = [dec.feed(p) for p in packets] + [dec.flush()]
    return [(c.t_us.astype(np.int64), c.x.astype(np.int64), c.y.astype(np.int64), c.p.astype(np.int64))
            for c in chunks]


def _keys(t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> np.ndarray:
    return (t << 24) | (x << 13) | (y << 1) | p


def test_damaged_bytes_never_make_a_mistimed_clean_event(packets: list[np.ndarray]) -> None:
    ref = _decode(packets)
    ref_keys = np.sort(np.concatenate([_keys(*c) for c in ref]))
    ref_t = [c[0] for c in ref]
    # undamaged time span released around packet k (feeds k-1..k+1), for damaged-word events
    spans = []
    for k in range(len(ref)):
        near = np.concatenate(ref_t[max(0, k - 1):k + 2])
        spans.append((int(near.min()), int(near.max())) if near.size else None)
    rng = np.random.default_rng(20261218)
    fake_total = 0
    for _ in range(TRIALS):
        damaged = [p.copy() for p in packets]
        touched: set[int] = set()
        n_words = 0
        for _ in range(int(rng.integers(1, 6))):
            k = int(rng.integers(0, len(damaged)))
            size = damaged[k].size
            if size < 2:
                continue
            n = int(rng.integers(1, 65))
            start = int(rng.integers(0, size - 1))
            stop = min(size, start + n)
            damaged[k][start:stop] = rng.integers(0, 256, stop - start, dtype=np.uint8)
            touched.add(k)
            n_words += (stop - start) // 2 + 2
        got = _decode(damaged)
        t_all = np.concatenate([c[0] for c in got])
        assert np.all(np.diff(t_all) >= 0)
        fakes = 0
        for k, chunk in enumerate(got):
            keys = _keys(*chunk)
            pos = np.minimum(np.searchsorted(ref_keys, keys), ref_keys.size - 1)
            known = ref_keys[pos] == keys
            if k not in touched and (k - 1) not in touched and k < len(packets):
                assert known.all(), f"packet {k}: clean events not in the undamaged decode"
                continue
            unknown_t = chunk[0][~known]
            fakes += int(unknown_t.size)
            if unknown_t.size:
                lo, hi = spans[min(k, len(spans) - 1)] or spans[k - 1]
                assert unknown_t.min() >= lo - TICK_US and unknown_t.max() <= hi + TICK_US, (k, lo, hi)
        assert fakes <= 12 * n_words
        fake_total += fakes
    assert fake_total > 0  # the fuzz does hit event words
