"""GNSS (`/ublox_gps_node/fix`, 5 Hz) and vehicle CAN (`/from_can_bus`) publishers; both have no hardware sync.

GNSS fixes of the roof antenna (`rig_geometry.BODY_P_GNSS_ANTENNA_M`) are taken at whole 200 ms of main time plus
a fixed 37 ms receiver phase; the driver stamps the
header on arrival (host clock + latency) and the recorder adds a little more. CAN frames are periodic per message
(rates in `CAN_RATES_HZ`), encoded with cantools from the rig's DBC; socketcan stamps the header with the host
receive time, which is also the record time. Vehicle signals come from the true trajectory through a kinematic
bicycle model (wheelbase 2.70 m, steering ratio 15.8, track 1.60 m); `CHECKSUM` is the low byte of the sum of
the first seven data bytes and `COUNTER` cycles 0..15 per message (assumptions of our DBC, not Mazda's).
"""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.simulate.context import SimContext
from stages.simulate.gnss import STATUS_GBAS_FIX, simulate_fixes
from stages.simulate.messages import MessageFactory
from stages.simulate.rig_geometry import BODY_P_GNSS_ANTENNA_M

GPS_TOPIC = "/ublox_gps_node/fix"
CAN_TOPIC = "/from_can_bus"
GPS_PERIOD_NS = 200_000_000
GPS_PHASE_NS = 37_000_000
WHEELBASE_M, STEERING_RATIO, TRACK_M = 2.70, 15.8, 1.60
CAN_RATES_HZ = {"WHEEL_SPEEDS": 50.0, "STEER": 100.0, "ENGINE_DATA": 100.0, "BRAKE": 50.0, "GEAR": 10.0}
DBC_PATH = Path(__file__).resolve().parents[3] / "schemas" / "dbc" / "octosense_sim.dbc"

GPS_TRUTH = pa.schema([("t_ns", pa.int64()), ("recorded", pa.bool_()), ("east_m", pa.float64()),
                       ("north_m", pa.float64()), ("up_m", pa.float64()), ("latitude_deg", pa.float64()),
                       ("longitude_deg", pa.float64()), ("altitude_m", pa.float64())])


