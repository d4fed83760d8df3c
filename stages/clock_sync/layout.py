"""Where things lie in a clock_sync output directory (shared by the stage and its read API)."""

from __future__ import annotations

STAGE_NAME = "clock_sync"  # the manifest's `stage`
REPORT_FILE = "clock_report.json"
QA_STREAM = "qa"  # qa/<sensor>.png
