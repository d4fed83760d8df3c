"""Time and angle unit constants shared by every package (the ground floor: imports nothing of ours).

Time is int64 nanoseconds throughout (DESIGN.md section 4); EVT3 sensor time is int64 microseconds.
"""

from __future__ import annotations

NS_PER_US = 1_000
NS_PER_MS = 1_000_000
NS_PER_S = 1_000_000_000
US_PER_S = 1_000_000
MS_PER_S = 1_000
