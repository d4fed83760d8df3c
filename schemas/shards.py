"""Shard schemas (pyarrow) and the shard schema version written into every manifest.

Bump SCHEMA_VERSION when a column changes meaning or type; readers refuse versions not in
KNOWN_SCHEMA_VERSIONS. Times are int64 ns (`*_ns`), except EVT3 sensor time, int64 µs (`t_us`).
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 1
KNOWN_SCHEMA_VERSIONS = frozenset({1})

EVENTS_CD = pa.schema(
    [
        ("t_us", pa.int64()),  # sensor time, µs, rollover-unwrapped
        ("x", pa.uint16()),
        ("y", pa.uint16()),
        ("p", pa.uint8()),  # 1 = ON (brighter)
    ]
)

EVENTS_TRIGGER = pa.schema(
    [
        ("t_us", pa.int64()),
        ("edge", pa.uint8()),  # EXT_TRIGGER value bit as encoded
        ("id", pa.uint8()),  # trigger channel id
    ]
)
