"""events: each event camera's CD stream -> the paper's filter-bank frames at the sample times.

Layout: `stage` (the entry point `run` and the manifest), `camera_run` (one camera's chunked pass), `rectify`
(plumb_bob inverse, stereo rectification, the per-pixel table), `denoise` (background-activity filter),
`filter_bank` (the leaky-integrator bank and tone mapping, numba), `readout` (sample times), `noise_truth`
(denoise scoring on simulator truth), `frame_store` (NPZ shards + frames table), `preview` (MP4 and QA figure),
`params` (`EventsParams`), and `api`, the only module other stages import to read the output.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.events.params import EventsParams

STAGE = Stage(
    name="events",
    summary="Denoise, rectify and filter each event camera's events into leaky-integrator frames at sample times.",
    params_type=EventsParams,
    inputs=(
        StageInput("decoded", "the decode stage's output (the CD events)", "decoded"),
        StageInput("synced", "the clock_sync stage's output (clocks, frame tables, LiDAR scan times)", "synced"),
        StageInput("rig", "rig bundle directory (camera calibration)", "raw", "rig"),
        StageInput("truth", "simulator truth (denoise accuracy in the manifest)", "raw", "truth", required=False),
    ),
    output="events",
    run=lazy_run("stages.events.stage"),
)

__all__ = ["STAGE", "EventsParams"]
