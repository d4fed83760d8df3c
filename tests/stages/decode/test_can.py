"""CAN: lenient DBC loading (opendbc Mazda, synthetic broken DBCs), wide-table decoding, the simulator DBC."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest

from stages.decode.codecs.can import CAN_EFF_FLAG, CanSignalDecoder, DbcLoadError, load_dbc_lenient

SIM_DBC = Path(__file__).resolve().parents[3] / "schemas" / "dbc" / "octosense_sim.dbc"
MAZDA = "opendbc_mazda_2017/mazda_2017.dbc"


def frames_of(
    msg: cantools.database.can.Message, rows: list[dict[str, float]], strict: bool = True
) -> np.ndarray:
    """cantools-encoded payloads, (len(rows), 8) uint8."""
    return np.array([list(msg.encode(r, strict=strict)) for r in rows], dtype=np.uint8).reshape(-1, 8)


# -------------------------------------------------------------------- Mazda
@pytest.fixture(scope="module")
def mazda(fixtures_dir: Path):
    path = fixtures_dir / MAZDA
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError):
        cantools.database.load_file(path, strict=False)  # the fixture really is malformed
    return load_dbc_lenient(path)


def test_mazda_dbc_loads_with_a_warning_per_repaired_line(mazda) -> None:
    db, warnings = mazda
    renamed = {(w.line, w.message.split("'")[1]) for w in warnings if w.kind == "renamed_identifier"}
    assert renamed == {
        (273, "2017_5"),
        (604, "2017_1"),
        (606, "2017_2"),
        (608, "2017_3"),
        (614, "2017_6"),
        (617, "2017_7"),
        (620, "2017_8"),
        (572, "5_SEC_DISABLE_TIMER"),
    }
    assert all("starts with a digit" in w.message for w in warnings if w.kind == "renamed_identifier")
    terminators = [w for w in warnings if w.kind == "added_terminator"]
    assert [w.line for w in terminators] == [790, 791] and all("VAL_" in w.message for w in terminators)
    assert not [w for w in warnings if w.kind == "dropped_line"]
    assert {w.message.split()[1] for w in warnings if w.kind == "not_strict"} == {"HVAC:", "CRZ_CTRL:"}
    assert len(db.messages) == 102
    assert sum(len(m.signals) for m in db.messages) == 515
    assert db.get_message_by_name("_2017_5").frame_id == 1275
    assert "_5_SEC_DISABLE_TIMER" in [s.name for s in db.get_message_by_name("CRZ_CTRL").signals]
    assert db.get_message_by_frame_id(1143).get_signal_by_name("LEFT_BS_STATUS").choices[1] == (
        "Object detected in left blindspot"
    )


def test_mazda_wheel_speeds_and_steer_round_trip(mazda) -> None:
    db, _ = mazda
    wheels, steer = db.get_message_by_frame_id(0x215), db.get_message_by_frame_id(0x082)
    assert (wheels.name, steer.name) == ("WHEEL_SPEEDS", "STEER")
    w_vals = {"FL": 12.34, "FR": 12.5, "RL": -3.21, "RR": 100.0}
    s_vals = {"STEER_ANGLE": -123.45, "CTR": 7, "CHKSUM_MAYBE": 200, "NEW_SIGNAL_5": 3, "NEW_SIGNAL_6": 9}
    # opendbc's [min|max] ranges are placeholders (RL: [0|15]), so encode without range checks
    data = np.vstack([frames_of(wheels, [w_vals], strict=False), frames_of(steer, [s_vals], strict=False)])
    dec = CanSignalDecoder(db)
    out = dec.decode(np.array([0x215, 0x082], np.uint32), data, np.array([8, 8], np.uint8))
    for name, v in w_vals.items():
        assert out[f"WHEEL_SPEEDS.{name}"][0] == pytest.approx(v, abs=0.005)
        assert np.isnan(out[f"WHEEL_SPEEDS.{name}"][1])
    for name, v in s_vals.items():
        assert out[f"STEER.{name}"][1] == pytest.approx(v, abs=0.025)
    assert dec.stats.frames_per_id == {0x215: 1, 0x082: 1} and dec.stats.decoded_frames == 2


# ------------------------------------------------------------ broken DBCs
BROKEN = """VERSION ""

