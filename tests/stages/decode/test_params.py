"""The decode stage's declaration and parameters: strict loading, defaults, and params reaching the code."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from pipeline.config import to_jsonable
from pipeline.errors import ConfigError
from pipeline.shards import DEFAULT_ROWS_PER_PART, open_shards
from pipeline.stage_contract import cli_option
from stages.decode import STAGE
from stages.decode.codecs.evt3 import Evt3Decoder
from stages.decode.params import DecodeParams
from stages.decode.stage import run

OS2 = "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.pcap"


def test_declaration() -> None:
    assert (STAGE.name, STAGE.output, STAGE.params_type) == ("decode", "decoded", DecodeParams)
    assert [(i.name, i.source, i.subpath, i.required) for i in STAGE.inputs] == [
        ("bag", "raw", "bag", True), ("rig", "raw", "rig", False), ("metadata", None, "", False)]
    assert STAGE.sources == ("raw",) and STAGE.default_params() == DecodeParams()
    options = {cli_option(f) for f in STAGE.cli_fields()}
    assert {"--strict", "--reorder-window-ns", "--ouster-soft-id-check", "--default-video-rate-hz"} <= options
    assert "--part-bytes" not in options  # buffer sizes are params.yaml-only


def test_params_load_strictly_and_round_trip() -> None:
    params = DecodeParams()
    assert params.rows_per_part == DEFAULT_ROWS_PER_PART
    assert STAGE.params_from(to_jsonable(params), "test") == params  # every field type is one config supports
    changed = STAGE.params_from({"strict": True, "gap_factor": 2, "reorder_window_ns": 10}, "test")
    assert (changed.strict, changed.gap_factor, changed.reorder_window_ns) == (True, 2.0, 10)
    with pytest.raises(ConfigError, match="unknown key 'window_ns'"):
        STAGE.params_from({"window_ns": 1}, "test")
    with pytest.raises(ConfigError, match="reorder_window_ns"):
        STAGE.params_from({"reorder_window_ns": "1s"}, "test")


def test_evt3_params_reach_the_decoder() -> None:
    dec = Evt3Decoder(64, 48, relock_behind_ticks=100)
    assert dec.relock_behind_ticks == 100 and Evt3Decoder(64, 48).relock_behind_ticks == 256
    with pytest.raises(ValueError, match="relock_behind_ticks"):
        Evt3Decoder(64, 48, relock_behind_ticks=4096)


def test_missing_inputs_name_their_option(tmp_path: Path) -> None:
    bag = tmp_path / "x.pcap"
    bag.write_bytes(b"")
    with pytest.raises(ConfigError, match=r"^--metadata .*nope\.json: no such file"):
        run(DecodeParams(), {"bag": bag, "rig": None, "metadata": tmp_path / "nope.json"}, tmp_path / "out")
    with pytest.raises(ConfigError, match="--bag is required"):
        run(DecodeParams(), {"bag": None, "rig": None, "metadata": None}, tmp_path / "out")
    with pytest.raises(ConfigError, match=r"--rig .*: no such file or directory"):
        run(DecodeParams(), {"bag": bag, "rig": tmp_path / "no_rig", "metadata": None}, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_params_are_recorded_and_used(fixtures_dir: Path, tmp_path: Path) -> None:
    params = DecodeParams(lidar_compress_npz=True)
    assert run(params, {"bag": fixtures_dir / OS2, "rig": None, "metadata": None}, tmp_path / "out") == 0
    shards = open_shards(tmp_path / "out", stage="decode")
    recorded = shards.manifest["params"]
    assert recorded == to_jsonable(params) | {"bag": str(fixtures_dir / OS2), "rig": None, "metadata": None}
    with zipfile.ZipFile(tmp_path / "out" / "lidar" / "scans" / "scan_000000.npz") as npz:
        assert {i.compress_type for i in npz.infolist()} == {zipfile.ZIP_DEFLATED}
