"""Parameters of the simulate stage (`params.yaml: simulate.<sequence>`, one entry per simulated sequence).

Kept free of heavy imports: `stages.simulate` (the stage declaration) imports this module, and the CLI builds
its options from these fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

PresetName = Literal["sync", "mini", "full"]


@dataclass(frozen=True)
class SimulateParams:
    """One simulated sequence.

    preset: what the recording holds (`stages.simulate.presets`: `sync` trigger-only streams, `mini` about 15 s
        at reduced resolutions, `full` the real rig's resolutions and rates).
    seed: seed of the world, the drive, the clocks and every noise source (same seed, same bytes).
    duration_s: seconds to record (None: the preset's); at least the drive model's minimum (8 s).
    faults: comma-separated faults to inject (`stages.simulate.faults.FAULT_NAMES`), "" for none.
    camera_pixels: render the cameras (`--camera-pixels/--no-camera-pixels`). False keeps every timing and
        metadata topic (FLIR meta, event trigger packets, IMU, GPS, CAN, Ouster time status and LiDAR packets) and
        leaves out the video topics, the CD events and the depth/flow truth: a full-resolution LiDAR + IMU
        recording for benchmarks (`stages.simulate.presets`). Ignored by `sync`, which renders nothing.
    """

    preset: PresetName
    seed: int
    duration_s: float | None = field(default=None, metadata={"cli": "--duration"})
    faults: str = ""
    camera_pixels: bool = True