BS_:

BU_: ECU

BO_ 100 GOOD: 8 ECU
 SG_ A : 0|8@1+ (1,0) [0|255] "" ECU

BO_ 200 3RD_MSG: 8 ECU
 SG_ 4WD_ACTIVE : 0|1@1+ (1,0) [0|1] "" ECU
 SG_ B : 8|8@1+ (0.5,0) [0|127.5] "" ECU

BO_ 300 ALSO_GOOD: 2 ECU
 SG_ C : 7|16@0- (0.1,0) [-3276.8|3276.7] "deg" ECU

CM_ BO_ 200 "3RD_MSG keeps its name inside comments"
CM_ SG_ 200 4WD_ACTIVE "the 4WD_ACTIVE flag";
THIS IS NOT DBC
VAL_ 200 4WD_ACTIVE 0 "off" 1 "on"
"""


def test_broken_dbc_is_repaired_and_bad_lines_dropped(tmp_path: Path) -> None:
    path = tmp_path / "broken.dbc"
    path.write_text(BROKEN)
    db, warnings = load_dbc_lenient(path)
    by_kind = {}
    for w in warnings:
        by_kind.setdefault(w.kind, []).append(w.line)
    assert sorted(by_kind["renamed_identifier"]) == [10, 11, 18, 20]  # definitions and references
    assert by_kind["added_terminator"] == [17, 20]
    assert by_kind["dropped_line"] == [19]
    assert "THIS IS NOT DBC" in next(w.message for w in warnings if w.kind == "dropped_line")
    assert sorted(m.name for m in db.messages) == ["ALSO_GOOD", "GOOD", "_3RD_MSG"]
    msg = db.get_message_by_name("_3RD_MSG")
    assert msg.comment == "3RD_MSG keeps its name inside comments"
    assert msg.get_signal_by_name("_4WD_ACTIVE").choices == {0: "off", 1: "on"}
    assert msg.get_signal_by_name("_4WD_ACTIVE").comment == "the 4WD_ACTIVE flag"


def test_unparseable_and_missing_dbc_raise_named_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.dbc"
    junk.write_text("hello\nworld\n")
    with pytest.raises(DbcLoadError, match=r"junk\.dbc"):
        load_dbc_lenient(junk)
    with pytest.raises(DbcLoadError, match=r"nope\.dbc"):
        load_dbc_lenient(tmp_path / "nope.dbc")
    empty = tmp_path / "empty.dbc"
    empty.write_text('VERSION ""\n\nBS_:\n\nBU_: ECU\n')
    with pytest.raises(DbcLoadError, match="no CAN message"):
        load_dbc_lenient(empty)


# ------------------------------------------------------------ simulator DBC
def test_sim_dbc_parses_strictly_as_is() -> None:
    db = cantools.database.load_file(SIM_DBC, strict=True)
    db2, warnings = load_dbc_lenient(SIM_DBC)
    assert warnings == []
    names = {m.name: m.frame_id for m in db.messages}
    assert names == {
        "BRAKE": 0x078,
        "STEER": 0x082,
        "ENGINE_DATA": 0x202,
        "WHEEL_SPEEDS": 0x215,
        "GEAR": 0x228,
    }
    assert {m.name for m in db2.messages} == set(names)
    orders = {s.byte_order for m in db.messages for s in m.signals}
    assert orders == {"big_endian", "little_endian"}
    steer = db.get_message_by_name("STEER").get_signal_by_name("STEER_ANGLE")
    assert (steer.scale, steer.is_signed, steer.unit) == (0.1, True, "deg")
    assert db.get_message_by_name("WHEEL_SPEEDS").get_signal_by_name("FL").scale == 0.01
    assert db.get_message_by_name("BRAKE").get_signal_by_name("BRAKE_ON").length == 1
    assert db.get_message_by_name("STEER").cycle_time == 10


def test_sim_dbc_random_values_round_trip_through_the_decoder() -> None:
    db = cantools.database.load_file(SIM_DBC, strict=True)
    rng = np.random.default_rng(7)
    ids, data, truth = [], [], []
    for msg in db.messages:
        for _ in range(300):
            row = {s.name: rng.uniform(s.minimum, s.maximum) for s in msg.signals}
            row = {k: (round(v) if msg.get_signal_by_name(k).scale == 1 else v) for k, v in row.items()}
            ids.append(msg.frame_id)
            data.append(list(msg.encode(row)))
            truth.append((msg, row))
    order = rng.permutation(len(ids))
    ids_a = np.array(ids, np.uint32)[order]
    data_a = np.array(data, np.uint8)[order]
    truth = [truth[i] for i in order]
    # an unknown standard id, an unknown extended id, a STEER frame with dlc 4 (fails to decode)
    extra_ids = np.array([0x7FF, 0x1ABCDE | CAN_EFF_FLAG, 0x082], np.uint32)
    ids_a = np.concatenate([ids_a, extra_ids])
    data_a = np.vstack([data_a, np.zeros((3, 8), np.uint8)])
    dlc = np.full(ids_a.shape[0], 8, np.uint8)
    dlc[-1] = 4
    dec = CanSignalDecoder(db)
    out = dec.decode(ids_a, data_a, dlc, first_index=1000)
    n = len(truth)
    assert set(out) == {f"{m.name}.{s.name}" for m in db.messages for s in m.signals}
    for i, (msg, row) in enumerate(truth):
        for s in msg.signals:
            assert abs(out[f"{msg.name}.{s.name}"][i] - row[s.name]) <= s.scale / 2 + 1e-9
    for col, values in out.items():
        mine = np.array([m.name == col.split(".")[0] for m, _ in truth])
        assert np.all(np.isnan(values[:n][~mine])) and not np.any(np.isnan(values[:n][mine]))
        assert np.all(np.isnan(values[n:]))
    st = dec.stats
    assert st.frames == n + 3 and st.decoded_frames == n
    assert st.unknown_frames == 2 and st.unknown_ids == {0x7FF: 1, 0x1ABCDE | CAN_EFF_FLAG: 1}
    assert st.failed_frames == 1 and st.failed_indices == [1000 + n + 2]
    assert st.frames_per_id[0x082] == 301
    assert list(st.failed_reasons) and next(iter(st.failed_reasons)).startswith("STEER:")


def test_selected_messages_give_a_stable_schema() -> None:
    db = cantools.database.load_file(SIM_DBC, strict=True)
    dec = CanSignalDecoder(db, messages=["WHEEL_SPEEDS", "GEAR"])
    gear = db.get_message_by_name("GEAR")
    data = frames_of(gear, [{"GEAR": 4, "COUNTER": 1}, {"GEAR": 1, "COUNTER": 2}])
    out = dec.decode(np.array([0x228, 0x228], np.uint32), data, np.array([8, 8], np.uint8))
    assert set(out) == {
        "WHEEL_SPEEDS.FL",
        "WHEEL_SPEEDS.FR",
        "WHEEL_SPEEDS.RL",
        "WHEEL_SPEEDS.RR",
        "GEAR.GEAR",
        "GEAR.COUNTER",
    }
    assert list(out["GEAR.GEAR"]) == [4.0, 1.0]  # decode_choices=False: numbers, not "D"/"P"
    assert np.all(np.isnan(out["WHEEL_SPEEDS.FL"]))
    out = dec.decode(np.array([0x082], np.uint32), np.zeros((1, 8), np.uint8), np.array([8], np.uint8))
    assert set(out) == {
        "WHEEL_SPEEDS.FL",
        "WHEEL_SPEEDS.FR",
        "WHEEL_SPEEDS.RL",
        "WHEEL_SPEEDS.RR",
        "GEAR.GEAR",
        "GEAR.COUNTER",
    }
    assert dec.stats.not_selected_frames == 1
    with pytest.raises(ValueError, match="NOPE"):
        CanSignalDecoder(db, messages=["NOPE"])