class GnssPublisher:
    """NavSatFix messages from noisy true positions."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory) -> None:
        self.ctx, self.msgs = ctx, msgs
        ctx.recorder.bag.add_topic(GPS_TOPIC, "sensor_msgs/msg/NavSatFix")
        self.truth = ctx.truth.table("truth/gps", GPS_TRUTH)

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Fixes at main times in [t0_ns, t1_ns)."""
        first = -(-(t0_ns - GPS_PHASE_NS) // GPS_PERIOD_NS)
        t_ns = GPS_PHASE_NS + np.arange(first, (t1_ns - GPS_PHASE_NS - 1) // GPS_PERIOD_NS + 1) * GPS_PERIOD_NS
        t_ns = t_ns[(t_ns >= t0_ns) & (t_ns < t1_ns)].astype(np.int64)
        if t_ns.size == 0:
            return
        world_T_body = self.ctx.trajectory.world_T_body(t_ns)
        antenna_world_m = world_T_body[:, :3, :3] @ BODY_P_GNSS_ANTENNA_M + world_T_body[:, :3, 3]
        fixes = simulate_fixes(antenna_world_m, t_ns, self.ctx.rng("gps/noise"))
        stamp_ns = self.ctx.record_ns(t_ns, "gps")
        keep = self.ctx.faults.keep_mask(GPS_TOPIC, t_ns.size)
        for i in np.flatnonzero(keep):
            msg = self.msgs.navsatfix(self.msgs.header(int(stamp_ns[i]), "gps"), fixes.lla[i],
                                      fixes.covariance_diag_m2, STATUS_GBAS_FIX)
            self.ctx.recorder.add(GPS_TOPIC, int(stamp_ns[i]) + 200_000, msg)
        if not keep.all():
            self.ctx.faults.note("dropped_messages", **{GPS_TOPIC: t_ns[~keep].tolist()})
        self.truth.append({"t_ns": t_ns, "recorded": keep, "east_m": fixes.enu_true_m[:, 0],
                           "north_m": fixes.enu_true_m[:, 1], "up_m": fixes.enu_true_m[:, 2],
                           "latitude_deg": fixes.lla[:, 0], "longitude_deg": fixes.lla[:, 1],
                           "altitude_m": fixes.lla[:, 2]})


def vehicle_signals(ctx: SimContext, t_ns: np.ndarray) -> dict[str, np.ndarray]:
    """True vehicle state at main times `t_ns` (N,), in the DBC's units."""
    traj = ctx.trajectory
    v = traj.speed_mps(t_ns)
    yaw_rate = traj.yaw_rate_radps(t_ns)
    accel = traj.acceleration_world_mps2(t_ns)
    velocity = traj.velocity_world_mps(t_ns)
    heading = np.arctan2(velocity[:, 1], velocity[:, 0])
    a_long = accel[:, 0] * np.cos(heading) + accel[:, 1] * np.sin(heading)
    a_lat = -accel[:, 0] * np.sin(heading) + accel[:, 1] * np.cos(heading)
    wheel_rad = np.arctan(WHEELBASE_M * yaw_rate / np.maximum(v, 0.5))
    steer_deg = np.degrees(wheel_rad) * STEERING_RATIO
    dt = 0.01
    steer_next = np.degrees(np.arctan(WHEELBASE_M * traj.yaw_rate_radps(t_ns + int(dt * NS_PER_S))
                                      / np.maximum(traj.speed_mps(t_ns + int(dt * NS_PER_S)), 0.5))) * STEERING_RATIO
    kph = v * 3.6
    half = yaw_rate * TRACK_M / 2 * 3.6
    return {
        "WHEEL_SPEEDS.FL": kph - half, "WHEEL_SPEEDS.FR": kph + half,
        "WHEEL_SPEEDS.RL": kph - half, "WHEEL_SPEEDS.RR": kph + half,
        "STEER.STEER_ANGLE": steer_deg, "STEER.STEER_ANGLE_RATE": (steer_next - steer_deg) / dt,
        "ENGINE_DATA.RPM": 750.0 + kph * 35.0, "ENGINE_DATA.SPEED": kph,
        "ENGINE_DATA.PEDAL_GAS": np.clip(a_long * 20.0, 0.0, 100.0),
        "BRAKE.BRAKE_PRESSURE": np.clip(-a_long * 12.0, 0.0, 400.0),
        "BRAKE.BRAKE_ON": ((a_long < -0.3) | (v < 0.2)).astype(np.float64),
        "BRAKE.VEHICLE_ACC_X": a_long, "BRAKE.VEHICLE_ACC_Y": a_lat,
        "GEAR.GEAR": np.where(v < 0.2, 1.0, 4.0),
    }


class CanPublisher:
    """can_msgs/Frame messages of the DBC's messages at their rates."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory, dbc_path: Path = DBC_PATH) -> None:
        self.ctx, self.msgs = ctx, msgs
        db = cantools.database.load_file(str(dbc_path))
        if not isinstance(db, cantools.database.can.Database):
            raise ValueError(f"{dbc_path}: not a CAN database (DBC); the simulator's vehicle bus needs one")
        self.db = db
        ctx.recorder.bag.add_topic(CAN_TOPIC, "can_msgs/msg/Frame")
        self.counters = dict.fromkeys(CAN_RATES_HZ, 0)
        self.phase_ns = {name: int(ctx.rng("can/phase").integers(0, int(NS_PER_S / hz))) for name, hz in
                         CAN_RATES_HZ.items()}
        names = ["t_ns", "frame_id"] + [f"{m}.{s.name}" for m in CAN_RATES_HZ
                                        for s in self.db.get_message_by_name(m).signals]
        self.columns = names
        self.truth = ctx.truth.table("truth/can", pa.schema([("t_ns", pa.int64()), ("frame_id", pa.uint32())]
                                                            + [(n, pa.float64()) for n in names[2:]]))

    def _frame_times(self, t0_ns: int, t1_ns: int) -> dict[str, np.ndarray]:
        """Per message, the main times of its frames in [t0_ns, t1_ns)."""
        out = {}
        for name, hz in CAN_RATES_HZ.items():
            period, phase = round(NS_PER_S / hz), self.phase_ns[name]
            k0 = -(-(t0_ns - phase) // period)
            out[name] = (phase + np.arange(k0, (t1_ns - 1 - phase) // period + 1) * period).astype(np.int64)
        return out

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Frames with main times in [t0_ns, t1_ns); one bus, so record times follow bus order."""
        times = self._frame_times(t0_ns, t1_ns)
        all_t = np.concatenate(list(times.values()))
        if all_t.size == 0:
            return
        order = np.argsort(all_t, kind="stable")
        record_sorted = self.ctx.record_ns(all_t[order], "can")
        record_all = np.empty_like(record_sorted)
        record_all[order] = record_sorted
        rows: dict[str, list] = {n: [] for n in self.columns}
        start = 0
        for name, t_ns in times.items():
            record = record_all[start:start + t_ns.size]
            start += t_ns.size
            if t_ns.size == 0:
                continue
            msg_def = self.db.get_message_by_name(name)
            signals = vehicle_signals(self.ctx, t_ns)
            for i, t in enumerate(t_ns):
                values: dict[str, int | float] = {}
                for sig in msg_def.signals:
                    if sig.name == "COUNTER":
                        values[sig.name] = self.counters[name] % 16
                    elif sig.name == "CHECKSUM":
                        values[sig.name] = 0
                    else:
                        values[sig.name] = float(np.clip(signals[f"{name}.{sig.name}"][i], sig.minimum, sig.maximum))
                data = bytearray(msg_def.encode(values, strict=True))
                if "CHECKSUM" in values:
                    values["CHECKSUM"] = sum(data[:7]) & 0xFF
                    data = bytearray(msg_def.encode(values, strict=True))
                self.counters[name] += 1
                header = self.msgs.header(int(record[i]), "can0")
                self.ctx.recorder.add(CAN_TOPIC, int(record[i]), self.msgs.can_frame(header, msg_def.frame_id,
                                                                                      bytes(data)))
                rows["t_ns"].append(int(t))
                rows["frame_id"].append(msg_def.frame_id)
                for col in self.columns[2:]:
                    m, sig_name = col.split(".", 1)
                    rows[col].append(float(values[sig_name]) if m == name else np.nan)
        self.truth.append(rows)
