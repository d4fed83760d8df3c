"""decode: a rig recording (bag or Ouster pcap) -> raw shards in device clocks, one directory per stream.

Layout: `stage` (the entry point `run` and the manifest), `dispatcher` (the one pass over a bag's messages),
`router` (which topic goes to which stream), `reorder` (sensor order from record order), `codecs/` (the
formats: EVT3, Ouster packets and pcap, HEVC, CAN/DBC), `writers/` (one stream writer per message kind, sharing
`writers.protocol`), `params` (`DecodeParams`), and `api`, the only module other stages import to read the
decode output.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.decode.params import DecodeParams

STAGE = Stage(
    name="decode",
    summary="Decode a recording into device-clock shards, one directory per stream.",
    params_type=DecodeParams,
    inputs=(
        StageInput("bag", "rosbag2 directory, .mcap, ROS 1 .bag, or Ouster .pcap", "raw", "bag"),
        StageInput("rig", "rig bundle directory (rig.yaml)", "raw", "rig", required=False),
        StageInput("metadata", "Ouster metadata JSON (default: the bag's own */metadata topic, else the rig's "
                   "file; for a .pcap the .json beside it)", required=False),
    ),
    output="decoded",
    run=lazy_run("stages.decode.stage"),
)

__all__ = ["STAGE", "DecodeParams"]
