"""stages/clock_sync package."""
