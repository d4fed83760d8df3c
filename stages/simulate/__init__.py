"""stages/simulate package."""
