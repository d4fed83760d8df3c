"""The events stage declaration and its parameters (the paper's constants as defaults)."""

from __future__ import annotations

import pytest

from pipeline.errors import ConfigError
from stages.events import STAGE
from stages.events.params import EventsParams, check_params


def test_defaults_are_the_papers_values() -> None:
    p = STAGE.default_params()
    assert p == EventsParams()
    assert p.tau_ms == (8.0, 18.0, 44.0) and p.alpha == (0.0247, 0.01105, 0.00454)
    assert p.gamma == (0.4, 0.5, 0.6) and p.norm == (0.5289, 0.3912, 0.2587)
    assert p.denoise_window_px == 3 and p.denoise_window_ns == 1_000_000 and p.readout == "lidar"
    check_params(p)


def test_declaration() -> None:
    assert STAGE.name == "events" and STAGE.command == "events" and STAGE.output == "events"
    assert STAGE.sources == ("decoded", "synced", "raw")
    assert [i.name for i in STAGE.inputs if i.required] == ["decoded", "synced", "rig"]
    cli = {f.name for f in STAGE.cli_fields()}
    assert {"readout", "rate_hz", "denoise", "rectify", "strict"} <= cli and "batch_rows" not in cli


def test_params_from_yaml_and_bad_values() -> None:
    p = STAGE.params_from({"tau_ms": [5, 50], "alpha": [0.1, 0.01], "gamma": [1, 1], "norm": [1, 1],
                           "readout": "rate", "rate_hz": 20}, "params.yaml: section 'events'")
    assert p.tau_ms == (5.0, 50.0) and p.channels == 2
    check_params(p)
    with pytest.raises(ConfigError, match="unknown key 'tau'"):
        STAGE.params_from({"tau": [1]}, "params.yaml: section 'events'")
    with pytest.raises(ConfigError, match="alpha has 3 values but tau_ms has 2"):
        check_params(EventsParams(tau_ms=(1.0, 2.0)))
    with pytest.raises(ConfigError, match="denoise_window_px must be an odd"):
        check_params(EventsParams(denoise_window_px=4))
