"""The filter bank and the denoiser on real events: the EVT3 fixture (1280x720 Prophesee sensor, 82,469 CD
events over 0.84 s, ../shared/fixtures/evt3_ros2_db3_hd_trigger), decoded by the decode stage into tmp.
Times are the sensor's (t_us * 1000): the bank needs only differences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.units import NS_PER_MS, NS_PER_US
from stages.decode.api import iter_cd_events
from stages.decode.params import DecodeParams
from stages.events.denoise import BackgroundActivityFilter
from stages.events.filter_bank import FilterBank

W, H = 1280, 720
TAU_NS = np.array([8.0, 18.0, 44.0]) * NS_PER_MS
ALPHA = np.array([0.0247, 0.01105, 0.00454])


@pytest.fixture(scope="module")
def real_events(fixtures_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    from stages.decode.stage import run

    out = tmp_path_factory.mktemp("evt3") / "decoded"
    bag = fixtures_dir / "evt3_ros2_db3_hd_trigger"
    assert run(DecodeParams(), {"bag": bag, "rig": None, "metadata": None}, out) == 0
    cols: dict[str, list[np.ndarray]] = {"t_us": [], "x": [], "y": [], "p": []}
    for batch in iter_cd_events(out, "event_camera.events"):
        for c in cols:
            cols[c].append(batch.column(c).to_numpy())
    ev = {c: np.concatenate(v) for c, v in cols.items()}
    assert ev["t_us"].size == 82_469  # the fixture's reference count
    return ev


def test_bank_equals_closed_form_on_real_events(real_events: dict[str, np.ndarray]) -> None:
    t = real_events["t_us"] * NS_PER_US
    pix = real_events["y"].astype(np.int32) * W + real_events["x"].astype(np.int32)
    pol = real_events["p"]
    bank = FilterBank(W * H, TAU_NS, ALPHA)
    worst = plain = 0.0
    pos = 0
    for frac in (0.25, 0.5, 0.75, 1.0):
        q = int(t[0] + frac * (t[-1] - t[0]))
        end = int(np.searchsorted(t, q, side="right"))
        for s in range(pos, end, 10_000):  # packet-sized chunks
            bank.update(t[s:min(s + 10_000, end)], pix[s:min(s + 10_000, end)], pol[s:min(s + 10_000, end)])
        pos = end
        z = bank.readout(q)
        dt = (q - t[:end]).astype(np.float64)
        sign = np.where(pol[:end] > 0, 1.0, -1.0)
        for c in range(3):
            w = ALPHA[c] * np.exp(-dt / TAU_NS[c])
            ref = np.bincount(pix[:end], weights=w * sign, minlength=W * H)
            mag = np.bincount(pix[:end], weights=w, minlength=W * H)
            ok = mag > 0
            worst = max(worst, float(np.max(np.abs(z[c][ok] - ref[ok]) / mag[ok])))
            big = np.abs(ref) > 1e-3 * ALPHA[c]  # pixels whose signed sum did not cancel
            plain = max(plain, float(np.max(np.abs(z[c][big] - ref[big]) / np.abs(ref[big]))))
            assert np.all(z[c][~ok] == 0)
    assert worst < 1e-9 and plain < 1e-6  # the bound: 1e-6 relative (measured ~1e-13)


def test_denoiser_on_real_events_removes_a_plausible_share(real_events: dict[str, np.ndarray]) -> None:
    t = real_events["t_us"] * NS_PER_US
    pix = real_events["y"].astype(np.int32) * W + real_events["x"].astype(np.int32)
    keep = BackgroundActivityFilter(W, H)(t, pix)
    # a sparse HD stream (82k events / 0.84 s over 0.9 Mpx, a near-static scene): almost every event is
    # isolated at 3x3 / 1 ms (measured: 0.4 % kept); a filter that kept them, or supported itself, would fail
    assert 0.001 < keep.mean() < 0.02
    half = t.size // 2
    f = BackgroundActivityFilter(W, H)
    np.testing.assert_array_equal(np.concatenate([f(t[:half], pix[:half]), f(t[half:], pix[half:])]), keep)
