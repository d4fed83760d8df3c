"""A sensor's clock fit as the Parquet table `clock/<sensor>` (CLOCK_PULSES), and back.

One row per assigned pulse, sorted by device time: the pulse's device and main time, the smoothed offset and
skew with their variances, the forward innovation and its variance, the residual of the smoothed map, and the
gate flag. The references of the state (`kalman.ClockFit.t_dev_ref_ns`, `t_ref_ns`) are the first row's
`t_dev_ns` and `t_ns`, so `load_clock` rebuilds exactly the fit the stage mapped with.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import ShardError
from pipeline.shards import ShardSet, ShardWriter
from schemas.shards import CLOCK_PULSES
from schemas.units import NS_PER_S
from stages.clock_sync.kalman import ClockFit
from stages.clock_sync.main_clock import MainClock

CLOCK_STREAM = "clock"
MAX_EXTRAPOLATION_PARAM = "max_extrapolation_s"


def clock_stream(sensor: str) -> str:
    """Stream name of a sensor's clock table."""
    return f"{CLOCK_STREAM}/{sensor}"


def write_clock(shards: ShardWriter, sensor: str, fit: ClockFit) -> None:
    """Write `fit` as `clock/<sensor>`."""
    resid = fit.t_ns - fit.fitted_pulse_times()
    shards.table(clock_stream(sensor), CLOCK_PULSES).append({
        "t_dev_ns": fit.t_dev_ns, "t_ns": fit.t_ns, "second": np.floor_divide(fit.t_ns, NS_PER_S),
        "offset_s": fit.offset_s, "skew": fit.skew, "offset_var_s2": fit.offset_var_s2, "skew_var": fit.skew_var,
        "innovation_s": fit.innovation_s, "innovation_var_s2": fit.innovation_var_s2, "residual_ns": resid,
        "rejected": fit.rejected,
    })


def load_clock(shards: ShardSet, sensor: str) -> ClockFit:
    """The ClockFit of `sensor` from a clock_sync output (ShardError when the sensor was not synced)."""
    stream = clock_stream(sensor)
    if stream not in shards.streams:
        synced = sorted(s.split("/", 1)[1] for s in shards.streams if s.startswith(f"{CLOCK_STREAM}/"))
        raise ShardError(
            f"{shards.directory}: no clock for sensor {sensor!r} (synced: {synced}); see clock_report.json "
            "for why it was not synced"
        )
    t = shards.read_table(stream)
    col = {name: t.column(name).to_numpy() for name in CLOCK_PULSES.names}
    return ClockFit(
        t_dev_ns=col["t_dev_ns"], t_ns=col["t_ns"], offset_s=col["offset_s"], skew=col["skew"],
        offset_var_s2=col["offset_var_s2"], skew_var=col["skew_var"], innovation_s=col["innovation_s"],
        innovation_var_s2=col["innovation_var_s2"], rejected=col["rejected"],
        t_dev_ref_ns=int(col["t_dev_ns"][0]), t_ref_ns=int(col["t_ns"][0]),
    )


def main_clock(shards: ShardSet, sensor: str) -> MainClock:
    """The MainClock of `sensor` in a clock_sync output: its fit and the stage's extrapolation bound."""
    bound_s = float(shards.manifest["params"][MAX_EXTRAPOLATION_PARAM])
    return MainClock(sensor, load_clock(shards, sensor), int(round(bound_s * NS_PER_S)))
