"""Parameters of the decode stage (`params.yaml: decode`, loaded strictly by `pipeline.config`).

Every tuning choice of the stage is a field here, with the value the stage has always used as its default, so
the defaults reproduce earlier outputs byte for byte. Facts of a format (EVT3 word codes, Ouster frame-id width,
SocketCAN flags, the ROS metadata message type) are not parameters and stay in the modules that read them.
Buffer sizes and listing limits are params.yaml-only (no CLI option): they change memory use and manifest
length, never decoded values. This module imports nothing heavy: the stage declaration (`stages.decode`) and
the CLI import it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from schemas.units import NS_PER_MS, NS_PER_S

_NO_CLI = {"cli": False}


@dataclass(frozen=True)
class DecodeParams:
    """decode parameters: units in the names, one docstring line per field saying what it tunes."""

    strict: bool = False
    """Exit 1 when input damage was found (skipped messages, truncation, missing rig topics); always recorded."""

    # --- the pass over the bag -------------------------------------------------------------------------------
    reorder_window_ns: int = 500 * NS_PER_MS
    """Record-time window (ns) within which a topic's messages are put back into sensor order."""
    reorder_max_messages: int = 4096
    """Messages held per topic for reordering before the oldest is released regardless of the window."""

    # --- per-topic bookkeeping (manifest) --------------------------------------------------------------------
    gap_factor: float = 1.5
    """A periodic stream's interval longer than this many periods is a gap (time-mode gap counting)."""
    gap_warmup_intervals: int = 64
    """Positive intervals whose median fixes a periodic stream's period before gaps are counted."""
    max_listed_per_topic: int = field(default=100, metadata=_NO_CLI)
    """Gaps, skipped-message indices and corrupt EVT3 spans listed per topic in the manifest (counts go on)."""
    max_decoder_indices: int = field(default=1000, metadata=_NO_CLI)
    """Packet / frame indices kept per list in the Ouster and CAN decoder stats (the counters go on)."""

    # --- event cameras (EVT3) ---------------------------------------------------------------------------------
    evt3_max_time_high_jumps: int = 4
    """Largest forward TIME_HIGH step (4096 us ticks) accepted as genuine; a larger one opens a corrupt span."""
    evt3_relock_words: int = 4
    """Consecutive agreeing TIME_HIGH words needed to re-lock the sensor time after a corrupt span."""
    evt3_relock_behind_ticks: int = 256
    """Re-lock waits while the TIME_HIGH value lies less than this many ticks (4096 us) behind the last good one."""

    # --- Ouster LiDAR -----------------------------------------------------------------------------------------
    ouster_soft_id_check: bool = False
    """Decode lidar packets whose init_id / serial differ from the metadata (counted either way)."""
    ouster_recent_frames: int = 8
    """Emitted frame ids remembered to tell a late packet from a frame-id restart."""
    lidar_compress_npz: bool = False
    """Deflate the scan NPZ members (smaller files, about 4x the decode time per scan)."""
    lidar_packet_log_times: int = field(default=1 << 14, metadata=_NO_CLI)
    """Record times remembered per packet until its scan is written (older ones become -1 in the scan index)."""
    pcap_fragment_timeout_ns: int = 2 * NS_PER_S
    """Capture-time span (ns) after which an incomplete fragmented IPv4 datagram of a pcap is abandoned."""
    pcap_max_pending_datagrams: int = field(default=4096, metadata=_NO_CLI)
    """Incomplete fragmented datagrams held at once while reading a pcap (the oldest are abandoned)."""

    # --- cameras (HEVC) ---------------------------------------------------------------------------------------
    default_video_rate_hz: int = 100
    """MP4 time base (1 / this, s) of remuxed video when no rig gives the camera trigger rate."""
    video_meta_join_window_ns: int = 2 * NS_PER_S
    """Record time (ns) a frame waits for its camera metadata message before it is written unmatched."""

    # --- CAN --------------------------------------------------------------------------------------------------
    can_block_frames: int = field(default=4096, metadata=_NO_CLI)
    """CAN frames written and signal-decoded per block."""

    # --- Parquet batching (memory only) -----------------------------------------------------------------------
    rows_per_part: int = field(default=1_000_000, metadata=_NO_CLI)
    """Largest Parquet part (rows) of any table (pipeline.shards.DEFAULT_ROWS_PER_PART)."""
    part_bytes: int = field(default=32 << 20, metadata=_NO_CLI)
    """Target in-memory size (bytes) of one pending Parquet part: wide tables get fewer rows per part."""
    min_part_rows: int = field(default=4096, metadata=_NO_CLI)
    """Fewest rows per Parquet part however wide the rows (bounds the `part_bytes` rule)."""
    event_flush_rows: int = field(default=1 << 20, metadata=_NO_CLI)
    """CD events (clean or quarantined) collected before they are handed to the Parquet writer."""
    trigger_flush_rows: int = field(default=1 << 16, metadata=_NO_CLI)
    """Trigger events (clean or quarantined) collected before they are handed to the Parquet writer."""
    message_flush_rows: int = field(default=1 << 14, metadata=_NO_CLI)
    """One-row-per-message rows (tables, packet and frame tables, scan index) collected per Parquet batch."""
